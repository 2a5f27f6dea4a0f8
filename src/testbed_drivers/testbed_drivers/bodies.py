"""Robot bodies in the plane: footprints, clearances, contacts with each other and the walls.

Pure module. Arena-frame metres and radians. A footprint is a circle (Khepera III, the ideal
robot) or a rectangle (UCLA micro-car) whose centre may lie ahead of the pose's point (a
car's pose is its rear axle). A ``Body`` is a footprint placed at a pose.

Clearance is the distance between two outlines, negative when they overlap (then minus the
penetration depth: the shortest translation that separates them). All cases are exact:

- circle-circle: centre distance minus the radii;
- circle-rectangle: signed distance from the centre to the rectangle, minus the radius;
- rectangle-rectangle: the separating axis test over the four edge normals; when an axis
  separates them, the distance is the smallest vertex-to-rectangle distance (two disjoint
  convex polygons are closest at a vertex of one); when none does, the smallest overlap over
  the axes is the penetration depth (in 2-D it lies along an edge normal).

Contacts between bodies are counted in ``contacts``.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

from testbed_drivers.errors import FleetError


@dataclass(frozen=True)
class Circle:
    """A round body centred on the pose's point (Khepera III: 130 mm across)."""

    radius_m: float

    def __post_init__(self) -> None:
        """Reject a radius that is not a positive number."""
        if not math.isfinite(self.radius_m) or self.radius_m <= 0.0:
            raise FleetError(f'a circle footprint needs radius_m > 0, got {self.radius_m}')

    @property
    def bounding_radius_m(self) -> float:
        """Radius of the smallest circle about the body's centre that holds the body, m."""
        return self.radius_m

    @property
    def reach_m(self) -> float:
        """Distance from the pose's point to the farthest point of the body, m."""
        return self.radius_m

    def describe(self) -> str:
        """Return e.g. ``circle 130 mm across``."""
        return f'circle {2000 * self.radius_m:g} mm across'


@dataclass(frozen=True)
class Rectangle:
    """A rectangular body along the heading (UCLA micro-car: 101.6 x 50.8 mm).

    Attributes:
        length_m: Extent along the heading, m.
        width_m: Extent across the heading, m.
        center_offset_m: The rectangle's centre lies this far ahead of the pose's point, m
            (rear-axle bicycle model: half the wheelbase for symmetric overhangs).

    """

    length_m: float
    width_m: float
    center_offset_m: float = 0.0

    def __post_init__(self) -> None:
        """Reject non-positive sides and a non-finite offset."""
        for name in ('length_m', 'width_m'):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0.0:
                raise FleetError(f'a rectangle footprint needs {name} > 0, got {value}')
        if not math.isfinite(self.center_offset_m):
            raise FleetError(f'center_offset_m must be finite, got {self.center_offset_m}')

    @property
    def bounding_radius_m(self) -> float:
        """Radius of the smallest circle about the body's centre that holds the body, m."""
        return 0.5 * math.hypot(self.length_m, self.width_m)

    @property
    def reach_m(self) -> float:
        """Distance from the pose's point to the farthest point of the body, m."""
        return math.hypot(0.5 * self.length_m + abs(self.center_offset_m), 0.5 * self.width_m)

    def describe(self) -> str:
        """Return e.g. ``rectangle 101.6 x 50.8 mm, centre 37.5 mm ahead of the pose``."""
        text = f'rectangle {1000 * self.length_m:g} x {1000 * self.width_m:g} mm'
        if self.center_offset_m:
            text += f', centre {1000 * self.center_offset_m:g} mm ahead of the pose'
        return text


Footprint = Circle | Rectangle


@dataclass(frozen=True)
class Body:
    """A footprint placed in the arena: its outline's centre (x, y) and heading."""

    footprint: Footprint
    x: float
    y: float
    theta: float

    @classmethod
    def at_pose(cls, footprint: Footprint, x: float, y: float, theta: float) -> Body:
        """Place ``footprint`` for a robot whose pose is (x, y, theta)."""
        offset = footprint.center_offset_m if isinstance(footprint, Rectangle) else 0.0
        return cls(footprint, x + offset * math.cos(theta), y + offset * math.sin(theta), theta)

    def moved(self, dx: float, dy: float) -> Body:
        """Return this body translated by (dx, dy)."""
        return Body(self.footprint, self.x + dx, self.y + dy, self.theta)

    def half_extents(self) -> tuple[float, float]:
        """Return the half sizes of the body's axis-aligned bounding box (x, y), m."""
        footprint = self.footprint
        if isinstance(footprint, Circle):
            return footprint.radius_m, footprint.radius_m
        c, s = abs(math.cos(self.theta)), abs(math.sin(self.theta))
        hl, hw = 0.5 * footprint.length_m, 0.5 * footprint.width_m
        return hl * c + hw * s, hl * s + hw * c

    def corners(self) -> list[tuple[float, float]]:
        """List the four vertices of a rectangle, counter-clockwise (none for a circle)."""
        footprint = self.footprint
        if isinstance(footprint, Circle):
            return []
        c, s = math.cos(self.theta), math.sin(self.theta)
        hl, hw = 0.5 * footprint.length_m, 0.5 * footprint.width_m
        return [(self.x + c * a - s * b, self.y + s * a + c * b)
                for a, b in ((hl, -hw), (hl, hw), (-hl, hw), (-hl, -hw))]


def wall_clearance(body: Body, arena_min: tuple[float, float],
                   arena_max: tuple[float, float]) -> float:
    """Return the distance from the body to the nearest arena wall (negative: through it), m."""
    ex, ey = body.half_extents()
    return min(body.x - ex - arena_min[0], arena_max[0] - body.x - ex,
               body.y - ey - arena_min[1], arena_max[1] - body.y - ey)


def inside_walls(body: Body, arena_min: tuple[float, float],
                 arena_max: tuple[float, float]) -> Body:
    """Return the body moved (only as far as needed) so that it is inside the walls."""
    ex, ey = body.half_extents()
    x = min(max(body.x, arena_min[0] + ex), arena_max[0] - ex)
    y = min(max(body.y, arena_min[1] + ey), arena_max[1] - ey)
    return body if (x, y) == (body.x, body.y) else Body(body.footprint, x, y, body.theta)


def _box_frame(px: float, py: float, box: Body) -> tuple[float, float]:
    """Return the point (px, py) in the rectangle's own frame (centre, heading)."""
    c, s = math.cos(box.theta), math.sin(box.theta)
    dx, dy = px - box.x, py - box.y
    return c * dx + s * dy, -s * dx + c * dy


def _point_to_box(px: float, py: float, box: Body, rectangle: Rectangle) -> float:
    """Return the distance from a point outside (or on) the rectangle to it, m."""
    lx, ly = _box_frame(px, py, box)
    return math.hypot(max(abs(lx) - 0.5 * rectangle.length_m, 0.0),
                      max(abs(ly) - 0.5 * rectangle.width_m, 0.0))


def _circle_circle(a: Body, ra: float, b: Body, rb: float) -> tuple[float, float, float]:
    dx, dy = b.x - a.x, b.y - a.y
    distance = math.hypot(dx, dy)
    if distance == 0.0:
        return -(ra + rb), 1.0, 0.0
    return distance - ra - rb, dx / distance, dy / distance


def _box_circle(box: Body, rectangle: Rectangle, circle: Body,
                radius: float) -> tuple[float, float, float]:
    """Return (clearance, unit normal from the box towards the circle)."""
    hl, hw = 0.5 * rectangle.length_m, 0.5 * rectangle.width_m
    lx, ly = _box_frame(circle.x, circle.y, box)
    qx, qy = abs(lx) - hl, abs(ly) - hw
    if qx > 0.0 or qy > 0.0:
        nx, ny = lx - min(max(lx, -hl), hl), ly - min(max(ly, -hw), hw)
        distance = math.hypot(nx, ny)
        signed, nx, ny = distance, nx / distance, ny / distance
    elif qx > qy:
        signed, nx, ny = qx, math.copysign(1.0, lx), 0.0
    else:
        signed, nx, ny = qy, 0.0, math.copysign(1.0, ly)
    c, s = math.cos(box.theta), math.sin(box.theta)
    return signed - radius, c * nx - s * ny, s * nx + c * ny


def _box_box(a: Body, ra: Rectangle, b: Body, rb: Rectangle) -> tuple[float, float, float]:
    """Separating axis test; exact distance from the vertices when an axis separates."""
    dx, dy = b.x - a.x, b.y - a.y
    axes_a = _axes(a.theta)
    axes_b = _axes(b.theta)
    best, bx, by = math.inf, 1.0, 0.0
    for ux, uy in axes_a + axes_b:
        along = dx * ux + dy * uy
        overlap = (_projected_radius(ra, axes_a, ux, uy) + _projected_radius(rb, axes_b, ux, uy)
                   - abs(along))
        if overlap < best:
            sign = 1.0 if along >= 0.0 else -1.0
            best, bx, by = overlap, sign * ux, sign * uy
    if best > 0.0:
        return -best, bx, by
    distance = min(min(_point_to_box(px, py, b, rb) for px, py in a.corners()),
                   min(_point_to_box(px, py, a, ra) for px, py in b.corners()))
    return distance, bx, by


def _axes(theta: float) -> list[tuple[float, float]]:
    c, s = math.cos(theta), math.sin(theta)
    return [(c, s), (-s, c)]


def _projected_radius(rectangle: Rectangle, axes: list[tuple[float, float]], ux: float,
                      uy: float) -> float:
    (ex, ey), (fx, fy) = axes
    return (0.5 * rectangle.length_m * abs(ex * ux + ey * uy)
            + 0.5 * rectangle.width_m * abs(fx * ux + fy * uy))


def separation(a: Body, b: Body) -> tuple[float, float, float]:
    """Return (clearance m, nx, ny): the signed outline distance and a unit vector from a to b.

    When the bodies overlap, moving b by ``-clearance`` along (nx, ny) (or a the other way)
    is the shortest translation that makes them touch. When they are apart the vector is
    only a direction from a towards b.
    """
    fa, fb = a.footprint, b.footprint
    if isinstance(fa, Circle) and isinstance(fb, Circle):
        return _circle_circle(a, fa.radius_m, b, fb.radius_m)
    if isinstance(fa, Rectangle) and isinstance(fb, Circle):
        return _box_circle(a, fa, b, fb.radius_m)
    if isinstance(fa, Circle) and isinstance(fb, Rectangle):
        gap, nx, ny = _box_circle(b, fb, a, fa.radius_m)
        return gap, -nx, -ny
    if isinstance(fa, Rectangle) and isinstance(fb, Rectangle):
        return _box_box(a, fa, b, fb)
    raise FleetError(f'no clearance between footprints {fa!r} and {fb!r}')


def clearance(a: Body, b: Body) -> float:
    """Return the distance between the outlines of a and b, m (negative: overlapping)."""
    return separation(a, b)[0]


def centre_bound(a: Body, b: Body) -> float:
    """Return a lower bound of the clearance from the centres and the bounding radii."""
    return (math.hypot(b.x - a.x, b.y - a.y) - a.footprint.bounding_radius_m
            - b.footprint.bounding_radius_m)


def push_apart(bodies: dict[int, Body], arena_min: tuple[float, float],
               arena_max: tuple[float, float], passes: int = 4) -> dict[int, Body]:
    """Separate overlapping bodies (inside the walls) along the shortest separating direction.

    Of an overlapping pair, the first moves half the penetration away, then the second the
    rest, then the first whatever is still left; each move stops at the walls (the walls
    win), so a body against a wall stays there and the other takes the whole push. One push
    can make a new overlap, so this repeats up to ``passes`` times; what is left (a crowd
    in a corner) stays overlapping and is reported by the contact tracker.
    """
    placed = dict(bodies)
    ids = sorted(placed)

    def away(body: Body, distance: float, nx: float, ny: float) -> Body:
        return inside_walls(body.moved(distance * nx, distance * ny), arena_min, arena_max)

    for _ in range(passes):
        moved = False
        for k, first in enumerate(ids):
            for second in ids[k + 1:]:
                a, b = placed[first], placed[second]
                if centre_bound(a, b) >= 0.0:
                    continue
                gap, nx, ny = separation(a, b)
                if gap >= 0.0:
                    continue
                moved = True
                a = away(a, 0.5 * gap, nx, ny)
                gap, nx, ny = separation(a, b)
                if gap < 0.0:
                    b = away(b, -gap, nx, ny)
                    gap, nx, ny = separation(a, b)
                    if gap < 0.0:
                        a = away(a, gap, nx, ny)
                placed[first], placed[second] = a, b
        if not moved:
            break
    return placed
