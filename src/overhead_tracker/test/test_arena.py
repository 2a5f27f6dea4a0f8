"""Arena file parsing and tag geometry."""

from __future__ import annotations

import math

from arenas import EXAMPLE_ARENA, make_arena
import numpy as np
from overhead_tracker.arena import load_arena, parse_arena, tag_corners
from overhead_tracker.errors import ArenaError
import pytest


def test_example_arena_file_loads_with_reference_tags_and_robot_offsets():
    arena = load_arena(EXAMPLE_ARENA)
    assert arena.size_m == (2.0, 1.5)
    assert sorted(arena.reference_tags) == [500, 501, 502, 503]
    assert arena.robot(9).heading_offset_rad == pytest.approx(math.pi / 2)
    assert arena.robot(9).tag_offset_m == (0.015, 0.0)
    assert arena.robot(500) is None          # a reference tag is never a robot
    assert arena.robot(77) is None           # unlisted tags are not tracked by default


def test_unlisted_tags_are_tracked_with_defaults_when_asked():
    arena = make_arena(robots=2, track_unlisted_tags=True)
    robot = arena.robot(123)
    assert robot is not None and robot.tag_id == 123 and robot.tag_size_m == 0.04


def test_tag_corners_run_top_left_clockwise_and_heading_points_to_the_top_edge():
    corners = tag_corners(1.0, 0.5, 0.0, 0.1)
    # Heading 0: the top edge faces +x, so the top-left corner is at +x, +y.
    np.testing.assert_allclose(corners, [[1.05, 0.55], [1.05, 0.45], [0.95, 0.45],
                                         [0.95, 0.55]], atol=1e-12)
    top_mid = corners[:2].mean(axis=0)
    assert math.atan2(top_mid[1] - 0.5, top_mid[0] - 1.0) == pytest.approx(0.0)


@pytest.mark.parametrize('document, match', [
    ([], 'mapping at the top level'),
    ({'reference_tags': []}, 'missing "arena"'),
    ({'arena': {'size_m': [2.0, -1.0]},
      'reference_tags': [{'id': 1, 'x': 0, 'y': 0, 'size_m': 0.1}]},
     'two positive lengths'),
    ({'arena': {'size_m': [2, 1]}}, 'at least one entry in "reference_tags"'),
    ({'arena': {'size_m': [2, 1]}, 'reference_tags': [{'id': 1, 'x': 0, 'size_m': 0.1}]},
     r'reference_tags\[0\]: missing "y"'),
    ({'arena': {'size_m': [2, 1]},
      'reference_tags': [{'id': 1, 'x': 'a', 'y': 0, 'size_m': 0.1}]},
     '"x" must be a number'),
    ({'arena': {'size_m': [2, 1]}, 'reference_tags': [{'id': 1, 'x': 0, 'y': 0, 'size_m': 0}]},
     '"size_m" must be positive'),
    ({'arena': {'size_m': [2, 1]},
      'reference_tags': [{'id': 1, 'x': 0, 'y': 0, 'size_m': 0.1}] * 2},
     'duplicate reference tag id 1'),
    ({'arena': {'size_m': [2, 1]}, 'reference_tags': [{'id': 1, 'x': 0, 'y': 0, 'size_m': 0.1}],
      'robots': [{'id': 1, 'tag_size_m': 0.04}]}, 'also a reference tag'),
    ({'arena': {'size_m': [2, 1]}, 'reference_tags': [{'id': 1, 'x': 0, 'y': 0, 'size_m': 0.1}],
      'robots': [{'id': 2}]}, 'missing "tag_size_m"'),
    ({'arena': {'size_m': [2, 1]},
      'reference_tags': [{'id': -3, 'x': 0, 'y': 0, 'size_m': 0.1}]},
     'non-negative integer'),
    ({'arena': {'size_m': [2, 1]}, 'reference_tags': [{'id': 1, 'x': 0, 'y': 0, 'size_m': 0.1}],
      'robots': [{'id': 2, 'tag_size_m': 0.04, 'tag_offset_m': [1.0]}]}, 'must be a pair'),
])
def test_malformed_arena_documents_are_rejected_naming_the_problem(document, match):
    with pytest.raises(ArenaError, match=match):
        parse_arena(document, 'doc')


def test_missing_and_invalid_arena_files_name_the_file(tmp_path):
    with pytest.raises(ArenaError, match='cannot read arena file .*nope.yaml'):
        load_arena(tmp_path / 'nope.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('arena: [unclosed', encoding='utf-8')
    with pytest.raises(ArenaError, match='not valid YAML'):
        load_arena(bad)
