"""Typed errors of the overhead tracker, one per kind of problem."""

from __future__ import annotations


class TrackerError(Exception):
    """Base class of every error the tracker raises on purpose."""


class ArenaError(TrackerError):
    """An arena or calibration file that is missing, malformed or inconsistent."""


class CalibrationError(TrackerError):
    """The arena homography cannot be estimated (too few or degenerate reference tags)."""


class CameraError(TrackerError):
    """A camera that cannot be opened, or that stopped delivering frames."""


class DetectionError(TrackerError):
    """A frame the detector cannot use (wrong type, empty, wrong number of channels)."""
