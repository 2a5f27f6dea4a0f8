"""The paper's swarm model: Morse potential, velocity alignment and leader attraction.

Pure numpy (and scipy for the optional spatial index); no rclpy, no messages. Everything is
in **model units** (the paper's dimensionless length and time); ``swarm_control.units`` maps
them to arena metres and seconds.

For robot i at position x_i with velocity v_i, with y the leader's position::

    dv_i/dt = (alpha - beta |v_i|^2) v_i - Cl (x_i - y)
              - sum_{j != i} grad_i U(|x_i - x_j|) + C0 sum_{j != i} (v_j - v_i)
    U(r)    = Cr exp(-r / lr) - Ca exp(-r / la)

j runs over every robot the site knows (local and remote, the leader included). The pairwise
force on i from j is ``f(r) (x_i - x_j)`` with ``f(r) = -U'(r) / r
= (Cr/lr e^{-r/lr} - Ca/la e^{-r/la}) / r``; for coincident robots (r = 0) the direction is
undefined and the pair contributes no force, so the result stays finite.

The alignment sum is computed exactly in O(N) as ``C0 (sum_j v_j - N v_i)`` (the j = i term
is zero). The Morse sum is all-pairs (dense, O(N^2), in row blocks to bound memory) or, with
``cutoff`` set, over neighbours within ``cutoff`` found with ``scipy.spatial.cKDTree``.

Cutoff error: every neighbour j beyond the cutoff rc whose force is dropped would have
contributed a force of magnitude at most ``Ca/la e^{-rc/la} + Cr/lr e^{-rc/lr}``
(``cutoff_force_bound``), so the acceleration error of robot i is at most that bound times the
number of robots beyond rc. With the paper's constants and rc = 36 (3 la) the bound is
0.021 per far robot; rc = 60 gives 0.0028 (bench/bench_control_model.py measures the
actual error of a spread-out swarm; figures in bench/RESULTS.md). The alignment and leader
terms are unaffected by the cutoff. Compact swarms (the paper's constants pull them into a
blob of radius about 5-15 units) gain nothing from a cutoff: use it for spread-out swarms of
thousands of robots.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
import math
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist
from swarm_control.errors import ModelError

FloatArray = npt.NDArray[np.float64]

# Elements of one row block of the dense Morse sum: 1 MB blocks stay in cache (measured
# 2-5x faster at N = 2000 than 16 MB blocks).
_DENSE_BLOCK_ELEMENTS = 131_072

Integrator = Literal['semi_implicit', 'rk4']
INTEGRATORS: tuple[str, ...] = ('semi_implicit', 'rk4')


@dataclass(frozen=True)
class MorseParams:
    """Gains and length scales of the model, in model units (defaults: the paper's).

    Attributes:
        C0: Velocity alignment gain, 1/time (>= 0).
        Cl: Leader attraction gain, 1/time^2 (>= 0).
        Cr: Morse repulsion strength, length^2/time^2 (>= 0).
        Ca: Morse attraction strength, length^2/time^2 (>= 0).
        lr: Morse repulsion length, length (> 0).
        la: Morse attraction length, length (> 0).
        alpha: Self-propulsion gain, 1/time (>= 0).
        beta: Nonlinear friction gain, time/length^2 (>= 0).

    """

    C0: float = 0.01
    Cl: float = 0.005
    Cr: float = 9.0
    Ca: float = 5.0
    lr: float = 2.0
    la: float = 12.0
    alpha: float = 0.0
    beta: float = 0.2

    def __post_init__(self) -> None:
        """Reject non-finite, negative gains and non-positive lengths with a ModelError."""
        for name, value in asdict(self).items():
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ModelError(f'MorseParams.{name} must be a number, got {value!r}')
            if not math.isfinite(value):
                raise ModelError(f'MorseParams.{name} must be finite, got {value}')
            if value < 0.0:
                raise ModelError(f'MorseParams.{name} must be >= 0, got {value}')
        for name in ('lr', 'la'):
            if getattr(self, name) <= 0.0:
                raise ModelError(f'MorseParams.{name} must be > 0, got {getattr(self, name)}')

    def replace(self, **changes: float) -> MorseParams:
        """Return a copy with ``changes`` applied (validated)."""
        unknown = set(changes) - set(asdict(self))
        if unknown:
            raise ModelError(f'unknown MorseParams fields {sorted(unknown)}')
        return MorseParams(**{**asdict(self), **changes})


def cutoff_force_bound(params: MorseParams, cutoff: float) -> float:
    """Upper bound of the Morse force one robot beyond ``cutoff`` exerts, model units."""
    return (params.Ca / params.la * math.exp(-cutoff / params.la)
            + params.Cr / params.lr * math.exp(-cutoff / params.lr))


def _check_arrays(positions: FloatArray, velocities: FloatArray) -> int:
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ModelError(f'positions must have shape (N, 2), got {positions.shape}')
    if velocities.shape != positions.shape:
        raise ModelError(
            f'velocities have shape {velocities.shape}, positions {positions.shape}')
    return int(positions.shape[0])


def _pair_coefficients(distances: FloatArray, params: MorseParams) -> FloatArray:
    """Return f(r) = -U'(r) / r elementwise, 0 where r == 0 (distances is overwritten)."""
    # A coincident pair is moved to r = inf, where both exponentials and f vanish.
    distances[distances == 0.0] = np.inf
    # C/l e^{-r/l} as one exp of (-r/l + ln(C/l)): two passes fewer over N^2 values.
    repulsion = np.multiply(distances, -1.0 / params.lr)
    repulsion += math.log(params.Cr / params.lr) if params.Cr > 0.0 else -np.inf
    np.exp(repulsion, out=repulsion)
    attraction = np.multiply(distances, -1.0 / params.la)
    attraction += math.log(params.Ca / params.la) if params.Ca > 0.0 else -np.inf
    np.exp(attraction, out=attraction)
    repulsion -= attraction
    repulsion /= distances
    return repulsion


def _morse_dense(positions: FloatArray, params: MorseParams) -> FloatArray:
    n = positions.shape[0]
    forces = np.empty_like(positions)
    block = max(1, _DENSE_BLOCK_ELEMENTS // max(n, 1))
    for start in range(0, n, block):
        rows = positions[start:start + block]
        coefficients = _pair_coefficients(cdist(rows, positions), params)
        # sum_j f_ij (x_i - x_j) = x_i sum_j f_ij - sum_j f_ij x_j (the j = i term is 0).
        forces[start:start + block] = (rows * coefficients.sum(axis=1)[:, None]
                                       - coefficients @ positions)
    return forces


def _morse_cutoff(positions: FloatArray, params: MorseParams, cutoff: float) -> FloatArray:
    n = positions.shape[0]
    pairs = cKDTree(positions).query_pairs(cutoff, output_type='ndarray')
    # One-dimensional contiguous columns: fancy indexing of (N, 2) rows was measured 5x slower.
    first = np.ascontiguousarray(pairs[:, 0])
    second = np.ascontiguousarray(pairs[:, 1])
    xs = np.ascontiguousarray(positions[:, 0])
    ys = np.ascontiguousarray(positions[:, 1])
    dx = xs[first] - xs[second]
    dy = ys[first] - ys[second]
    coefficients = _pair_coefficients(np.sqrt(dx * dx + dy * dy), params)
    dx *= coefficients
    dy *= coefficients
    forces = np.empty_like(positions)
    forces[:, 0] = (np.bincount(first, weights=dx, minlength=n)
                    - np.bincount(second, weights=dx, minlength=n))
    forces[:, 1] = (np.bincount(first, weights=dy, minlength=n)
                    - np.bincount(second, weights=dy, minlength=n))
    return forces


def accelerations(positions: FloatArray, velocities: FloatArray,
                  leader_position: FloatArray | None, params: MorseParams,
                  cutoff: float | None = None) -> FloatArray:
    """Return dv/dt of every robot, shape (N, 2), model units.

    Args:
        positions: Positions x_i of every robot the site knows, shape (N, 2).
        velocities: Velocities v_i, shape (N, 2).
        leader_position: The leader's position y, shape (2,), or None when no leader is
            known (the Cl term is then left out and the robots only flock).
        params: The model's gains.
        cutoff: If set (> 0), sum the Morse forces only over pairs closer than this
            (cKDTree); None sums all pairs exactly.

    Returns:
        The accelerations, shape (N, 2). Finite for coincident robots.

    """
    n = _check_arrays(positions, velocities)
    if n == 0:
        return np.zeros((0, 2))
    if cutoff is not None and not cutoff > 0.0:
        raise ModelError(f'cutoff must be > 0 or None, got {cutoff}')
    speed_sq = np.einsum('ij,ij->i', velocities, velocities)
    result = velocities * (params.alpha - params.beta * speed_sq)[:, None]
    if leader_position is not None:
        leader = np.asarray(leader_position, dtype=np.float64)
        if leader.shape != (2,):
            raise ModelError(f'leader_position must have shape (2,), got {leader.shape}')
        result -= params.Cl * (positions - leader)
    if n > 1:
        if cutoff is None:
            result += _morse_dense(positions, params)
        else:
            result += _morse_cutoff(positions, params, cutoff)
        result += params.C0 * (velocities.sum(axis=0) - n * velocities)
    return result


LeaderMotion = Callable[[float], tuple[FloatArray, FloatArray]]
"""A leader trajectory in model units: time -> (position (2,), velocity (2,))."""


@dataclass(frozen=True)
class SwarmState:
    """Positions and velocities of N robots at time t, model units.

    Attributes:
        t: Model time.
        positions: Shape (N, 2).
        velocities: Shape (N, 2).

    """

    t: float
    positions: FloatArray
    velocities: FloatArray


def _with_leader(positions: FloatArray, velocities: FloatArray, leader_index: int | None,
                 leader: LeaderMotion | None, t: float
                 ) -> tuple[FloatArray, FloatArray, FloatArray | None]:
    """Overwrite the leader's row with its path at t; return the arrays and y."""
    if leader is None:
        return positions, velocities, None
    leader_position, leader_velocity = leader(t)
    if leader_index is not None:
        positions = positions.copy()
        velocities = velocities.copy()
        positions[leader_index] = leader_position
        velocities[leader_index] = leader_velocity
    return positions, velocities, np.asarray(leader_position, dtype=np.float64)


def _follower_mask(n: int, leader_index: int | None) -> FloatArray:
    mask = np.ones((n, 1))
    if leader_index is not None:
        mask[leader_index] = 0.0
    return mask


def step(state: SwarmState, dt: float, params: MorseParams, *,
         leader: LeaderMotion | None = None, leader_index: int | None = None,
         method: Integrator | str = 'rk4', cutoff: float | None = None) -> SwarmState:
    """Advance the followers by ``dt``; the leader (if any) follows ``leader``.

    Args:
        state: The swarm at time ``state.t``.
        dt: Step, model time (> 0).
        params: The model's gains.
        leader: The leader's trajectory, or None when no leader is known.
        leader_index: Row of the leader among the robots, or None when the leader is not
            one of them (a virtual leader that only attracts, or no leader).
        method: ``'semi_implicit'`` (symplectic Euler: v += dt a(x, v); x += dt v) or
            ``'rk4'`` (classical Runge-Kutta, the leader re-evaluated at each stage).
        cutoff: Morse cutoff passed to ``accelerations`` (None: all pairs).

    Returns:
        The swarm at ``state.t + dt``; the leader's row holds its path state there.

    """
    if not dt > 0.0 or not math.isfinite(dt):
        raise ModelError(f'dt must be finite and > 0, got {dt}')
    n = _check_arrays(state.positions, state.velocities)
    if leader_index is not None and not 0 <= leader_index < n:
        raise ModelError(f'leader_index {leader_index} out of range for {n} robots')
    if leader_index is not None and leader is None:
        raise ModelError('leader_index given without a leader trajectory')
    followers = _follower_mask(n, leader_index)
    t = state.t

    def derivative(time: float, positions: FloatArray, velocities: FloatArray
                   ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        positions, velocities, leader_position = _with_leader(
            positions, velocities, leader_index, leader, time)
        acceleration = accelerations(positions, velocities, leader_position, params, cutoff)
        return positions, velocities, velocities * followers, acceleration * followers

    if method == 'semi_implicit':
        positions, velocities, _, acceleration = derivative(t, state.positions, state.velocities)
        new_velocities = velocities + dt * acceleration
        new_positions = positions + dt * new_velocities * followers
    elif method == 'rk4':
        positions, velocities, k1x, k1v = derivative(t, state.positions, state.velocities)
        _, _, k2x, k2v = derivative(t + dt / 2, positions + dt / 2 * k1x,
                                    velocities + dt / 2 * k1v)
        _, _, k3x, k3v = derivative(t + dt / 2, positions + dt / 2 * k2x,
                                    velocities + dt / 2 * k2v)
        _, _, k4x, k4v = derivative(t + dt, positions + dt * k3x, velocities + dt * k3v)
        new_positions = positions + dt / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
        new_velocities = velocities + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    else:
        raise ModelError(f'unknown integrator {method!r}; choose one of {INTEGRATORS}')
    new_positions, new_velocities, _ = _with_leader(
        new_positions, new_velocities, leader_index, leader, t + dt)
    return SwarmState(t=t + dt, positions=new_positions, velocities=new_velocities)


def simulate(state: SwarmState, dt: float, steps: int, params: MorseParams, *,
             leader: LeaderMotion | None = None, leader_index: int | None = None,
             method: Integrator | str = 'rk4', cutoff: float | None = None,
             ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Run ``steps`` steps from ``state``.

    Returns:
        Times, shape (steps + 1,), positions and velocities, shape (steps + 1, N, 2); the
        first sample is ``state`` (with the leader's row put on its path).

    """
    if steps < 0:
        raise ModelError(f'steps must be >= 0, got {steps}')
    n = _check_arrays(state.positions, state.velocities)
    times = np.empty(steps + 1)
    positions = np.empty((steps + 1, n, 2))
    velocities = np.empty((steps + 1, n, 2))
    state = SwarmState(state.t, *_with_leader(state.positions, state.velocities,
                                              leader_index, leader, state.t)[:2])
    times[0], positions[0], velocities[0] = state.t, state.positions, state.velocities
    for k in range(1, steps + 1):
        with np.errstate(over='ignore', invalid='ignore'):
            # Overflow is caught below and reported as a divergence.
            state = step(state, dt, params, leader=leader, leader_index=leader_index,
                         method=method, cutoff=cutoff)
        if not (np.isfinite(state.positions).all() and np.isfinite(state.velocities).all()):
            raise ModelError(
                f'the integration diverged at step {k} (t = {state.t:.3f}); reduce dt')
        times[k], positions[k], velocities[k] = state.t, state.positions, state.velocities
    return times, positions, velocities
