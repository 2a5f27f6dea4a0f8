"""swarm_control: the paper's swarm model, the leader's paths, the controller and leader nodes.

Pure modules (numpy, scipy, yaml, matplotlib; no rclpy, no messages):

- ``model``: the model (Morse potential, alignment, leader attraction) and its integrators;
- ``units``: model units to arena metres and seconds (``ModelScale``);
- ``paths``: the leader's paths (circle, figure-eight, waypoints, hold);
- ``state_book``: the newest states of every site, merged by (site, id) (``StateBook``);
- ``prediction``: delayed states predicted to now, by the model or along straight lines;
- ``limits``: command limits: turn rate, speed, arena walls (``Limits``, ``TurnLimiter``);
- ``safety``: the safety filter's core: barrier certificates between bodies and walls, the
  speed limit (``filter_velocities``, ``SafetySettings``, ``body_radius``);
- ``safety_cars``: the same barriers for cars, certified on their speeds along their headings
  (``certify_car_speeds``, ``CARS``, ``CarGeometry``);
- ``control``: one model step per control period for the followers, the leader's steering,
  the controller's settings (``ControllerConfig``);
- ``plausibility``: what an incoming state matrix may hold (``Plausibility``: robot count,
  positions near the arena, speeds, stamps not ahead of the clock);
- ``scenario``: offline scenarios (YAML), their start and a run of the model alone;
- ``closed_loop``: a scenario through per-site controllers, simulated robots, delayed links;
- ``metrics``, ``figures``: the paper's figures of merit and figures (also for
  swarm_experiments);
- ``simulate``: the ``simulate`` command;
- ``errors``: ``ControlError``, the base of every error of the package, and its errors.

Node modules (import rclpy): ``controller_node`` (executable ``controller``),
``leader_node`` (executable ``leader``) and ``safety_filter_node`` (``safety_filter``).
Importing this package never imports rclpy (nor matplotlib: ``figures`` and ``simulate`` are
imported on demand).
"""

from swarm_control.closed_loop import run_closed_loop
from swarm_control.control import (Commands, ControllerConfig, follower_commands, followers,
                                   leader_velocity)
from swarm_control.errors import (ControlError, FigureError, ImplausibleStates, MetricsError,
                                  ModelError, OutputError, PathError, SafetyError, ScaleError,
                                  ScenarioError, SettingsError)
from swarm_control.limits import limit_commands, Limits, TurnLimiter
from swarm_control.metrics import metrics_over_time, swarm_metrics, SwarmMetrics
from swarm_control.model import MorseParams, SwarmState
from swarm_control.paths import LeaderPath, make_path
from swarm_control.plausibility import Plausibility
from swarm_control.prediction import extrapolate_linear, predict_with_model, PREDICTIONS
from swarm_control.safety import (body_radius, filter_velocities, Intervention,
                                  SafetyResult, SafetySettings)
from swarm_control.safety_cars import CarGeometry, CARS, certify_car_speeds
from swarm_control.scenario import load_scenario, LoopSettings, Run, Scenario
from swarm_control.state_book import LocalPast, MergedSwarm, StateBook
from swarm_control.units import ModelScale

__all__ = [
    'CarGeometry', 'CARS', 'Commands', 'ControlError', 'ControllerConfig', 'FigureError',
    'ImplausibleStates', 'Intervention', 'LeaderPath', 'Limits', 'LocalPast', 'LoopSettings',
    'MergedSwarm', 'MetricsError', 'ModelError', 'ModelScale', 'MorseParams', 'OutputError',
    'PathError', 'Plausibility', 'PREDICTIONS', 'Run', 'SafetyError', 'SafetyResult',
    'SafetySettings', 'ScaleError', 'Scenario', 'ScenarioError', 'SettingsError', 'StateBook',
    'SwarmMetrics', 'SwarmState', 'TurnLimiter', 'body_radius', 'certify_car_speeds',
    'extrapolate_linear', 'filter_velocities', 'follower_commands', 'followers',
    'leader_velocity', 'limit_commands', 'load_scenario', 'make_path', 'metrics_over_time',
    'predict_with_model', 'run_closed_loop', 'swarm_metrics',
]
