"""The StateMatrix and CommandArray array helpers, without ROS."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from swarm_msgs_py import commands, state_matrix
from swarm_msgs_py.state_matrix import MalformedStateMatrix, NO_LEADER, SiteStates


def columns(**overrides):
    base = {'site': 'ucla', 'seq': 7, 'stamp_ns': 1_500_000_000, 'frame_id': 'arena',
            'ids': [3, 5, 9], 'x': [0.1, 0.2, 0.3], 'y': [1.0, 1.1, 1.2],
            'vx': [0.0, 0.01, -0.02], 'vy': [0.05, 0.0, 0.0], 'theta': [0.0, 1.0, -2.0],
            'leader_id': 5}
    base.update(overrides)
    return base


def fake_msg(**overrides):
    c = columns(**overrides)
    sec, nanosec = divmod(c.pop('stamp_ns'), 1_000_000_000)
    header = SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec),
                             frame_id=c.pop('frame_id'))
    return SimpleNamespace(header=header, **c)


def test_from_msg_builds_arrays():
    states = state_matrix.from_msg(fake_msg())
    assert states.count == 3
    assert states.stamp_ns == 1_500_000_000
    assert states.leader_index == 1
    np.testing.assert_array_equal(states.ids, [3, 5, 9])
    np.testing.assert_allclose(states.positions, [[0.1, 1.0], [0.2, 1.1], [0.3, 1.2]])
    np.testing.assert_allclose(states.velocities[:, 0], [0.0, 0.01, -0.02])
    assert states.ids.dtype == np.int32


def test_no_leader():
    states = SiteStates.from_columns(**columns(leader_id=NO_LEADER))
    assert states.leader_index is None


def test_empty_matrix_is_valid():
    states = SiteStates.from_columns(**columns(ids=[], x=[], y=[], vx=[], vy=[], theta=[],
                                               leader_id=NO_LEADER))
    assert states.count == 0
    assert states.positions.shape == (0, 2)


@pytest.mark.parametrize('field', ['x', 'y', 'vx', 'vy', 'theta'])
def test_unequal_lengths_name_the_field(field):
    with pytest.raises(MalformedStateMatrix, match=rf'StateMatrix\.{field}: has 2 values for 3'):
        state_matrix.from_msg(fake_msg(**{field: [0.0, 0.0]}))


@pytest.mark.parametrize('field', ['x', 'y', 'vx', 'vy', 'theta'])
@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_non_finite_values_name_field_and_robot(field, bad):
    values = list(columns()[field])
    values[2] = bad
    with pytest.raises(MalformedStateMatrix,
                       match=rf'StateMatrix\.{field}: is not finite .* robot id 9'):
        state_matrix.from_msg(fake_msg(**{field: values}))


def test_duplicate_ids():
    with pytest.raises(MalformedStateMatrix, match=r'StateMatrix\.ids: duplicate ids \[5\]'):
        state_matrix.from_msg(fake_msg(ids=[5, 5, 9]))


def test_leader_must_be_listed():
    with pytest.raises(MalformedStateMatrix, match=r'StateMatrix\.leader_id: 4 is not one'):
        state_matrix.from_msg(fake_msg(leader_id=4))


def test_empty_site_rejected():
    with pytest.raises(MalformedStateMatrix, match=r'StateMatrix\.site: is empty'):
        state_matrix.from_msg(fake_msg(site=''))


def test_expected_site_rejects_another_sites_matrix():
    assert state_matrix.from_msg(fake_msg(), expected_site='ucla').site == 'ucla'
    with pytest.raises(MalformedStateMatrix,
                       match=r"StateMatrix\.site: is 'uc', expected 'ucla' on this topic"):
        state_matrix.from_msg(fake_msg(site='uc'), expected_site='ucla')


def test_expected_site_of_commands_accepts_an_empty_site():
    msg = SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=0, nanosec=0),
                                                 frame_id='arena'),
                          site='', commands=[SimpleNamespace(id=1, vx=0.1, vy=0.0)])
    assert commands.from_msg(msg, expected_site='uc').ids.tolist() == [1]
    msg.site = 'ucla'
    with pytest.raises(commands.MalformedCommandArray,
                       match=r"CommandArray\.site: is 'ucla', expected 'uc'"):
        commands.from_msg(msg, expected_site='uc')


def test_ids_out_of_int32_range():
    with pytest.raises(MalformedStateMatrix, match=r'StateMatrix\.ids: values do not fit'):
        SiteStates.from_columns(**columns(ids=[1, 2, 2**40]))


def test_field_attribute_is_machine_readable():
    with pytest.raises(MalformedStateMatrix) as error:
        state_matrix.from_msg(fake_msg(vy=[0.0]))
    assert error.value.field == 'vy'


def test_fill_msg_round_trip_through_fake():
    states = SiteStates.from_columns(**columns())
    target = fake_msg()
    target.ids = target.x = target.y = target.vx = target.vy = target.theta = None
    back = state_matrix.from_msg(state_matrix.fill_msg(states, target))
    assert_same_states(back, states)


def assert_same_states(a: SiteStates, b: SiteStates) -> None:
    assert (a.site, a.seq, a.stamp_ns, a.frame_id, a.leader_id) == (
        b.site, b.seq, b.stamp_ns, b.frame_id, b.leader_id)
    np.testing.assert_array_equal(a.ids, b.ids)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.velocities, b.velocities)
    np.testing.assert_array_equal(a.theta, b.theta)


def test_commands_speed_and_heading():
    site_commands = commands.SiteCommands(
        site='uc', stamp_ns=5, frame_id='arena', ids=np.array([1, 2], dtype=np.int32),
        velocities=np.array([[0.0, 0.2], [-0.1, 0.0]]))
    np.testing.assert_allclose(site_commands.speeds, [0.2, 0.1])
    np.testing.assert_allclose(site_commands.headings, [math.pi / 2, math.pi])


def test_commands_reject_duplicates_and_nan():
    with pytest.raises(commands.MalformedCommandArray, match='duplicate ids'):
        commands.SiteCommands(site='uc', stamp_ns=0, frame_id='arena',
                              ids=np.array([1, 1], dtype=np.int32),
                              velocities=np.zeros((2, 2)))
    with pytest.raises(commands.MalformedCommandArray, match=r'non-finite velocity for ids \[2\]'):
        commands.SiteCommands(site='uc', stamp_ns=0, frame_id='arena',
                              ids=np.array([1, 2], dtype=np.int32),
                              velocities=np.array([[0.0, 0.0], [math.nan, 0.0]]))


def _command_msg(site: str, entries: list[tuple[int, float, float]]) -> SimpleNamespace:
    return SimpleNamespace(
        header=SimpleNamespace(stamp=SimpleNamespace(sec=3, nanosec=5), frame_id='arena'),
        site=site, commands=[SimpleNamespace(id=i, vx=vx, vy=vy) for i, vx, vy in entries])


@pytest.mark.parametrize('entries, expected_site, problem', [
    ([(1, 0.1, 0.0), (1, 0.0, 0.2)], None, r'duplicate ids \[1\]'),
    ([(1, 0.1, 0.0), (2, math.nan, 0.0), (3, 0.0, math.inf)], None,
     r'non-finite velocity for ids \[2, 3\]'),
    ([(1, 0.1, 0.0)], 'uc', r"CommandArray\.site: is 'ucla', expected 'uc'"),
])
def test_both_command_readers_refuse_the_same_messages(entries, expected_site, problem):
    msg = _command_msg('ucla', entries)
    for read in (commands.from_msg, commands.read_msg):
        with pytest.raises(commands.MalformedCommandArray, match=problem):
            read(msg, expected_site=expected_site)


def test_read_msg_gives_the_values_of_from_msg_as_lists():
    msg = _command_msg('', [(4, 0.1, -0.2), (2, 0.0, 0.3)])
    listed = commands.read_msg(msg, expected_site='uc')
    arrays = commands.from_msg(msg, expected_site='uc')
    assert listed.ids == arrays.ids.tolist() == [4, 2]
    assert listed.velocities == [tuple(v) for v in arrays.velocities.tolist()]
    assert (listed.site, listed.stamp_ns, listed.frame_id) == ('', 3_000_000_005, 'arena')
