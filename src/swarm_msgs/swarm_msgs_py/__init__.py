"""Helpers for swarmnet's interfaces: array conversion, validation and named QoS profiles."""
