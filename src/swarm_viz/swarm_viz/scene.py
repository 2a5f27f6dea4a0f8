"""Robots, leaders, the leader's path and the arena as Foxglove scene entities (plain dicts).

Pure module: no rclpy, no messages, no foxglove-sdk. The dicts carry the field names of the
``foxglove.SceneUpdate`` schema (its protobuf names), so ``swarm_viz.encode`` turns them into
SDK messages one to one, and a test compares them with what a client decodes.

Positions are metres in the arena frame (z up), headings radians counter-clockwise from +x.
Entity ids are unique within one site's scene topic: ``robot/<site>/<id>`` (the site's own
states), ``remote/<site>/<id>`` (a peer's matrix as the site received it), ``leader/<site>``,
``remote/<site>/leader``, ``path`` and ``arena``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
import math
from typing import Any

from swarm_msgs_py.state_matrix import SiteStates
from swarm_viz.errors import VizError

Rgb = tuple[float, float, float]
Entity = dict[str, Any]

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
LINE_STRIP = 0  # foxglove.LinePrimitive.Type
LINE_LOOP = 1
MATCHING_ID = 0  # foxglove.SceneEntityDeletion.Type
LINE_THICKNESS_M = 0.01
LABEL_FONT_PX = 14.0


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


def timestamp(stamp_ns: int) -> dict[str, int]:
    """Return a ``google.protobuf.Timestamp`` dict for nanoseconds since the epoch."""
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return {'sec': sec, 'nsec': nsec}


def colour(rgb: Rgb, alpha: float = 1.0) -> dict[str, float]:
    """Return a ``foxglove.Color`` dict."""
    return {'r': rgb[0], 'g': rgb[1], 'b': rgb[2], 'a': alpha}


def pose(x: float, y: float, z: float, heading: float = 0.0) -> dict[str, Any]:
    """Return a ``foxglove.Pose`` dict at (x, y, z) turned by ``heading`` about z."""
    half = 0.5 * heading
    return {'position': {'x': x, 'y': y, 'z': z},
            'orientation': {'x': 0.0, 'y': 0.0, 'z': math.sin(half), 'w': math.cos(half)}}


def robot_entities(states: SiteStates, rgb: Rgb, body: Body, remote: bool = False
                   ) -> list[Entity]:
    """Return one entity per robot of ``states``: its body and a heading arrow.

    Args:
        states: One matrix (validated arrays).
        rgb: The colour of the matrix's site.
        body: How to draw a robot.
        remote: The matrix is a peer's, as received (``remote/states``): drawn see-through,
            with ids under ``remote/``.

    """
    kind = 'remote' if remote else 'robot'
    alpha = REMOTE_ALPHA if remote else 1.0
    body_colour = colour(rgb, alpha)
    arrow_colour = colour(HEADING_RGB, alpha)
    size = {'x': body.length, 'y': body.width, 'z': body.height}
    frame_id = states.frame_id
    stamp = timestamp(states.stamp_ns)
    source = {'key': 'topic', 'value': 'remote/states' if remote else 'states'}
    site = {'key': 'site', 'value': states.site}
    entities = []
    for robot_id, (x, y), heading in zip(states.ids.tolist(), states.positions.tolist(),
                                         states.theta.tolist()):
        centre = pose(x, y, 0.5 * body.height, heading)
        shape: dict[str, Any] = {'pose': centre, 'size': size, 'color': body_colour}
        entity: Entity = {
            'timestamp': stamp, 'frame_id': frame_id, 'id': f'{kind}/{states.site}/{robot_id}',
            'metadata': [site, {'key': 'id', 'value': str(robot_id)}, source],
            'arrows': [_heading_arrow(x, y, heading, body, arrow_colour)]}
        if body.shape == 'box':
            entity['cubes'] = [shape]
        else:
            entity['cylinders'] = [{**shape, 'bottom_scale': 1.0, 'top_scale': 1.0}]
        entities.append(entity)
    return entities


def _heading_arrow(x: float, y: float, heading: float, body: Body, rgba: dict[str, float]
                   ) -> dict[str, Any]:
    # From the centre, just above the body, to half a body length beyond its front.
    return {'pose': pose(x, y, body.height * 1.05, heading),
            'shaft_length': 0.6 * body.length, 'shaft_diameter': 0.15 * body.width,
            'head_length': 0.4 * body.length, 'head_diameter': 0.35 * body.width,
            'color': rgba}


def leader_entity(states: SiteStates, body: Body, remote: bool = False) -> Entity | None:
    """Return the marker over the leader of ``states`` (a sphere and a label), or None.

    ``remote``: the matrix is a peer's, as received; the marker is then see-through too.
    """
    index = states.leader_index
    if index is None:
        return None
    x, y = states.positions[index].tolist()
    diameter = 0.6 * max(body.length, body.width)
    above = body.height * 1.2 + diameter
    rgba = colour(LEADER_RGB, REMOTE_ALPHA if remote else 1.0)
    return {
        'timestamp': timestamp(states.stamp_ns), 'frame_id': states.frame_id,
        'id': f'remote/{states.site}/leader' if remote else f'leader/{states.site}',
        'metadata': [{'key': 'site', 'value': states.site},
                     {'key': 'id', 'value': str(states.leader_id)}],
        'spheres': [{'pose': pose(x, y, above), 'color': rgba,
                     'size': {'x': diameter, 'y': diameter, 'z': diameter}}],
        'texts': [{'pose': pose(x, y, above + diameter), 'billboard': True,
                   'font_size': LABEL_FONT_PX, 'scale_invariant': True,
                   'color': rgba, 'text': f'leader {states.site}/{states.leader_id}'}]}


def path_entity(points: Sequence[tuple[float, float]], frame_id: str, rgb: Rgb,
                stamp_ns: int) -> Entity:
    """Return the leader's path as a line strip on the floor."""
    return {'timestamp': timestamp(stamp_ns), 'frame_id': frame_id, 'id': 'path',
            'lines': [_line(LINE_STRIP, points, colour(rgb, 0.6))]}


def arena_entity(arena: Arena, frame_id: str, rgb: Rgb, stamp_ns: int) -> Entity:
    """Return the arena's outline as a closed line on the floor."""
    (x0, y0), (x1, y1) = arena.low, arena.high
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    return {'timestamp': timestamp(stamp_ns), 'frame_id': frame_id, 'id': 'arena',
            'lines': [_line(LINE_LOOP, corners, colour(rgb))]}


def _line(kind: int, points: Sequence[tuple[float, float]], rgba: dict[str, float]
          ) -> dict[str, Any]:
    return {'type': kind, 'pose': pose(0.0, 0.0, 0.0), 'thickness': LINE_THICKNESS_M,
            'scale_invariant': False, 'color': rgba,
            'points': [{'x': x, 'y': y, 'z': 0.0} for x, y in points]}


def deletions(ids: Iterable[str], stamp_ns: int) -> list[dict[str, Any]]:
    """Return ``SceneEntityDeletion`` dicts that remove the entities ``ids``."""
    stamp = timestamp(stamp_ns)
    return [{'timestamp': stamp, 'type': MATCHING_ID, 'id': entity_id}
            for entity_id in sorted(ids)]
