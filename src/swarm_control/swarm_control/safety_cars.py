"""The safety filter's core for cars: speeds certified along the cars' headings.

Pure module (numpy; no rclpy, no messages). A car (a micro-car on the heading law) moves
along its heading at the speed it is sent, not at the velocity it is sent: ``certify_car_speeds``
keeps the barriers of ``safety.filter_velocities`` (pairs apart, walls kept) for that motion by
slowing the cars, never by turning them. ``CARS`` gives each car type's geometry
(``CarGeometry``: where its body circle sits ahead of the rear axle, how far it swings out).
Arena units (m, m/s).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import math

import numpy as np
import numpy.typing as npt
from swarm_control.errors import SafetyError
from swarm_control.safety import (_checked, _FEASIBLE_TOLERANCE, _headings, _least_distance,
                                  _pairs, _POLYGON_TOLERANCE, _report,
                                  _wall_barriers, FloatArray, IntArray, Intervention,
                                  SafetyResult, SafetySettings)

# The micro-car's pose is its rear axle (the bicycle model's point, the fake firmware's and
# the telemetry's); its 101.6 x 50.8 mm body's centre lies half the 75 mm wheelbase ahead of
# it (testbed_drivers.profiles). The filter keeps the body's circumscribed circle there.
_MICROCAR_WHEELBASE_M = 0.075
_MICROCAR_MAX_STEERING_RAD = 0.5


@dataclass(frozen=True)
class CarGeometry:
    """Where a car's body circles sit and how they may move (``certify_car_speeds``).

    Attributes:
        offset_m: The body circle's centre lies this far ahead of the pose (the rear
            axle), m.
        lateral_ratio: The circle's centre moves at most this much sideways per metre
            driven: ``offset_m tan(max steering) / wheelbase`` (a point ahead of the rear
            axle swings out as the car turns; a point ``a`` ahead swings ``a / offset_m``
            as much).
        circles: The body as circles ``(ahead of the pose m, radius m)`` in place of one
            circle of the robot's radius at ``offset_m`` (a long body is held much closer
            by two circles than by the one round it); () for that one circle.

    """

    offset_m: float = 0.0
    lateral_ratio: float = 0.0
    circles: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        """Reject circles without ``offset_m`` (their swing scales from it) or radius."""
        if self.circles and not self.offset_m > 0.0:
            raise SafetyError('a car body of circles needs offset_m > 0')
        for ahead, radius in self.circles:
            if not (math.isfinite(ahead) and math.isfinite(radius) and radius > 0.0):
                raise SafetyError(f'car body circle ({ahead}, {radius}) must be finite, '
                                  'radius > 0')


# The margin a car with the right of way keeps from the others when they cannot yield, m:
# it is braked only for a contact that is imminent. Issue 12 asks 20 mm between bodies (the
# circles hold them: corner to corner the bodies are as far apart as their circles); 5 mm
# more is room for the states' age (measured: 10 mm kept 11 mm in experiment 3).
RIGHT_OF_WAY_MARGIN_M = 0.025
# The margin the others keep from a car with the right of way while they can yield, m:
# more than the margin, so that they brake or drive out of its way while there is room
# (measured: at the margin they were caught in its way in 277 of 622 periods of experiment
# 3, and the leader was braked to 0.07 of the 0.19 m/s it wanted).
YIELD_MARGIN_M = 0.08
# How many cars deep the right of way passes on to cars sent out of the leader's way.
_CHAIN_DEPTH = 3

# The micro-car's 101.6 x 50.8 mm body as its two 50.8 mm square halves, each in its
# circumscribed circle (35.9 mm): side by side two cars' circles are then 21 mm (not
# 63 mm) wider apart than their bodies, nose to nose 21 mm (not 12).
_MICROCAR_HALF_M = 0.25 * 0.1016
_MICROCAR_HALF_RADIUS_M = math.hypot(_MICROCAR_HALF_M, 0.5 * 0.0508)

CARS = {'microcar': CarGeometry(
    offset_m=0.5 * _MICROCAR_WHEELBASE_M,
    lateral_ratio=0.5 * math.tan(_MICROCAR_MAX_STEERING_RAD),
    circles=((0.5 * _MICROCAR_WHEELBASE_M + _MICROCAR_HALF_M, _MICROCAR_HALF_RADIUS_M),
             (0.5 * _MICROCAR_WHEELBASE_M - _MICROCAR_HALF_M, _MICROCAR_HALF_RADIUS_M)))}
"""Robot types that move only along their headings at the speed they are sent (car-like,
heading law; the filter certifies their speeds along their headings), with their geometry."""


def certify_car_speeds(ids: npt.ArrayLike, positions: npt.ArrayLike, headings: npt.ArrayLike,
                       radii: npt.ArrayLike, commands: npt.ArrayLike, settings: SafetySettings,
                       *, controlled: npt.ArrayLike | None = None,
                       velocities: npt.ArrayLike | None = None,
                       speed_limits: npt.ArrayLike | None = None,
                       reverse: bool = False,
                       geometry: CarGeometry = CarGeometry(),
                       right_of_way: npt.ArrayLike | None = None,
                       pair_margins: npt.ArrayLike | None = None,
                       back_off_walls: bool = True) -> SafetyResult:
    """Return the commands slowed so that cars, which move along their headings, stay safe.

    A car on the heading law (``swarm_msgs_py.kinematics.HeadingTracking``) sent velocity
    ``v`` drives at ``|v|`` along its heading ``h`` and steers towards ``v``: its rear
    axle (its pose) moves at ``|v| h``, not at ``v``, until it has turned. A filter that
    certifies ``v`` as the car's velocity certifies a motion the car does not make. Here
    each car's speed ``s_i`` along its heading is the variable: the speeds closest to
    ``speed_limits`` (default ``|commands|``), within ``[0, speed_limit]``, such that
    every pair and every wall meets the barrier conditions of ``filter_velocities`` for
    the motion ``s_i h_i`` (inside a bound, h < 0, a pair or wall may only not close in),
    so that stopping always satisfies them. The command sent keeps its direction (where
    the car steers) and gets that speed. Only braking: a car is never sped up. With
    ``reverse`` (the drivers' ``allow_reverse``) a car sent a command behind it backs up
    (``HeadingTracking``): its motion is then ``-s_i h_i``. A body circle whose centre lies
    ``geometry.offset_m`` ahead of the rear axle moves at ``s_i (h_i + k n_i)`` (``n_i``
    the heading's normal) with ``|k| <= geometry.lateral_ratio`` as the car steers: each
    barrier holds for the worst such ``k`` (the steering the car will have is not known).

    With ``geometry.circles`` every car's body is those circles (``radii`` then only
    decides which cars are in a leader's way).

    ``right_of_way`` (a car's leader): those cars are certified against the walls (and each
    other) alone, and the others yield, certified against that motion as obstacles; only
    where the others cannot (no speeds meet every barrier) are all the cars filtered
    together (``yield_failed``).

    Args:
        ids: Robot ids, (N,), unique.
        positions: Poses' points (a car's rear axle), (N, 2), arena frame, m.
        headings: Headings, (N,), rad.
        radii: Body radius round each point, (N,), m.
        commands: The commands to certify, (N, 2), m/s (e.g. ``filter_velocities``' output:
            their directions are kept).
        settings: Margin, barrier, speed limit, arena.
        controlled: Which robots are commanded, (N,) bool; default all. The others move at
            ``velocities``.
        velocities: Measured velocities, (N, 2), m/s; used for robots not controlled.
        speed_limits: The speed each car may keep at most, (N,), m/s; default ``|commands|``
            (a speed above ``settings.max_speed_mps`` is cut to it).
        reverse: Whether the cars reverse to commands behind them.
        geometry: Where the body circles sit ahead of the poses, and how they swing out.
        right_of_way: Which controlled cars the others yield to, (N,) bool; default none.
        pair_margins: Each car's share of the clearance its pairs keep, (N,), m (a pair
            keeps the mean of its two cars'); default ``settings.margin_m`` for all. The
            walls keep ``settings.margin_m``.
        back_off_walls: With ``reverse``, a car that a wall holds still while its command
            is ahead of it backs off instead (its command reversed, certified again): it
            would never turn otherwise.

    Raises:
        SafetyError: An input of the wrong shape, not finite, a repeated id, a radius <= 0.

    """
    robot_ids, x, r, wanted, mask, moving = _checked(ids, positions, radii, commands,
                                                     controlled, velocities)
    count = len(robot_ids)
    theta = _headings(headings, count)
    if right_of_way is not None:
        first = np.asarray(right_of_way, dtype=bool) & mask
        if first.shape != (count,):
            raise SafetyError(f'right_of_way must be a boolean array of shape ({count},)')
        if first.any():
            return _yield_to(first, robot_ids, x, theta, r, wanted, mask, moving, settings,
                             speed_limits, reverse, geometry)
    wanted_speed = np.hypot(wanted[:, 0], wanted[:, 1])
    limit = wanted_speed if speed_limits is None else np.array(speed_limits, dtype=np.float64)
    if limit.shape != (count,) or not np.isfinite(limit).all() or (limit < 0.0).any():
        raise SafetyError(f'speed_limits must be {count} finite speeds >= 0')
    limit = np.where(mask, np.minimum(limit, settings.max_speed_mps), 0.0)
    direction = np.column_stack((np.cos(theta), np.sin(theta)))
    if reverse:
        direction[np.einsum('ij,ij->i', direction, wanted) < 0.0] *= -1.0
    margins = np.full(count, settings.margin_m) if pair_margins is None else np.array(
        pair_margins, dtype=np.float64)
    if margins.shape != (count,) or not np.isfinite(margins).all() or (margins < 0.0).any():
        raise SafetyError(f'pair_margins must be {count} finite margins >= 0')
    owner, centres, radius, lateral = _circles(x, theta, r, geometry)
    rows, bounds, labels = _car_constraints(centres, radius, direction[owner], limit[owner],
                                            mask[owner], moving[owner], settings, lateral,
                                            owner, count, margins[owner])
    clearance = _circle_clearance(centres, radius, owner)
    speed = limit.copy()
    active: list[tuple[str, int, int]] = []
    halted: list[int] = []
    if len(bounds) and (rows @ limit > bounds + _FEASIBLE_TOLERANCE).any():
        cars = np.flatnonzero(mask)
        # Boxes 0 <= s <= limit as rows; the step x = s - limit: A x <= b - A limit.
        box = np.vstack([-np.eye(count)[cars], np.eye(count)[cars]])
        a = np.vstack([rows, box])[:, cars]
        b = np.concatenate([bounds - rows @ limit, limit[cars], np.zeros(len(cars))])
        step, weights = _least_distance(a, b)
        if step is None:
            # Not even stopping helps (a robot that is not commanded drives into a car):
            # the cars involved stop.
            halted = sorted({k for _, i, j in labels for k in (i, j) if k >= 0 and mask[k]})
            speed[halted] = 0.0
        else:
            speed[cars] = np.clip(limit[cars] + step, 0.0, limit[cars])
            # NNLS rounding (about 1e-9 of the largest row): a car held still gets zero.
            speed[speed < _POLYGON_TOLERANCE * settings.max_speed_mps] = 0.0
            active = [labels[k] for k in np.flatnonzero(weights[:len(labels)] > 0.0)]
    walled = np.zeros(count, dtype=bool)
    walled[[i for kind, i, _ in active if kind != 'pair']] = True
    heading = np.column_stack((np.cos(theta), np.sin(theta)))
    stuck = (walled & (speed == 0.0) & (wanted_speed > 0.0)
             & (np.einsum('ij,ij->i', heading, wanted) >= 0.0))
    if reverse and back_off_walls and stuck.any():
        # A car a wall holds still would never turn (it turns only while moving): it backs
        # off instead, its tail away from its command, so that its nose swings towards it
        # (HeadingTracking steers a reversing car's tail towards the command).
        backing = wanted.copy()
        backing[stuck] *= -1.0
        return certify_car_speeds(robot_ids, x, theta, r, backing, settings, controlled=mask,
                                  velocities=moving, speed_limits=speed_limits, reverse=reverse,
                                  geometry=geometry, pair_margins=pair_margins,
                                  back_off_walls=False)
    scale = np.divide(speed, wanted_speed, out=np.zeros(count), where=wanted_speed > 0.0)
    result = np.where(mask[:, None], wanted * scale[:, None], moving)
    stopped = tuple(int(robot_ids[i]) for i in halted)
    return _report(robot_ids, wanted, result, mask, active,
                   mask & (wanted_speed > settings.max_speed_mps), stopped, clearance)


def _yield_to(first: npt.NDArray[np.bool_], robot_ids: IntArray, x: FloatArray,
              theta: FloatArray, r: FloatArray, wanted: FloatArray,
              mask: npt.NDArray[np.bool_], moving: FloatArray, settings: SafetySettings,
              speed_limits: npt.ArrayLike | None, reverse: bool,
              geometry: CarGeometry, depth: int = 0) -> SafetyResult:
    """Certify ``first`` against the walls, then the others against its motion.

    Cars sent out of the way that cannot go (another car in theirs) get the right of way
    too, up to ``_CHAIN_DEPTH`` links, and the cars in their way yield to them.

    Where the others cannot yield (no speeds meet every barrier, even driving out of the
    way), those in the way stop, ``first`` is braked only for an imminent contact with them
    (``RIGHT_OF_WAY_MARGIN_M``), and the others are certified again against that motion
    (``yield_failed``).
    """
    lead = np.flatnonzero(first)
    limits = None if speed_limits is None else np.asarray(speed_limits, dtype=np.float64)[lead]
    # The cars with the right of way among themselves and the walls only: no command passes
    # uncertified.
    own = certify_car_speeds(robot_ids[lead], x[lead], theta[lead], r[lead], wanted[lead],
                             settings, speed_limits=limits, reverse=reverse, geometry=geometry)
    sent = wanted.copy()
    sent[lead] = own.velocities
    heading = np.column_stack((np.cos(theta), np.sin(theta)))
    motion = moving.copy()
    motion[first] = _motion(sent, heading, reverse)[first]
    others = mask & ~first
    commands = wanted
    # The others yield early: their pairs with the leader keep YIELD_MARGIN_M, so that they
    # brake or drive out of its way while there is room to.
    early = _leader_margins(first, settings.margin_m, max(settings.margin_m, YIELD_MARGIN_M))
    result = certify_car_speeds(robot_ids, x, theta, r, commands, settings, controlled=others,
                                velocities=motion, speed_limits=speed_limits, reverse=reverse,
                                geometry=geometry, pair_margins=early)
    if not result.feasible and reverse:
        # Braking is not enough: the cars in the way drive out of it along their axes,
        # forward or back, as fast as the leader comes (a car cannot step aside).
        escape = _escapes(first, others, x, theta, r, motion, wanted,
                          replace(settings, margin_m=max(settings.margin_m, YIELD_MARGIN_M)),
                          geometry)
        if escape is not None:
            commands = escape
            result = certify_car_speeds(robot_ids, x, theta, r, commands, settings,
                                        controlled=others, velocities=motion,
                                        speed_limits=None, reverse=reverse, geometry=geometry,
                                        pair_margins=early)
            if not result.feasible and depth < _CHAIN_DEPTH:
                # A car on its way out is blocked by another: it goes first too, the
                # leader behind it (certified with it), the blocking car yields.
                movers = others & (escape != wanted).any(axis=1)
                chained = _yield_to(first | movers, robot_ids, x, theta, r, escape, mask,
                                    moving, settings, None, reverse, geometry, depth + 1)
                return chained
    interventions = own.interventions
    stopped = own.stopped_ids
    feasible = own.feasible
    yield_failed = not result.feasible
    if yield_failed:
        # The others cannot yield: the cars in the way stop (``result`` halted them) and the
        # leader keeps its way unless a contact with them is imminent: it is certified
        # against their motion with RIGHT_OF_WAY_MARGIN_M, not the margin the others keep
        # (filtered with them, it was braked by every follower the model drew near, stopped
        # and burst off to catch its path up).
        held = moving.copy()
        held[others] = _motion(result.velocities, heading, reverse)[others]
        # Every pair with the leader keeps RIGHT_OF_WAY_MARGIN_M (its walls stay as
        # ``own`` certified them).
        margins = _leader_margins(first, settings.margin_m, RIGHT_OF_WAY_MARGIN_M)
        braked = certify_car_speeds(robot_ids, x, theta, r, sent, settings,
                                    controlled=first, velocities=held,
                                    speed_limits=speed_limits, reverse=reverse,
                                    geometry=geometry, pair_margins=margins)
        sent[first] = braked.velocities[first]
        motion[first] = _motion(sent, heading, reverse)[first]
        interventions = _merged(own.interventions + tuple(
            item for item in braked.interventions if item.robot_id in robot_ids[lead]))
        stopped += braked.stopped_ids
        feasible = feasible and braked.feasible
        # The others again, against the leader's final motion and with the same margin
        # from it (a car behind a braked leader brakes too).
        result = certify_car_speeds(robot_ids, x, theta, r, commands, settings,
                                    controlled=others, velocities=motion,
                                    speed_limits=speed_limits if commands is wanted else None,
                                    reverse=reverse, geometry=geometry, pair_margins=margins)
        feasible = feasible and result.feasible
    velocities = result.velocities.copy()
    velocities[first] = sent[first]
    return SafetyResult(velocities=velocities,
                        interventions=interventions + result.interventions,
                        min_clearance_m=result.min_clearance_m, feasible=feasible,
                        stopped_ids=stopped + result.stopped_ids, yield_failed=yield_failed)


def _leader_margins(first: npt.NDArray[np.bool_], margin_m: float,
                    leader_margin_m: float) -> FloatArray:
    """Return ``pair_margins``: pairs with ``first`` keep ``leader_margin_m``, others ``margin_m``.

    (Never below 0: ``leader_margin_m`` under half ``margin_m`` is not met exactly.)
    """
    return np.where(first, max(2.0 * leader_margin_m - margin_m, 0.0), margin_m)


def _motion(commands: FloatArray, heading: FloatArray, reverse: bool) -> FloatArray:
    """Return the motion cars sent ``commands`` make now: along their headings (or back)."""
    speed = np.hypot(commands[:, 0], commands[:, 1])
    backing = reverse & (np.einsum('ij,ij->i', heading, commands) < 0.0)
    return np.where(backing, -speed, speed)[:, None] * heading


def _merged(interventions: tuple[Intervention, ...]) -> tuple[Intervention, ...]:
    """Return one intervention per robot: the first's desired, the last's filtered, all kinds."""
    by_robot: dict[int, Intervention] = {}
    for item in interventions:
        seen = by_robot.get(item.robot_id)
        by_robot[item.robot_id] = item if seen is None else replace(
            item, desired=seen.desired, kinds=seen.kinds | item.kinds,
            partners=tuple(dict.fromkeys(seen.partners + item.partners)),
            walls=tuple(dict.fromkeys(seen.walls + item.walls)))
    return tuple(by_robot.values())


def _escapes(first: npt.NDArray[np.bool_], others: npt.NDArray[np.bool_], x: FloatArray,
             theta: FloatArray, r: FloatArray, motion: FloatArray, wanted: FloatArray,
             settings: SafetySettings, geometry: CarGeometry) -> FloatArray | None:
    """Return ``wanted`` with the cars in the way of ``first`` sent out of it; None if none.

    A car is in the way when standing still would break its barrier with a car of ``first``
    (that car's motion alone closes in faster than the barrier allows). It is sent along its
    heading, or back, whichever leads away from that car, at the larger of its own desired
    speed and the closing speed (at most the speed limit).
    """
    centres = _ahead(x, theta, geometry.offset_m)
    heading = np.column_stack((np.cos(theta), np.sin(theta)))
    escape = wanted.copy()
    moved = False
    for lead in np.flatnonzero(first).tolist():
        d = centres - centres[lead]
        safe = r + r[lead] + settings.margin_m
        bound = np.maximum(settings.alpha(np.einsum('ij,ij->i', d, d) - safe ** 2), 0.0)
        closing = 2.0 * (d @ motion[lead])
        for car in np.flatnonzero(others & (closing > bound)).tolist():
            away = 1.0 if heading[car] @ d[car] >= 0.0 else -1.0
            speed = min(max(float(np.hypot(*wanted[car])),
                            float(closing[car]) / (2.0 * max(float(np.hypot(*d[car])), 1e-9))),
                        settings.max_speed_mps)
            escape[car] = away * speed * heading[car]
            moved = True
    return escape if moved else None


def _ahead(x: FloatArray, theta: FloatArray, offset_m: float) -> FloatArray:
    """Return the points ``offset_m`` ahead of poses ``x``, ``theta``."""
    if not offset_m:
        return x
    if x.shape != (len(theta), 2):
        raise SafetyError(f'positions must have shape ({len(theta)}, 2), got {x.shape}')
    return x + offset_m * np.column_stack((np.cos(theta), np.sin(theta)))


def _circles(x: FloatArray, theta: FloatArray, r: FloatArray, geometry: CarGeometry
             ) -> tuple[IntArray, FloatArray, FloatArray, FloatArray]:
    """Return each body circle's car, centre, radius and sideways swing per metre driven."""
    count = len(r)
    if not geometry.circles:
        return (np.arange(count), _ahead(x, theta, geometry.offset_m), r,
                np.full(count, geometry.lateral_ratio))
    per_car = len(geometry.circles)
    owner = np.repeat(np.arange(count), per_car)
    ahead = np.tile([a for a, _ in geometry.circles], count)
    heading = np.column_stack((np.cos(theta), np.sin(theta)))[owner]
    return (owner, x[owner] + ahead[:, None] * heading,
            np.tile([c for _, c in geometry.circles], count),
            geometry.lateral_ratio * np.abs(ahead) / geometry.offset_m)


def _circle_clearance(x: FloatArray, r: FloatArray, owner: IntArray) -> float:
    """Return the smallest clearance between circles of two different cars (inf if none)."""
    if len(r) < 2:
        return math.inf
    first, second = _pairs(len(r))
    other = owner[first] != owner[second]
    if not other.any():
        return math.inf
    first, second = first[other], second[other]
    distance = np.hypot(*(x[first] - x[second]).T)
    return float((distance - r[first] - r[second]).min())


def _car_constraints(x: FloatArray, r: FloatArray, direction: FloatArray, limit: FloatArray,
                     mask: npt.NDArray[np.bool_], moving: FloatArray,
                     settings: SafetySettings, lateral: FloatArray, owner: IntArray,
                     count: int, margins: FloatArray
                     ) -> tuple[FloatArray, FloatArray, list[tuple[str, int, int]]]:
    """Build A s <= b over the cars' speeds for the pair and wall barriers; label the rows.

    The rows are over body circles (``owner``: each circle's car, whose speed ``s`` moves
    it, one of ``count``), the arrays per circle. A circle moves at ``s (direction + k
    normal)``, ``|k| <= lateral``: each row takes the worst ``k``. Circles of one car are
    never a pair. Rows that cannot bind at any speeds within [0, limit] are left out; rows
    have unit norm; labels name the cars.
    """
    normal = np.column_stack((-direction[:, 1], direction[:, 0]))
    circles = len(r)
    row_blocks: list[FloatArray] = []
    bound_blocks: list[FloatArray] = []
    labels: list[tuple[str, int, int]] = []
    if circles >= 2:
        first, second = _pairs(circles)
        apart = owner[first] != owner[second]
        first, second = first[apart], second[apart]
        d = x[first] - x[second]
        distance_sq = np.einsum('ij,ij->i', d, d)
        safe = r[first] + r[second] + 0.5 * (margins[first] + margins[second])
        # -2 d.(v_i - v_j) <= alpha(h); inside the bound, at least not closing in. A robot
        # that is not commanded moves at its measured velocity: a known term, to the right.
        bound = np.maximum(settings.alpha(distance_sq - safe ** 2), 0.0)
        ci = 2.0 * (-np.einsum('ij,ij->i', d, direction[first])
                    + lateral[first] * np.abs(np.einsum('ij,ij->i', d, normal[first])))
        cj = 2.0 * (np.einsum('ij,ij->i', d, direction[second])
                    + lateral[second] * np.abs(np.einsum('ij,ij->i', d, normal[second])))
        bound = (bound + np.where(mask[first], 0.0, 2.0 * np.einsum('ij,ij->i', d, moving[first]))
                 - np.where(mask[second], 0.0, 2.0 * np.einsum('ij,ij->i', d, moving[second])))
        ci = np.where(mask[first], ci, 0.0)
        cj = np.where(mask[second], cj, 0.0)
        reach = np.maximum(ci, 0.0) * limit[first] + np.maximum(cj, 0.0) * limit[second]
        keep = np.flatnonzero((mask[first] | mask[second]) & (reach > bound))
        if keep.size:
            norm = np.maximum(np.hypot(ci[keep], cj[keep]), 1e-12)
            rows = np.zeros((keep.size, count))
            line = np.arange(keep.size)
            rows[line, owner[first[keep]]] = ci[keep] / norm
            rows[line, owner[second[keep]]] += cj[keep] / norm
            row_blocks.append(rows)
            bound_blocks.append(bound[keep] / norm)
            labels += [('pair', a, b) for a, b in
                       zip(owner[first[keep]].tolist(), owner[second[keep]].tolist())]
    for name, axis, h, sign in _wall_barriers(x, r, settings):
        bound = np.maximum(settings.alpha(h), 0.0)
        coefficient = sign * direction[:, axis] + lateral * np.abs(normal[:, axis])
        robots = np.flatnonzero(mask & (coefficient * limit > bound))
        if robots.size:
            rows = np.zeros((robots.size, count))
            rows[np.arange(robots.size), owner[robots]] = 1.0
            row_blocks.append(rows)
            bound_blocks.append(bound[robots] / coefficient[robots])
            labels += [(name, a, -1) for a in owner[robots].tolist()]
    if not row_blocks:
        return np.zeros((0, count)), np.zeros(0), []
    return np.vstack(row_blocks), np.concatenate(bound_blocks), labels
