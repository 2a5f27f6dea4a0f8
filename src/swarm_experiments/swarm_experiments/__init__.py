"""swarmnet experiments: site plans, the experiment runner, the recorder and the analysis.

Pure modules (no rclpy; mypy-checked):

- ``errors``: ``ExperimentError``, the package's base, and its errors;
- ``testbeds``: each testbed's floor and robots, the swarm areas (``SWARM_AREAS``) and the
  maps of the arenas onto them;
- ``sites``: a site's settings (``SiteConfig``), the experiments' sites (``SITE_PRESETS``,
  ``experiment_sites``) and their checks;
- ``plan``: the processes of a site (``site_plan``): the one description both the runner and
  ``site`` start;
- ``installation``: where the packages are, ``ros2 run`` or the installed executables;
- ``supervisor``: child processes in their own groups, ordered stop, death reports;
- ``bringup``: starting a plan (recorders first), and the ``site`` command;
- ``experiment``: the ``experiment`` command and ``run_sites``;
- ``netem``: experiments in network namespaces over an impaired path (``swarm_testing``);
- ``progress``: the runner's progress line, a long run's bar and time left;
- ``sweep``: a sweep's points (failed ones kept, with the reason) and ``sweep.json``;
- ``bag``: rosbag2 bags written and read with rosbags;
- ``flush``: when a bag being written hands its messages to the file;
- ``reindex``: a bag a crash left without footer or metadata.yaml repaired; the command;
- ``frames``: the whole swarm at an instant and over time, with its metrics;
- ``analysis``: a run folder read back (bags, link logs) and its summary;
- ``figures``: the run's figures (matplotlib); ``report``: the run's ``report.html``;
- ``analyze``: the ``analyze`` command.

Node-side modules (import rclpy): ``recorder_node`` (the ``recorder`` node) and ``monitor``
(the runner's view of each site over ROS).

Only the errors are imported here; the rest of the public API loads on first use, so that
importing one module (``plan`` for ``site``) does not pull in numpy, rosbags or matplotlib.
"""

from __future__ import annotations

import importlib
from typing import Any

from swarm_experiments.errors import (AnalysisError, BagError, ExperimentError, PlanError,
                                      SupervisorError)

# Public name -> the module that defines it.
_LAZY = {
    'SITE_PRESETS': 'sites', 'SiteConfig': 'sites', 'experiment_sites': 'sites',
    'SitePlan': 'plan', 'Step': 'plan', 'site_plan': 'plan',
    'ARENA_M': 'testbeds', 'SWARM_AREAS': 'testbeds', 'SwarmArea': 'testbeds',
    'ProcessSpec': 'supervisor', 'Supervisor': 'supervisor',
    'run_sites': 'experiment',
    'BagWriter': 'bag', 'read_messages': 'bag',
    'needs_reindex': 'reindex', 'ReindexReport': 'reindex',
    'SwarmFrame': 'frames', 'merge_frame': 'frames', 'swarm_metrics': 'frames',
    'trajectories': 'frames',
    'Run': 'analysis', 'load_run': 'analysis', 'summarize': 'analysis',
    'build_report': 'report', 'replay_data': 'report',
    'sweep_document': 'sweep', 'sweep_point': 'sweep',
}

__all__ = ['AnalysisError', 'BagError', 'ExperimentError', 'PlanError', 'SupervisorError',
           *_LAZY]


def __getattr__(name: str) -> Any:
    """Load a public name of a submodule on first use (PEP 562)."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f'module swarm_experiments has no attribute {name!r}')
    return getattr(importlib.import_module(f'swarm_experiments.{module}'), name)
