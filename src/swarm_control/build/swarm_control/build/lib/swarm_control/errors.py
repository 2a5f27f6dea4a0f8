"""Errors of swarm_control: one base, ``ControlError``, under swarmnet's ``SwarmnetError``.

Pure module. Every error the package raises on purpose derives from ``ControlError`` and
names the offending value in its message. ``MetricsError`` and ``FigureError`` are also
``ValueError``s: swarm_experiments' analysis catches ``ValueError`` around the figures of a
run too short to draw.
"""

from __future__ import annotations

from swarm_msgs_py.errors import SwarmnetError


class ControlError(SwarmnetError):
    """Base of every error of swarm_control."""


class SettingsError(ControlError):
    """Controller or leader settings (limits, periods, gains, parameters) that cannot be used."""


class ModelError(ControlError):
    """Invalid model parameters or inputs, or an integration that diverged."""


class ScaleError(ControlError):
    """A non-positive or non-finite model-to-arena scale."""


class PathError(ControlError):
    """A leader path that cannot be built from the given parameters."""


class ScenarioError(ControlError):
    """A scenario (file or mapping) that cannot be run; the message names the key."""


class OutputError(ControlError):
    """Files of ``simulate`` that cannot be written; the message names the file."""


class MetricsError(ControlError, ValueError):
    """Arrays of the wrong shape, or an out-of-range leader index, given to the metrics."""


class FigureError(ControlError, ValueError):
    """Trajectories or snapshot times that cannot be drawn."""


class SafetyError(ControlError):
    """Inputs or settings of the safety filter that cannot be used; the message names them."""


class ImplausibleStates(ControlError, ValueError):
    """A well-formed state matrix with values no site can measure; ``cause`` names the check."""

    def __init__(self, cause: str, problem: str) -> None:
        """Keep the cause (a short key, ``plausibility.CAUSES``) and the problem."""
        super().__init__(f'{cause}: {problem}')
        self.cause = cause
        self.problem = problem
