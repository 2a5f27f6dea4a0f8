"""The arena file: reference tags fixed at known arena coordinates, and the robots' tags.

Pure module. All coordinates are in the arena frame: metres, x along the long side, y across,
origin at the arena corner; headings in radians counter-clockwise from +x. A tag's heading is
the direction from its centre to the midpoint of its printed top edge. Tag sizes are the side of
the black square (the outer edge of the black border), in metres.

Example (see config/arena_example.yaml)::

    arena: {size_m: [2.0, 1.5], dictionary: apriltag_36h11}
    reference_tags:
      - {id: 500, x: 0.06, y: 0.06, theta: 0.0, size_m: 0.08}
    robot_defaults: {tag_size_m: 0.04, heading_offset_rad: 0.0, tag_offset_m: [0.0, 0.0],
                     tag_height_m: 0.0}
    robots:
      - {id: 1}
      - {id: 2, heading_offset_rad: 1.5708, tag_offset_m: [0.01, 0.0]}
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
import math
import pathlib
from typing import Any

import numpy as np
import numpy.typing as npt
from overhead_tracker.errors import ArenaError
from swarm_msgs_py.yaml_file import read_yaml

FloatArray = npt.NDArray[np.float64]


def tag_corners(x: float, y: float, theta: float, size: float) -> FloatArray:
    """Return the arena coordinates of a tag's corners, shape (4, 2), m.

    The order is the detector's: top-left, top-right, bottom-right, bottom-left of the printed
    tag, so corner i of a detection matches row i.

    Args:
        x: Tag centre, arena x, m.
        y: Tag centre, arena y, m.
        theta: Tag heading (centre to the top edge midpoint), rad.
        size: Side of the black square, m.

    """
    half = size / 2.0
    # Tag-local frame: +b towards the top edge, +a to the right of it seen from above.
    local = np.array([[-half, half], [half, half], [half, -half], [-half, -half]])
    phi = theta - math.pi / 2.0
    rotation = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    return np.asarray(local @ rotation.T + np.array([x, y]), dtype=np.float64)


@dataclass(frozen=True)
class ReferenceTag:
    """A tag fixed on the arena floor at a known pose.

    Attributes:
        tag_id: Tag id in the arena's dictionary.
        x: Centre, arena x, m.
        y: Centre, arena y, m.
        theta: Heading of the printed top edge, rad.
        size_m: Side of the black square, m.

    """

    tag_id: int
    x: float
    y: float
    theta: float
    size_m: float

    def corners(self) -> FloatArray:
        """Arena coordinates of the four corners, detector order, shape (4, 2), m."""
        return tag_corners(self.x, self.y, self.theta, self.size_m)


@dataclass(frozen=True)
class RobotTag:
    """The tag on one robot and where it sits on the robot.

    Attributes:
        tag_id: Tag id, also the robot id in StateMatrix.
        tag_size_m: Side of the black square, m.
        heading_offset_rad: Robot heading minus tag heading, rad.
        tag_offset_m: Tag centre in the robot frame (x forward, y left), m.
        tag_height_m: Height of the tag above the floor (the plane of the reference tags), m;
            its parallax is corrected when the camera's intrinsics are known.

    """

    tag_id: int
    tag_size_m: float
    heading_offset_rad: float = 0.0
    tag_offset_m: tuple[float, float] = (0.0, 0.0)
    tag_height_m: float = 0.0


@dataclass(frozen=True)
class Arena:
    """The arena: its size, tag dictionary, reference tags and robots.

    Attributes:
        size_m: Arena extent (x, y), m.
        dictionary: Tag dictionary name (see detection.DICTIONARIES).
        reference_tags: Reference tags by id.
        robots: Robot tags by id.
        default_robot: Settings for tags that are neither reference nor listed robots, or
            None to ignore such tags (they still appear in the raw detections).

    """

    size_m: tuple[float, float]
    dictionary: str
    reference_tags: dict[int, ReferenceTag]
    robots: dict[int, RobotTag]
    default_robot: RobotTag | None = field(default=None)

    def robot(self, tag_id: int) -> RobotTag | None:
        """Return the robot settings for a tag id, or None when the tag is not a robot."""
        if tag_id in self.reference_tags:
            return None
        found = self.robots.get(tag_id)
        if found is not None:
            return found
        if self.default_robot is None:
            return None
        return RobotTag(tag_id=tag_id, tag_size_m=self.default_robot.tag_size_m,
                        heading_offset_rad=self.default_robot.heading_offset_rad,
                        tag_offset_m=self.default_robot.tag_offset_m,
                        tag_height_m=self.default_robot.tag_height_m)


def _number(entry: dict[str, Any], key: str, where: str, default: float | None = None,
            positive: bool = False) -> float:
    value = entry.get(key, default)
    if value is None:
        raise ArenaError(f'{where}: missing "{key}"')
    try:
        number = float(value)
    except (TypeError, ValueError) as error:
        raise ArenaError(f'{where}: "{key}" must be a number, got {value!r}') from error
    if not math.isfinite(number) or (positive and number <= 0.0):
        raise ArenaError(f'{where}: "{key}" must be {"positive" if positive else "finite"}, '
                         f'got {value!r}')
    return number


def _pair(entry: dict[str, Any], key: str, where: str,
          default: tuple[float, float]) -> tuple[float, float]:
    value = entry.get(key, default)
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ArenaError(f'{where}: "{key}" must be a pair [a, b], got {value!r}')
    pair = {'a': value[0], 'b': value[1]}
    return (_number(pair, 'a', f'{where}.{key}'), _number(pair, 'b', f'{where}.{key}'))


def _tag_id(entry: dict[str, Any], where: str) -> int:
    value = entry.get('id')
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ArenaError(f'{where}: "id" must be a non-negative integer, got {value!r}')
    return value


def _robot(entry: dict[str, Any], where: str, defaults: dict[str, Any],
           tag_id: int) -> RobotTag:
    merged = {**defaults, **entry}
    return RobotTag(
        tag_id=tag_id,
        tag_size_m=_number(merged, 'tag_size_m', where, positive=True),
        heading_offset_rad=_number(merged, 'heading_offset_rad', where, default=0.0),
        tag_offset_m=_pair(merged, 'tag_offset_m', where, (0.0, 0.0)),
        tag_height_m=_number(merged, 'tag_height_m', where, default=0.0))


def _tag_entries(document: dict[str, Any], key: str, source: str,
                 what: str) -> Iterator[tuple[int, dict[str, Any], str]]:
    """Yield (id, entry, where) per entry of a tag list; ArenaError if one is bad or repeated."""
    seen: set[int] = set()
    for index, entry in enumerate(document.get(key) or []):
        where = f'{source}: {key}[{index}]'
        if not isinstance(entry, dict):
            raise ArenaError(f'{where}: expected a mapping')
        tag_id = _tag_id(entry, where)
        if tag_id in seen:
            raise ArenaError(f'{where}: duplicate {what} id {tag_id}')
        seen.add(tag_id)
        yield tag_id, entry, where


def parse_arena(document: Any, source: str = 'arena') -> Arena:
    """Build an Arena from a parsed YAML document; raise ArenaError naming the problem."""
    if not isinstance(document, dict):
        raise ArenaError(f'{source}: expected a mapping at the top level')
    header = document.get('arena')
    if not isinstance(header, dict):
        raise ArenaError(f'{source}: missing "arena" section with size_m')
    size = _pair(header, 'size_m', f'{source}: arena', (math.nan, math.nan))
    if not (size[0] > 0 and size[1] > 0):
        raise ArenaError(f'{source}: arena.size_m must be two positive lengths, got {size}')
    dictionary = str(header.get('dictionary', 'apriltag_36h11'))
    references: dict[int, ReferenceTag] = {}
    for tag_id, entry, where in _tag_entries(document, 'reference_tags', source,
                                             'reference tag'):
        references[tag_id] = ReferenceTag(
            tag_id=tag_id, x=_number(entry, 'x', where), y=_number(entry, 'y', where),
            theta=_number(entry, 'theta', where, default=0.0),
            size_m=_number(entry, 'size_m', where, positive=True))
    if not references:
        raise ArenaError(f'{source}: needs at least one entry in "reference_tags"')
    defaults = document.get('robot_defaults') or {}
    if not isinstance(defaults, dict):
        raise ArenaError(f'{source}: robot_defaults must be a mapping')
    robots: dict[int, RobotTag] = {}
    for tag_id, entry, where in _tag_entries(document, 'robots', source, 'robot'):
        if tag_id in references:
            raise ArenaError(f'{where}: id {tag_id} is also a reference tag')
        robots[tag_id] = _robot(entry, where, defaults, tag_id)
    default_robot = None
    if document.get('track_unlisted_tags', False):
        default_robot = _robot({}, f'{source}: robot_defaults', defaults, 0)
    return Arena(size_m=size, dictionary=dictionary, reference_tags=references, robots=robots,
                 default_robot=default_robot)


def load_arena(path: str | pathlib.Path) -> Arena:
    """Read and validate an arena YAML file; raise ArenaError naming the problem."""
    return parse_arena(read_yaml(path, 'arena file', ArenaError), str(path))
