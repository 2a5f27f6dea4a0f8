"""Robots, leaders, the leader's path and the arena as Foxglove scene entities.

Pure module: foxglove-sdk's message types, no rclpy, no ROS messages. Each builder returns
its entities by id (``foxglove.messages`` objects are write-only: the ids are kept beside
them, for the deletions). The objects are built straight from plain sequences: at 20 Hz for
two sites of 21 robots each robot costs a handful of SDK objects and nothing more (a robot's
body and heading arrow share one pose; a matrix's robots share one timestamp, size and
colour).

Positions are metres in the arena frame (z up), headings radians counter-clockwise from +x.
Entity ids are unique within one site's scene topic: ``robot/<site>/<id>`` (the site's own
states), ``remote/<site>/<id>`` (a peer's matrix as the site received it), ``leader/<site>``,
``remote/<site>/leader``, ``path`` and ``arena``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
import math

from foxglove.messages import (ArrowPrimitive, Color, CubePrimitive, CylinderPrimitive,
                               KeyValuePair, LinePrimitive, LinePrimitiveLineType, Point3, Pose,
                               Quaternion, SceneEntity, SceneEntityDeletion,
                               SceneEntityDeletionType, SpherePrimitive, TextPrimitive,
                               Timestamp, Vector3)
from swarm_msgs_py.state_matrix import NO_LEADER
from swarm_viz.errors import VizError

Rgb = tuple[float, float, float]
Entities = dict[str, SceneEntity]

# The controller's marker colours (and the paper's figures): UCLA blue, UC red; other sites
# take the extra colours in the order they are first drawn.
SITE_RGB: dict[str, Rgb] = {'ucla': (0.1, 0.3, 1.0), 'uc': (1.0, 0.15, 0.1)}
EXTRA_RGB: tuple[Rgb, ...] = ((0.1, 0.7, 0.2), (1.0, 0.6, 0.0), (0.6, 0.2, 0.8),
                              (0.5, 0.3, 0.1))
LEADER_RGB: Rgb = (1.0, 0.84, 0.0)
HEADING_RGB: Rgb = (1.0, 1.0, 1.0)
# A peer's robots as this site received them: drawn see-through, so that a site's own robots
# and its peer's view of them (late by the link delay) can share one scene.
REMOTE_ALPHA = 0.35

BODY_SHAPES = ('box', 'cylinder')
LINE_THICKNESS_M = 0.01
LABEL_FONT_PX = 14.0
_FLOOR = Pose(position=Vector3(x=0.0, y=0.0, z=0.0),
              orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))


class Palette:
    """Colour of every site: the fixed ones first, then the extra colours in order of use."""

    def __init__(self, sites: Iterable[str] = ()) -> None:
        self._rgb = dict(SITE_RGB)
        self._extra = 0
        for site in sites:
            self.rgb(site)

    def rgb(self, site: str) -> Rgb:
        """Return the site's colour, giving a new site the next extra colour (they repeat)."""
        if site not in self._rgb:
            self._rgb[site] = EXTRA_RGB[self._extra % len(EXTRA_RGB)]
            self._extra += 1
        return self._rgb[site]


@dataclass(frozen=True)
class Body:
    """How a robot is drawn: a box or an (elliptic) cylinder, length along its heading.

    Attributes:
        shape: ``box`` or ``cylinder``.
        length: Size along the heading, m.
        width: Size across, m.
        height: Size up, m.

    """

    shape: str = 'box'
    length: float = 0.06
    width: float = 0.06
    height: float = 0.03

    def __post_init__(self) -> None:
        """Reject an unknown shape or a size that is not a positive finite length."""
        if self.shape not in BODY_SHAPES:
            raise VizError(f'body shape {self.shape!r} is not one of {", ".join(BODY_SHAPES)}')
        for name in ('length', 'width', 'height'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise VizError(f'body {name} must be a positive length in m, got {value}')


@dataclass(frozen=True)
class Arena:
    """A site's arena outline: the corners with the smallest and the largest x, y, m."""

    low: tuple[float, float]
    high: tuple[float, float]

    def __post_init__(self) -> None:
        """Reject corners that do not span a rectangle."""
        if not all(math.isfinite(v) for v in (*self.low, *self.high)):
            raise VizError(f'arena corners must be finite, got {self.low} and {self.high}')
        if not (self.low[0] < self.high[0] and self.low[1] < self.high[1]):
            raise VizError(f'arena min {list(self.low)} must be below arena max '
                           f'{list(self.high)} in x and in y')


@dataclass(frozen=True)
class Swarm:
    """One matrix's robots as plain sequences (a validated StateMatrix; no numpy needed).

    Attributes:
        site: The site that measured them.
        frame_id: Their frame.
        stamp_ns: Measurement time, ns.
        leader_id: The leader's id among ``ids``, or ``NO_LEADER``.
        ids: Robot ids.
        x: Positions along x, m.
        y: Positions along y, m.
        theta: Headings, rad.

    """

    site: str
    frame_id: str
    stamp_ns: int
    leader_id: int
    ids: Sequence[int]
    x: Sequence[float]
    y: Sequence[float]
    theta: Sequence[float]


def timestamp(stamp_ns: int) -> Timestamp:
    """Return the SDK timestamp of nanoseconds since the epoch."""
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return Timestamp(sec, nsec)


def colour(rgb: Rgb, alpha: float = 1.0) -> Color:
    """Return an SDK colour."""
    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=alpha)


def pose(x: float, y: float, z: float, heading: float = 0.0) -> Pose:
    """Return the pose at (x, y, z) turned by ``heading`` about z."""
    half = 0.5 * heading
    return Pose(position=Vector3(x=x, y=y, z=z),
                orientation=Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half)))


def robot_entities(swarm: Swarm, rgb: Rgb, body: Body, remote: bool = False) -> Entities:
    """Return one entity per robot of ``swarm``: its body and a heading arrow.

    The arrow starts at the body's centre and ends half a body length beyond its front, so
    its head shows the heading from any side.

    Args:
        swarm: One matrix's robots.
        rgb: The colour of the matrix's site.
        body: How to draw a robot.
        remote: The matrix is a peer's, as received (``remote/states``): drawn see-through,
            with ids under ``remote/``.

    """
    prefix = f'{"remote" if remote else "robot"}/{swarm.site}/'
    alpha = REMOTE_ALPHA if remote else 1.0
    body_colour, arrow_colour = colour(rgb, alpha), colour(HEADING_RGB, alpha)
    size = Vector3(x=body.length, y=body.width, z=body.height)
    shaft, head = 0.6 * body.length, 0.4 * body.length
    shaft_diameter, head_diameter = 0.15 * body.width, 0.35 * body.width
    frame_id, stamp, z = swarm.frame_id, timestamp(swarm.stamp_ns), 0.5 * body.height
    box = body.shape == 'box'
    entities = {}
    for robot_id, x, y, heading in zip(swarm.ids, swarm.x, swarm.y, swarm.theta):
        half = 0.5 * heading
        centre = Pose(position=Vector3(x=x, y=y, z=z),
                      orientation=Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half)))
        arrow = ArrowPrimitive(pose=centre, shaft_length=shaft, shaft_diameter=shaft_diameter,
                               head_length=head, head_diameter=head_diameter,
                               color=arrow_colour)
        entity_id = f'{prefix}{robot_id}'
        if box:
            entities[entity_id] = SceneEntity(
                timestamp=stamp, frame_id=frame_id, id=entity_id, arrows=[arrow],
                cubes=[CubePrimitive(pose=centre, size=size, color=body_colour)])
        else:
            entities[entity_id] = SceneEntity(
                timestamp=stamp, frame_id=frame_id, id=entity_id, arrows=[arrow],
                cylinders=[CylinderPrimitive(pose=centre, size=size, bottom_scale=1.0,
                                             top_scale=1.0, color=body_colour)])
    return entities


def leader_entity(swarm: Swarm, body: Body, remote: bool = False) -> Entities:
    """Return the marker over the leader of ``swarm`` (a sphere and a label); none if none.

    ``remote``: the matrix is a peer's, as received; the marker is then see-through too.
    """
    if swarm.leader_id == NO_LEADER:
        return {}
    index = list(swarm.ids).index(swarm.leader_id)
    x, y = swarm.x[index], swarm.y[index]
    diameter = 0.6 * max(body.length, body.width)
    above = body.height * 1.2 + diameter
    rgba = colour(LEADER_RGB, REMOTE_ALPHA if remote else 1.0)
    entity_id = f'remote/{swarm.site}/leader' if remote else f'leader/{swarm.site}'
    return {entity_id: SceneEntity(
        timestamp=timestamp(swarm.stamp_ns), frame_id=swarm.frame_id, id=entity_id,
        metadata=[KeyValuePair(key='site', value=swarm.site),
                  KeyValuePair(key='id', value=str(swarm.leader_id))],
        spheres=[SpherePrimitive(pose=pose(x, y, above), color=rgba,
                                 size=Vector3(x=diameter, y=diameter, z=diameter))],
        texts=[TextPrimitive(pose=pose(x, y, above + diameter), billboard=True,
                             font_size=LABEL_FONT_PX, scale_invariant=True, color=rgba,
                             text=f'leader {swarm.site}/{swarm.leader_id}')])}


def path_entity(points: Sequence[tuple[float, float]], frame_id: str, rgb: Rgb,
                stamp_ns: int) -> Entities:
    """Return the leader's path as a line strip on the floor."""
    return {'path': _line('path', LinePrimitiveLineType.LineStrip, points, frame_id,
                          colour(rgb, 0.6), stamp_ns)}


def arena_entity(arena: Arena, frame_id: str, rgb: Rgb, stamp_ns: int) -> Entities:
    """Return the arena's outline as a closed line on the floor."""
    (x0, y0), (x1, y1) = arena.low, arena.high
    return {'arena': _line('arena', LinePrimitiveLineType.LineLoop,
                           [(x0, y0), (x1, y0), (x1, y1), (x0, y1)], frame_id, colour(rgb),
                           stamp_ns)}


def _line(entity_id: str, kind: LinePrimitiveLineType, points: Sequence[tuple[float, float]],
          frame_id: str, rgba: Color, stamp_ns: int) -> SceneEntity:
    return SceneEntity(
        timestamp=timestamp(stamp_ns), frame_id=frame_id, id=entity_id,
        lines=[LinePrimitive(type=kind, pose=_FLOOR, thickness=LINE_THICKNESS_M,
                             scale_invariant=False, color=rgba,
                             points=[Point3(x=x, y=y, z=0.0) for x, y in points])])


def deletions(ids: Iterable[str], stamp_ns: int) -> list[SceneEntityDeletion]:
    """Return the deletions of the entities ``ids`` (in order of id)."""
    stamp = timestamp(stamp_ns)
    return [SceneEntityDeletion(timestamp=stamp, type=SceneEntityDeletionType.MatchingId,
                                id=entity_id) for entity_id in sorted(ids)]
