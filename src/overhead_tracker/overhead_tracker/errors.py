"""Errors of overhead_tracker: one base, ``TrackerError``, and one class per kind of problem."""

from __future__ import annotations

from swarm_msgs_py.errors import SwarmnetError


class TrackerError(SwarmnetError):
    """Base class of every error the tracker raises on purpose."""


class ArenaError(TrackerError):
    """An arena or calibration file that is missing, malformed, inconsistent or unwritable."""


class CalibrationError(TrackerError):
    """The arena homography cannot be estimated (too few or degenerate reference tags)."""


class CameraError(TrackerError):
    """A camera that cannot be opened, or that stopped delivering frames."""


class DetectionError(TrackerError):
    """A frame the detector cannot use (wrong type, empty, wrong number of channels)."""
