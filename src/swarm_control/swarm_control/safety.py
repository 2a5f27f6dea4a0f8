"""The safety filter's core: barrier certificates on a site's commanded velocities.

(About 550 lines, one job: the constraint rows, the least-squares projection and the report
of what it changed are one algorithm; split, each part would need the others' internals.
The cars' certification, ``safety_cars``, uses its checks, solver and report.)

Pure module (numpy, scipy; no rclpy, no messages). Every command of a site passes
``filter_velocities``: it returns the velocities closest (least squares) to the desired ones
such that, for single-integrator robots (x' = u, arena frame, m/s),

- every pair keeps apart: h_ij = |x_i - x_j|^2 - (r_i + r_j + margin)^2 with
  dh_ij/dt >= -alpha(h_ij);
- every robot keeps inside the arena: h_w = distance to wall w - (r_i + margin) with
  dh_w/dt >= -alpha(h_w);
- |u_i| <= max_speed_mps;

(a robot already inside a bound, h < 0, is asked to get out at up to half the speed limit,
so that the problem stays feasible);

where alpha(h) = gamma h (``barrier='linear'``) or gamma h^3 (``'cubic'``, Robotarium's
choice). The constraints are linear in u; the problem is the projection of the desired
velocities onto a polyhedron, solved exactly as a least-distance program (Lawson and
Hanson's LDP through ``scipy.optimize.nnls``), with the speed disc added as tangent cuts at
the robots that come out too fast (a 16-gon inscribed in it if the cuts do not settle).
Constraints that cannot bind at any speed within the limit are left out before solving, and
desired velocities that already meet every constraint are returned unchanged, exactly.

With a zero-order hold over a period dt the squared-distance barrier is conservative
(|d + dt du|^2 >= |d|^2 + 2 dt d.du): with gamma dt <= 1 (linear) a pair that starts apart
stays apart at every step, and a wall barrier is exact. Bodies are discs: a micro-car's
circumscribed circle (101.6 x 50.8 mm), a Khepera III's 130 mm, a virtual robot's configured
radius. Arena units (m, m/s).

Only the site's own robots are filtered and avoided: robots of other sites (remote states)
live in their own site's arena, not in this one, so they are never obstacles here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import functools
import math

import numpy as np
import numpy.typing as npt
from scipy.optimize import nnls
from swarm_control.errors import SafetyError
from swarm_control.limits import arena_corners

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

ROBOT_RADII_M = {
    # Circumscribed circle of the 101.6 x 50.8 mm body: half its diagonal.
    'microcar': 0.5 * math.hypot(0.1016, 0.0508),
    'khepera3': 0.5 * 0.130,
}
"""Body radius of each physical robot type, m."""


ROBOT_TYPES = (*ROBOT_RADII_M, 'virtual')
BARRIERS = ('linear', 'cubic')
KINDS = ('pair', 'wall', 'speed', 'infeasible')
WALLS = ('x_min', 'x_max', 'y_min', 'y_max')

_CUT_ROUNDS = 8
_POLYGON_SIDES = 16
_SPEED_TOLERANCE = 1e-9
_POLYGON_TOLERANCE = 1e-6
_FEASIBLE_TOLERANCE = 1e-12
_XY = np.array([0, 1])
# A robot outside the bounds is sent back at up to this fraction of the speed limit.
_RECOVERY_FRACTION = 0.5


def body_radius(robot_type: str, virtual_radius_m: float) -> float:
    """Return the body radius of ``robot_type`` (``virtual``: ``virtual_radius_m``), m."""
    if robot_type == 'virtual':
        if not (math.isfinite(virtual_radius_m) and virtual_radius_m > 0.0):
            raise SafetyError(f'virtual_radius_m must be finite and > 0, got {virtual_radius_m}')
        return float(virtual_radius_m)
    if robot_type not in ROBOT_RADII_M:
        raise SafetyError(f'robot type {robot_type!r} is unknown; expected one of '
                          f'{", ".join(ROBOT_TYPES)}')
    return ROBOT_RADII_M[robot_type]


@dataclass(frozen=True)
class SafetySettings:
    """What the filter guarantees.

    Attributes:
        margin_m: Clearance kept between bodies, and between a body and a wall, m (>= 0).
        gamma: Barrier gain (linear: 1/s; cubic: 1/(s m^4)), > 0. With the filter run every
            dt, keep gamma dt <= 1 for the linear barrier.
        barrier: ``'linear'`` (alpha(h) = gamma h) or ``'cubic'`` (gamma h^3).
        max_speed_mps: Speed limit of every filtered command, m/s (> 0).
        arena_min: Lower-left corner of the arena, m.
        arena_max: Upper-right corner, m.

    """

    margin_m: float = 0.02
    gamma: float = 5.0
    barrier: str = 'linear'
    max_speed_mps: float = 0.3
    arena_min: tuple[float, float] = (0.0, 0.0)
    arena_max: tuple[float, float] = (3.0, 3.0)

    def __post_init__(self) -> None:
        """Check every field; raise SafetyError naming the first bad one."""
        if not (math.isfinite(self.margin_m) and self.margin_m >= 0.0):
            raise SafetyError(f'margin_m must be finite and >= 0, got {self.margin_m}')
        if not (math.isfinite(self.gamma) and self.gamma > 0.0):
            raise SafetyError(f'gamma must be finite and > 0, got {self.gamma}')
        if self.barrier not in BARRIERS:
            raise SafetyError(f'barrier {self.barrier!r} is unknown; expected one of '
                              f'{", ".join(BARRIERS)}')
        if not (math.isfinite(self.max_speed_mps) and self.max_speed_mps > 0.0):
            raise SafetyError(f'max_speed_mps must be finite and > 0, got {self.max_speed_mps}')
        arena_corners(self.arena_min, self.arena_max, SafetyError)

    def alpha(self, h: FloatArray) -> FloatArray:
        """Return the barrier's class-K function of ``h`` (odd, so it pushes back when h < 0)."""
        return self.gamma * (h if self.barrier == 'linear' else h ** 3)


@dataclass(frozen=True)
class Intervention:
    """What the filter changed in one robot's command.

    Attributes:
        robot_id: The robot.
        kinds: The constraints that changed it, a subset of ``KINDS`` (``'speed'``: its
            desired speed was over the limit, or the limit bounded a deflection;
            ``'infeasible'``: stopped because no velocity met every constraint).
        desired: Its desired velocity, m/s.
        filtered: The velocity sent, m/s.
        partners: Ids of the robots it was kept apart from (active pair constraints).
        walls: The walls it was kept from (``WALLS`` names).

    """

    robot_id: int
    kinds: frozenset[str]
    desired: tuple[float, float]
    filtered: tuple[float, float]
    partners: tuple[int, ...] = ()
    walls: tuple[str, ...] = ()

    @property
    def change_mps(self) -> float:
        """Return |filtered - desired|, m/s."""
        return math.hypot(self.filtered[0] - self.desired[0], self.filtered[1] - self.desired[1])

    @property
    def speed_change_mps(self) -> float:
        """Return |filtered| - |desired|, m/s (negative: slowed)."""
        return math.hypot(*self.filtered) - math.hypot(*self.desired)

    @property
    def turn_rad(self) -> float:
        """Return the angle between desired and filtered velocity, rad (0 if either is zero)."""
        if self.filtered == (0.0, 0.0) or self.desired == (0.0, 0.0):
            return 0.0
        cross = self.desired[0] * self.filtered[1] - self.desired[1] * self.filtered[0]
        dot = self.desired[0] * self.filtered[0] + self.desired[1] * self.filtered[1]
        return abs(math.atan2(cross, dot))


@dataclass(frozen=True)
class SafetyResult:
    """The filtered velocities and what changed.

    Attributes:
        velocities: Filtered velocities, (N, 2), m/s, rows as the inputs (a robot that is
            not controlled keeps the velocity it was assumed to move at).
        interventions: One entry per controlled robot whose command changed.
        min_clearance_m: Smallest body-to-body clearance of any pair now, m (inf for < 2).
        feasible: False when the constraints could not all be met (robots already overlapping
            with no way out): the robots involved are then stopped (velocity zero).
        stopped_ids: The robots stopped for that reason.
        yield_failed: True when cars with the right of way (``certify_car_speeds``) had
            to be filtered with the others, because those could not yield to them.

    """

    velocities: FloatArray
    interventions: tuple[Intervention, ...]
    min_clearance_m: float
    feasible: bool = True
    stopped_ids: tuple[int, ...] = field(default=())
    yield_failed: bool = False

    def count(self, kind: str) -> int:
        """Return how many robots were changed by ``kind`` (one of ``KINDS``)."""
        return sum(kind in item.kinds for item in self.interventions)


def filter_velocities(ids: npt.ArrayLike, positions: npt.ArrayLike, radii: npt.ArrayLike,
                      desired: npt.ArrayLike, settings: SafetySettings, *,
                      controlled: npt.ArrayLike | None = None,
                      velocities: npt.ArrayLike | None = None,
                      point_headings: npt.ArrayLike | None = None) -> SafetyResult:
    """Return the safe velocities closest to ``desired`` and a report of the changes.

    With ``point_headings`` the controlled robots are unicycles whose commands move a point
    ahead of their centres (the near-identity map, ``PointTracking``): a command ``u`` then
    moves the centre (at ``positions``) at ``(u . h) h``, its component along the heading
    ``h``, and the barriers are kept for the centres' bodies at that velocity. This is
    exact for the body, where growing each body by the point's distance (as Robotarium
    does) keeps the robots further apart than their bodies need.

    Args:
        ids: Robot ids, (N,), unique.
        positions: Positions, (N, 2), arena frame, m.
        radii: Body radius of each robot, (N,), m (> 0).
        desired: Desired velocities, (N, 2), m/s (rows of robots not controlled are ignored).
        settings: Margin, barrier, speed limit, arena.
        controlled: Which robots the filter commands, (N,) bool; default all. The others are
            obstacles moving at ``velocities`` (their measured velocity), or standing still.
        velocities: Measured velocities, (N, 2), m/s; used for robots not controlled.
        point_headings: Headings of the robots, (N,), rad, when their commands move points
            ahead of their centres; None: the commands are the centres' velocities.

    Raises:
        SafetyError: An input of the wrong shape, not finite, a repeated id, a radius <= 0.

    """
    robot_ids, x, r, wanted, mask, moving = _checked(ids, positions, radii, desired,
                                                     controlled, velocities)
    count = len(robot_ids)
    headings = None if point_headings is None else _headings(point_headings, count)
    v_max = settings.max_speed_mps
    speeds = np.hypot(wanted[:, 0], wanted[:, 1])
    over = mask & (speeds > v_max)
    start = np.where(mask[:, None], wanted, moving)
    start[over] *= (v_max / speeds[over])[:, None]
    rows, bounds, labels, coincident = _constraints(x, r, start, mask, settings, headings)
    clearance = _min_clearance(x, r)

    result = start.copy()
    active: list[tuple[str, int, int]] = []
    capped: set[int] = set()
    stopped: tuple[int, ...] = ()
    violated = rows @ start.reshape(-1) > bounds + _FEASIBLE_TOLERANCE
    # Robots linked by constraints form independent problems: solve each group apart.
    for group in _groups(labels, mask, count):
        if not violated[group].any():
            continue
        group_labels = [labels[k] for k in group]
        solution = _solve(rows[group], bounds[group], group_labels, start, mask, v_max)
        if solution is None:
            coincident += [(a, b) for _, a, b in group_labels]
            continue
        group_result, group_active, group_capped = solution
        moved = sorted({i for _, a, b in group_labels for i in (a, b) if i >= 0 and mask[i]})
        result[moved] = group_result[moved]
        active += group_active
        capped |= group_capped
    if coincident:
        # No velocity meets every constraint (or none can be built): stop the robots involved.
        halted = sorted({i for pair in coincident for i in pair if i >= 0 and mask[i]})
        result[halted] = 0.0
        stopped = tuple(int(robot_ids[i]) for i in halted)

    speed_capped = over.copy()
    speed_capped[sorted(capped)] = True
    return _report(robot_ids, wanted, result, mask, active, speed_capped, stopped, clearance)


def _headings(headings: npt.ArrayLike, count: int) -> FloatArray:
    theta = np.array(headings, dtype=np.float64)
    if theta.shape != (count,) or not np.isfinite(theta).all():
        raise SafetyError(f'headings must be {count} finite angles, got shape {theta.shape}')
    return theta


def _report(robot_ids: IntArray, wanted: FloatArray, result: FloatArray,
            mask: npt.NDArray[np.bool_], active: list[tuple[str, int, int]],
            speed_capped: npt.NDArray[np.bool_], stopped: tuple[int, ...],
            clearance: float) -> SafetyResult:
    """Describe what changed, robot by robot: the active constraints, the speed cap, stops."""
    partners_of: dict[int, list[int]] = {}
    walls_of: dict[int, list[str]] = {}
    for kind, a, b in active:
        if kind == 'pair':
            # A pair may have several rows (cars' body circles): each partner once.
            for one, other in ((a, b), (b, a)):
                listed = partners_of.setdefault(one, [])
                if int(robot_ids[other]) not in listed:
                    listed.append(int(robot_ids[other]))
        else:
            walls_of.setdefault(a, []).append(kind)
    interventions = []
    for i in range(len(robot_ids)):
        if not mask[i] or (result[i] == wanted[i]).all():
            continue
        kinds = set()
        if speed_capped[i]:
            kinds.add('speed')
        partners = tuple(partners_of.get(i, ()))
        walls = tuple(walls_of.get(i, ()))
        if partners:
            kinds.add('pair')
        if walls:
            kinds.add('wall')
        if int(robot_ids[i]) in stopped:
            kinds.add('infeasible')
        interventions.append(Intervention(
            robot_id=int(robot_ids[i]), kinds=frozenset(kinds),
            desired=(float(wanted[i, 0]), float(wanted[i, 1])),
            filtered=(float(result[i, 0]), float(result[i, 1])), partners=partners,
            walls=walls))
    return SafetyResult(velocities=result, interventions=tuple(interventions),
                        min_clearance_m=clearance, feasible=not stopped, stopped_ids=stopped)


def _checked(ids: npt.ArrayLike, positions: npt.ArrayLike, radii: npt.ArrayLike,
             desired: npt.ArrayLike, controlled: npt.ArrayLike | None,
             velocities: npt.ArrayLike | None) -> tuple[IntArray, FloatArray, FloatArray,
                                                        FloatArray, npt.NDArray[np.bool_],
                                                        FloatArray]:
    robot_ids = np.asarray(ids)
    if robot_ids.ndim != 1 or not np.issubdtype(robot_ids.dtype, np.integer):
        if robot_ids.size or robot_ids.ndim != 1:
            raise SafetyError(f'ids must be a 1-D array of integers, got shape '
                              f'{robot_ids.shape} of {robot_ids.dtype}')
    robot_ids = robot_ids.astype(np.int64)
    count = robot_ids.shape[0]
    if len(np.unique(robot_ids)) != count:
        values, counts = np.unique(robot_ids, return_counts=True)
        raise SafetyError(f'ids must be unique; repeated: {values[counts > 1].tolist()}')

    def matrix(name: str, value: npt.ArrayLike, shape: tuple[int, ...]) -> FloatArray:
        array = np.array(value, dtype=np.float64)
        if array.size == 0 and count == 0:
            return array.reshape(shape)
        if array.shape != shape:
            raise SafetyError(f'{name} must have shape {shape} for {count} robots, '
                              f'got {array.shape}')
        if not np.isfinite(array).all():
            bad = ~np.isfinite(array.reshape(count, -1)).all(axis=1)
            raise SafetyError(f'{name} is not finite for ids {robot_ids[bad].tolist()}')
        return array

    x = matrix('positions', positions, (count, 2))
    r = matrix('radii', radii, (count,))
    if (r <= 0.0).any():
        raise SafetyError(f'radii must be > 0; ids {robot_ids[r <= 0.0].tolist()} have '
                          f'{r[r <= 0.0].tolist()}')
    wanted = matrix('desired', desired, (count, 2))
    moving = (np.zeros((count, 2)) if velocities is None
              else matrix('velocities', velocities, (count, 2)))
    if controlled is None:
        mask = np.ones(count, dtype=bool)
    else:
        mask = np.asarray(controlled)
        if mask.shape != (count,) or mask.dtype != np.bool_:
            raise SafetyError(f'controlled must be a boolean array of shape ({count},), got '
                              f'shape {mask.shape} of {mask.dtype}')
    return robot_ids, x, r, wanted, mask, moving


def _constraints(x: FloatArray, r: FloatArray, start: FloatArray, mask: npt.NDArray[np.bool_],
                 settings: SafetySettings, headings: FloatArray | None = None
                 ) -> tuple[FloatArray, FloatArray, list[tuple[str, int, int]],
                            list[tuple[int, int]]]:
    """Build the rows A (over all 2N velocity components) and bounds b of A u <= b.

    Rows that cannot bind at any speed within the limit are left out; rows are scaled to
    unit norm. Labels: ('pair', i, j) or (wall name, i, -1). Also returns the pairs whose
    centres coincide (no row can be built for them). With ``headings`` a controlled robot's
    centre moves at ``h h^T u`` (``filter_velocities``' point_headings): its columns of
    every row are mapped by ``h h^T``, and rows no command can change are left out.
    """
    rows, bounds, labels, coincident = _centre_constraints(x, r, start, mask, settings)
    if headings is None or not len(bounds):
        return rows, bounds, labels, coincident
    h = np.column_stack((np.cos(headings), np.sin(headings)))
    # Inside a bound a centre may be unable to get out along its heading: there it only
    # may not close in, which standing still always meets.
    bounds = np.maximum(bounds, 0.0)
    for i in np.flatnonzero(mask).tolist():
        block = rows[:, 2 * i:2 * i + 2]
        rows[:, 2 * i:2 * i + 2] = (block @ h[i])[:, None] * h[i][None, :]
    norms = np.linalg.norm(rows, axis=1)
    keep = np.flatnonzero(norms > _FEASIBLE_TOLERANCE)
    return (rows[keep] / norms[keep, None], bounds[keep] / norms[keep],
            [labels[k] for k in keep.tolist()], coincident)


def _centre_constraints(x: FloatArray, r: FloatArray, start: FloatArray,
                        mask: npt.NDArray[np.bool_], settings: SafetySettings
                        ) -> tuple[FloatArray, FloatArray, list[tuple[str, int, int]],
                                   list[tuple[int, int]]]:
    """Build ``_constraints``' rows for robots whose commands are their centres' velocities."""
    count = len(r)
    v_max = settings.max_speed_mps
    reach = np.where(mask, v_max, np.hypot(start[:, 0], start[:, 1]))
    row_blocks: list[FloatArray] = []
    bound_blocks: list[FloatArray] = []
    labels: list[tuple[str, int, int]] = []
    coincident: list[tuple[int, int]] = []
    if count >= 2:
        first, second = _pairs(count)
        difference = x[first] - x[second]
        distance = np.hypot(difference[:, 0], difference[:, 1])
        safe = r[first] + r[second] + settings.margin_m
        # Inside the bound (h < 0) the barrier asks them to separate; at most at v_max
        # together, so the recovery stays feasible within the speed limit.
        bound = np.maximum(settings.alpha(distance ** 2 - safe ** 2),
                           -2.0 * distance * _RECOVERY_FRACTION * 2.0 * v_max)
        # -2 d.(u_i - u_j) <= alpha(h); it can bind only if 2 |d| (reach_i + reach_j) > alpha(h).
        relevant = ((mask[first] | mask[second])
                    & ((2.0 * distance * (reach[first] + reach[second]) > bound)
                       | (distance == 0.0)))
        # Coincident centres: no direction to push apart, no row; the filter stops both
        # robots (reported infeasible).
        coincident = [(int(first[k]), int(second[k]))
                      for k in np.flatnonzero(relevant & (distance == 0.0))]
        keep = np.flatnonzero(relevant & (distance > 0.0))
        if keep.size:
            i, j = first[keep], second[keep]
            norm = 2.0 * math.sqrt(2.0) * distance[keep]
            unit = 2.0 * difference[keep] / norm[:, None]
            rows = np.zeros((keep.size, 2 * count))
            line = np.arange(keep.size)[:, None]
            rows[line, 2 * i[:, None] + _XY] = -unit
            rows[line, 2 * j[:, None] + _XY] = unit
            row_blocks.append(rows)
            bound_blocks.append(bound[keep] / norm)
            labels += [('pair', a, b) for a, b in zip(i.tolist(), j.tolist())]
    for name, axis, h, sign in _wall_barriers(x, r, settings):
        bound = np.maximum(settings.alpha(h), -_RECOVERY_FRACTION * v_max)
        robots = np.flatnonzero(mask & (v_max > bound))
        if robots.size:
            rows = np.zeros((robots.size, 2 * count))
            rows[np.arange(robots.size), 2 * robots + axis] = sign
            row_blocks.append(rows)
            bound_blocks.append(bound[robots])
            labels += [(name, a, -1) for a in robots.tolist()]
    if not row_blocks:
        return np.zeros((0, 2 * count)), np.zeros(0), [], coincident
    return np.vstack(row_blocks), np.concatenate(bound_blocks), labels, coincident


def _wall_barriers(x: FloatArray, r: FloatArray, settings: SafetySettings
                   ) -> list[tuple[str, int, FloatArray, float]]:
    """Return each wall's name, axis, barrier h of every body and the sign of its normal.

    h is a body's distance to the wall less its radius and the margin, m; the sign is +1
    where the wall bounds the axis from above (``WALLS`` order: x_min, x_max, y_min, y_max).
    """
    low = np.asarray(settings.arena_min, dtype=float)
    high = np.asarray(settings.arena_max, dtype=float)
    inset = r + settings.margin_m
    return [wall for axis in (0, 1)
            for wall in ((WALLS[2 * axis], axis, x[:, axis] - low[axis] - inset, -1.0),
                         (WALLS[2 * axis + 1], axis, high[axis] - inset - x[:, axis], 1.0))]


def _groups(labels: list[tuple[str, int, int]], mask: npt.NDArray[np.bool_],
            count: int) -> list[IntArray]:
    """Split the constraints into groups linked by shared controlled robots (union-find)."""
    parent = list(range(count))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    owners = []
    for _, a, b in labels:
        if b >= 0 and mask[a] and mask[b]:
            parent[root(a)] = root(b)
        owners.append(a if mask[a] else b)
    by_root: dict[int, list[int]] = {}
    for k, owner in enumerate(owners):
        by_root.setdefault(root(owner), []).append(k)
    return [np.asarray(group) for group in by_root.values()]


@functools.lru_cache(maxsize=64)
def _pairs(count: int) -> tuple[IntArray, IntArray]:
    first, second = np.triu_indices(count, k=1)
    return first, second


def _solve(rows: FloatArray, bounds: FloatArray, labels: list[tuple[str, int, int]],
           start: FloatArray, mask: npt.NDArray[np.bool_], v_max: float
           ) -> tuple[FloatArray, list[tuple[str, int, int]], set[int]] | None:
    """Project ``start`` onto the constraints (and the speed discs); None if infeasible.

    The variables are the involved robots' steps x = u - u_start: A_c x <= b - A u_start.
    A robot that comes out faster than the limit gets a tangent cut n.u <= v_max at its
    direction, and the problem is solved again; after ``_CUT_ROUNDS`` the robots still too
    fast get the inscribed 16-gon, which bounds them for sure.
    """
    involved = sorted({i for _, a, b in labels for i in (a, b) if i >= 0 and mask[i]})
    columns = np.array([c for i in involved for c in (2 * i, 2 * i + 1)])
    base_rows = rows[:, columns]
    base_slack = bounds - rows @ start.reshape(-1)
    speed_rows: list[FloatArray] = []
    speed_slack: list[float] = []
    speed_owner: list[int] = []

    def add_cut(k: int, direction: FloatArray, limit: float) -> None:
        row = np.zeros(len(columns))
        row[2 * k:2 * k + 2] = direction
        speed_rows.append(row)
        speed_slack.append(limit - float(direction @ start[involved[k]]))
        speed_owner.append(involved[k])

    polygon = [np.array([math.cos(t), math.sin(t)])
               for t in np.linspace(0.0, 2 * math.pi, _POLYGON_SIDES, endpoint=False)]
    for round_number in range(_CUT_ROUNDS + 2):
        a = np.vstack([base_rows, *speed_rows])
        b = np.concatenate([base_slack, speed_slack])
        step, weights = _least_distance(a, b)
        if step is None:
            return None
        result = start.copy()
        result[involved] += step.reshape(-1, 2)
        speeds = np.hypot(result[involved, 0], result[involved, 1])
        # Inside the 16-gon the speed is bounded up to the solver's rounding (NNLS solves to
        # about 1e-9 of the largest row, not exactly): a looser tolerance in its round.
        tolerance = _SPEED_TOLERANCE if round_number <= _CUT_ROUNDS else _POLYGON_TOLERANCE
        too_fast = np.flatnonzero(speeds > v_max * (1.0 + tolerance))
        if not too_fast.size:
            active = [labels[k] for k in np.flatnonzero(weights[:len(labels)] > 0.0)]
            capped = {speed_owner[k] for k in np.flatnonzero(weights[len(labels):] > 0.0)}
            return result, active, capped
        if round_number > _CUT_ROUNDS:
            break
        for k in too_fast:
            if round_number < _CUT_ROUNDS:
                add_cut(int(k), result[involved[k]] / speeds[k], v_max)
            else:
                for direction in polygon:
                    add_cut(int(k), direction, v_max * math.cos(math.pi / _POLYGON_SIDES))
    # Not even the polygon held (rounding beyond its tolerance): no certified command, so
    # the step is infeasible and the caller brakes, rather than sending an unchecked one.
    return None


def _least_distance(a: FloatArray, b: FloatArray) -> tuple[FloatArray | None, FloatArray]:
    """Solve min |x| s.t. a x <= b (Lawson and Hanson's LDP by NNLS); (None, _) if infeasible.

    Returns the step x and the NNLS weights (> 0 exactly on the active constraints).
    """
    # LDP form: G x >= h with G = -a, h = -b. E = [G^T; h^T], f = e_{n+1}.
    n = a.shape[1]
    e = np.vstack([-a.T, -b[None, :]])
    f = np.zeros(n + 1)
    f[n] = 1.0
    weights, _ = nnls(e, f)
    residual = e @ weights - f
    if np.linalg.norm(residual) <= 1e-12 or residual[n] >= 0.0:
        return None, weights
    return -residual[:n] / residual[n], weights


def _min_clearance(x: FloatArray, r: FloatArray) -> float:
    if len(r) < 2:
        return math.inf
    first, second = _pairs(len(r))
    distance = np.hypot(*(x[first] - x[second]).T)
    return float((distance - r[first] - r[second]).min())
