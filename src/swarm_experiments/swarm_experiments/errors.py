"""Errors of swarm_experiments: one base, ``ExperimentError``, for everything it raises on purpose.

Pure module. The command-line tools (``experiment``, ``site``, ``analyze``) print any of them as
one ``<prog>: <message>`` line and exit with status 1; the recorder node, started through
``swarm_msgs_py.node_kit.run``, logs one ``cannot start:`` line and exits with status 1.
"""

from __future__ import annotations

from swarm_msgs_py.errors import SwarmnetError


class ExperimentError(SwarmnetError):
    """An experiment that could not run; the message names the step and the log to read."""


class PlanError(ExperimentError):
    """An experiment or site that cannot be planned (bad option, package not installed)."""


class SupervisorError(ExperimentError):
    """A child that cannot be started, or one that died while the experiment needed it."""


class BagError(ExperimentError):
    """A bag that cannot be written or read; the message names the bag and the problem."""


class AnalysisError(ExperimentError):
    """A run folder that cannot be analysed; the message names the file and the problem."""
