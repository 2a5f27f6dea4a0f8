"""Declaring validated ROS parameters with descriptors (shared by the package's nodes)."""

from __future__ import annotations

from collections.abc import Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node


def declare_float(node: Node, name: str, default: float, description: str, low: float,
                  high: float, *, read_only: bool = False) -> float:
    """Declare a double parameter in [low, high]; return its value."""
    descriptor = ParameterDescriptor(
        description=description, read_only=read_only,
        floating_point_range=[FloatingPointRange(from_value=low, to_value=high, step=0.0)])
    return float(node.declare_parameter(name, float(default), descriptor).value)


def declare_int(node: Node, name: str, default: int, description: str, low: int, high: int,
                *, read_only: bool = False) -> int:
    """Declare an integer parameter in [low, high]; return its value."""
    descriptor = ParameterDescriptor(
        description=description, read_only=read_only,
        integer_range=[IntegerRange(from_value=low, to_value=high, step=1)])
    return int(node.declare_parameter(name, int(default), descriptor).value)


def declare_string(node: Node, name: str, default: str, description: str, *,
                   read_only: bool = False) -> str:
    """Declare a string parameter; return its value."""
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    return str(node.declare_parameter(name, default, descriptor).value)


def declare_bool(node: Node, name: str, default: bool, description: str, *,
                 read_only: bool = False) -> bool:
    """Declare a boolean parameter; return its value."""
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    return bool(node.declare_parameter(name, default, descriptor).value)


def declare_floats(node: Node, name: str, default: Sequence[float], description: str, *,
                   read_only: bool = False) -> list[float]:
    """Declare a double-array parameter (non-empty default); return its value."""
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    value = node.declare_parameter(name, [float(v) for v in default], descriptor).value
    return [float(v) for v in value]
