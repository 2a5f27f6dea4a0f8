"""Predicting delayed states to now: the model integrates remote robots forward by their age.

Pure module, model units. A remote site's states arrive ``age`` old (the tracker's and the
link's delay). ``extrapolate_linear`` moves every row along its measured velocity
(``x + v age``): right while the robot keeps its velocity, wrong by half its acceleration
times ``age^2`` when it turns or brakes, which at 0.25-0.5 s one way is most of what a
neighbour does when it meets another. ``predict_with_model`` instead integrates each remote
robot from its stamp to now with the same dynamics its own controller steps it with (the
model's accelerations among every robot known here): what the remote site was commanding it
to do, as far as this site can know.

During the integration every row that is not integrated (the local robots, known now; the
leader, which follows its path, not the model; rows whose stamp is later than the current
time of the integration) moves along its velocity from its own state: a local robot's past
is taken as the straight line through its present state. Rows stamped at different times
(several remote sites) start when their stamp is reached.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from swarm_control import model
from swarm_control.errors import ModelError

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

PREDICTIONS: tuple[str, ...] = ('model', 'model_remote', 'linear')
"""How remote robots are predicted to now (``control.follower_commands``' ``predict``).

``model``: the whole swarm integrated by the model from the oldest remote stamp, the local
robots from where they were then (the state book's local history), so that every site
predicts from nearly the same snapshot with the same model and their predictions agree;
``model_remote``: only the remote followers integrated, the local robots taken along
straight lines through their present states; ``linear``: ``x + v age``.
"""

# Ages below this are not integrated (a row known now, within a microsecond).
_NEGLIGIBLE_AGE = 1e-9


def extrapolate_linear(positions: FloatArray, velocities: FloatArray,
                       ages: FloatArray) -> FloatArray:
    """Return each position moved along its velocity by its age (x + v age), (N, 2)."""
    return positions + velocities * ages[:, None]


def predict_with_model(positions: FloatArray, velocities: FloatArray, ages: FloatArray,
                       integrated: BoolArray, params: model.MorseParams, *,
                       leader_index: int | None, max_step: float,
                       cutoff: float | None = None,
                       max_speed: float = math.inf) -> tuple[FloatArray, FloatArray]:
    """Predict every row to now; the ``integrated`` rows by the model, the others linearly.

    Args:
        positions: Each row's position at its stamp, (N, 2), model units.
        velocities: Each row's velocity at its stamp, (N, 2).
        ages: Each row's age now (now minus its stamp), (N,), model time, >= 0.
        integrated: Rows to integrate with the model (the remote followers), (N,).
        params: The model's gains.
        leader_index: The leader's row (attracts every robot; always moved linearly), or
            None: no leader term.
        max_step: Longest integration step, model time (> 0; the control period).
        cutoff: Morse cutoff passed to ``model.accelerations``.
        max_speed: The integrated robots' speed limit, model units (their controllers'
            command limit: a robot gathering with the others is held to it).

    Returns:
        Positions and velocities at now, (N, 2) each: the integrated rows as the model
        moved them, the others ``x + v age`` with their velocity unchanged.

    Raises:
        ModelError: Shapes that do not match, a negative or non-finite age, a bad step.

    """
    n = len(positions)
    if positions.shape != (n, 2) or velocities.shape != (n, 2):
        raise ModelError(f'positions and velocities must be (N, 2), got {positions.shape} '
                         f'and {velocities.shape}')
    if ages.shape != (n,) or integrated.shape != (n,):
        raise ModelError(f'ages and integrated must be ({n},), got {ages.shape} and '
                         f'{integrated.shape}')
    if not (np.isfinite(ages).all() and (ages >= 0.0).all()):
        raise ModelError('ages must be finite and >= 0')
    if not (math.isfinite(max_step) and max_step > 0.0):
        raise ModelError(f'max_step must be finite and > 0, got {max_step}')
    if not max_speed > 0.0:
        raise ModelError(f'max_speed must be > 0, got {max_speed}')
    moving = integrated & (ages > _NEGLIGIBLE_AGE)
    if leader_index is not None:
        moving[leader_index] = False
    linear = extrapolate_linear(positions, velocities, ages)
    if not moving.any():
        return linear, velocities.copy()
    # Time runs from the oldest integrated stamp (-max age) to now (0); row r's state is
    # known from -ages[r] on.
    x = positions.copy()
    v = velocities.copy()
    t = -float(ages[moving].max())
    starts = sorted({-float(a) for a in ages[moving]})
    while t < 0.0:
        active = moving & (-ages <= t + _NEGLIGIBLE_AGE)
        following = [s for s in starts if s > t + _NEGLIGIBLE_AGE]
        h = min(max_step, -t, following[0] - t if following else -t)
        # The rows not integrated now, where they are at t along their velocities.
        here = np.where(active[:, None], x, positions + velocities * (ages + t)[:, None])
        leader = None if leader_index is None else here[leader_index]
        acceleration = model.accelerations(here, np.where(active[:, None], v, velocities),
                                           leader, params, cutoff)
        # Semi-implicit Euler over one control period at most: the model's own stable step.
        v[active] += h * acceleration[active]
        speeds = np.hypot(v[active, 0], v[active, 1])
        v[active] *= np.minimum(1.0, max_speed / np.maximum(speeds, 1e-300))[:, None]
        x[active] += h * v[active]
        t += h
    return (np.where(moving[:, None], x, linear),
            np.where(moving[:, None], v, velocities))
