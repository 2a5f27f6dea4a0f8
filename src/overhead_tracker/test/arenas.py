"""Test arenas: the example arena file and a small arena with reference tags at the corners."""

from __future__ import annotations

import pathlib

from overhead_tracker.arena import Arena, parse_arena

PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLE_ARENA = PACKAGE_ROOT / 'config' / 'arena_example.yaml'

CORNER_REFERENCES = [(0.06, 0.06), (1.94, 0.06), (1.94, 1.44), (0.06, 1.44)]


def make_arena(robots: int = 20, references: list[tuple[float, float]] | None = None,
               **extra: object) -> Arena:
    points = CORNER_REFERENCES if references is None else references
    document = {
        'arena': {'size_m': [2.0, 1.5], 'dictionary': 'apriltag_36h11'},
        'reference_tags': [{'id': 500 + i, 'x': x, 'y': y, 'theta': 0.0, 'size_m': 0.08}
                           for i, (x, y) in enumerate(points)],
        'robot_defaults': {'tag_size_m': 0.04},
        'robots': [{'id': i} for i in range(robots)],
        **extra,
    }
    return parse_arena(document, 'test arena')
