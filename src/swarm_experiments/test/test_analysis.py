"""analyze on a synthetic run folder: summary numbers, rejected messages, figures."""

import json
import math

from bagtools import (command_array, link_stats, path_msg, state_matrix, write_bag,
                      write_link)
import numpy as np
import pytest
from swarm_experiments.analysis import (arena_clearance, body_clearance, following,
                                        load_link_log, load_run, read_site_bag,
                                        same_time_timeline, sense_to_act, SiteRecord)
from swarm_experiments.analyze import analyze, main
from swarm_experiments.errors import AnalysisError
from swarm_experiments.frames import merge_frame, swarm_metrics, trajectories
from swarm_experiments.testbeds import BODY_FOOTPRINTS
from swarm_msgs_py.link_log import CSV_COLUMNS
from swarm_msgs_py.state_matrix import NO_LEADER, SiteStates
from testbed_drivers.bodies import Circle

S = 1_000_000_000
HEADER = ','.join(CSV_COLUMNS) + '\n'


def ucla_states(k):
    """Leader 0 moving along +x at 0.1 m/s; followers 1 and 2 resting beside it."""
    t = k * 0.1
    return state_matrix('ucla', k, k * S // 10, [0, 1, 2],
                        [[t * 0.1, 0.0], [0.0, 1.0], [0.0, 2.0]],
                        [[0.1, 0.0], [0.0, 0.0], [0.0, 0.0]], leader_id=0)


def uc_states(k):
    return state_matrix('uc', k, k * S // 10, [101, 102], [[1.0, 1.0], [1.0, 1.5]],
                        [[0.0, 0.2], [0.0, 0.4]])


@pytest.fixture
def run_dir(tmp_path):
    run = tmp_path / 'run'
    (run / 'bags').mkdir(parents=True)
    (run / 'links').mkdir()
    ucla = [('states', k * S // 10, ucla_states(k)) for k in range(51)]
    # One topic per peer (the bridge's remote/<peer>/states); test_report reads the older
    # bags' remote/states.
    ucla += [('remote/uc/states', k * S // 10 + S // 100, uc_states(k)) for k in range(3, 51)]
    ucla += [('leader/path', 1, path_msg([(0.0, 0.0), (1.0, 0.0)])),
             ('bridge/link_stats', 5 * S, link_stats('ucla', 'uc', sent=50, received=9))]
    ucla.sort(key=lambda item: item[1])
    write_bag(run / 'bags' / 'ucla', 'ucla', ucla)
    uc = [('states', k * S // 10, uc_states(k)) for k in range(51)]
    uc += [('bridge/link_stats', 5 * S, link_stats('uc', 'ucla', sent=12, received=10))]
    write_bag(run / 'bags' / 'uc', 'uc', uc)
    # UCLA got 9 of uc's matrices 0..9 (4 lost); UC got ucla's 0..9, one of them twice.
    write_link(run / 'links' / 'link_ucla_from_uc.csv',
               [(s, s * S // 10, 0.010 * (s + 1)) for s in range(10) if s != 4])
    write_link(run / 'links' / 'link_uc_from_ucla.csv',
               [(s, s * S // 10, 0.002) for s in [*range(10), 9]])
    return run


def test_summary_reports_delays_losses_and_final_metrics(run_dir):
    summary = analyze(run_dir)
    back = json.loads((run_dir / 'summary.json').read_text())
    assert back == summary
    from_uc = summary['delay']['uc->ucla']
    delays = np.array([0.010 * (s + 1) for s in range(10) if s != 4])
    assert from_uc['mean_s'] == pytest.approx(delays.mean())
    assert from_uc['p50_s'] == pytest.approx(np.percentile(delays, 50))
    assert from_uc['p95_s'] == pytest.approx(np.percentile(delays, 95))
    assert from_uc['max_s'] == pytest.approx(0.10)
    assert (from_uc['received'], from_uc['lost'], from_uc['duplicates']) == (9, 1, 0)
    assert from_uc['sent'] == 12  # as UC's bridge reported its link to UCLA
    from_ucla = summary['delay']['ucla->uc']
    assert (from_ucla['received'], from_ucla['lost'], from_ucla['duplicates']) == (11, 0, 1)
    assert from_ucla['sent'] == 50
    assert summary['view'] == 'ucla'
    assert summary['robots_per_site'] == {'ucla': 3, 'uc': 2}
    final = summary['final']
    assert final['robots'] == 5
    # At t = 5 s the leader is at (0.5, 0); followers at (0,1), (0,2), (1,1), (1,1.5).
    leader = np.array([0.5, 0.0])
    followers = np.array([[0, 1], [0, 2], [1, 1], [1, 1.5]], dtype=float)
    assert final['leader_distance_mean'] == pytest.approx(
        np.linalg.norm(followers - leader, axis=1).mean())
    assert final['closest_pair'] == pytest.approx(0.5)
    assert final['speed_std'] == pytest.approx(np.std([0, 0, 0.2, 0.4]))
    assert summary['duration_s'] == pytest.approx(5.0)
    assert summary['rejected_messages'] == {}
    for name in ('snapshots', 'speeds', 'delay'):
        png = run_dir / 'figures' / f'{name}.png'
        assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
        assert f'figures/{name}.png' in summary['figures']


def test_following_reports_the_issues_target_figures_over_its_window(run_dir):
    summary = analyze(run_dir)
    result = summary['following']
    assert result == following(load_run(run_dir))
    # The leader drives at 0.1 m/s; UCLA's followers rest, UC's move at 0.2 and 0.4.
    assert result['leader_speed_mps'] == pytest.approx(0.1)
    assert result['per_site'] == {'ucla': {'follower_speed_mps': 0.0},
                                  'uc': {'follower_speed_mps': pytest.approx(0.3)}}
    assert result['speed_ratio'] == pytest.approx(result['follower_speed_mps'] / 0.1)
    assert result['window_s'] == 20.0 and result['frames'] == 51
    # The last 1 s only: every frame holds both sites (followers 0, 0, 0.2, 0.4).
    last = following(load_run(run_dir), window_s=1.0)
    assert last['follower_speed_mps'] == pytest.approx(0.15)
    assert last['spread_mps'] == pytest.approx(np.std([0, 0, 0.2, 0.4]))
    assert last['frames'] == 11
    # At t = 5 s the leader is at (0.5, 0), the followers' mean at (0.5, 1.375).
    assert 1.3 < last['centre_lag_m'] < 1.45


def test_sense_to_act_is_each_command_stamp_less_the_newest_state_stamp(tmp_path):
    # States stamped k / 10 s, logged 20 ms later; peer's stamped 30 ms earlier, logged at
    # k / 10 + 50 ms; the controller's commands stamped k / 10 + 60 ms (logged 5 ms
    # later); the leader node's own commands (the leader alone) are not the controller's.
    messages = [('states', k * S // 10 + 20_000_000, ucla_states(k)) for k in range(10)]
    messages += [('remote/states', k * S // 10 + 50_000_000,
                  state_matrix('uc', k, k * S // 10 - 30_000_000, [101], [[1.0, 1.0]],
                               [[0.0, 0.0]])) for k in range(10)]
    messages += [('commands_desired', k * S // 10 + 65_000_000,
                  command_array('ucla', k * S // 10 + 60_000_000, [1, 2])) for k in range(10)]
    messages += [('commands_desired', k * S // 10 + 66_000_000,
                  command_array('ucla', k * S // 10, [0])) for k in range(10)]
    messages.sort(key=lambda item: item[1])
    write_bag(tmp_path / 'ucla', 'ucla', messages)
    record = read_site_bag(tmp_path / 'ucla')
    assert len(record.commands) == 10
    latency = sense_to_act(record)
    assert latency['commands'] == 10
    assert latency['local']['p50_s'] == pytest.approx(0.060)
    assert latency['local']['max_s'] == pytest.approx(0.060)
    assert latency['remote/uc']['mean_s'] == pytest.approx(0.090)
    assert sense_to_act(SiteRecord('ucla')) == {}


def test_trajectories_start_once_every_site_is_known(run_dir):
    run = load_run(run_dir)
    rows = trajectories(run.frames)
    assert rows is not None
    assert rows.sites == ('ucla', 'ucla', 'ucla', 'uc', 'uc')
    assert rows.leader_index == 0
    # UC's first matrix reached UCLA at 0.31 s: the first complete frame is at 0.4 s.
    assert rows.times[0] == pytest.approx(0.4)
    assert rows.positions.shape == (len(rows.times), 5, 2)
    np.testing.assert_allclose(run.sites['ucla'].leader_path, [[0, 0], [1, 0]])


def test_a_site_whose_link_is_down_leaves_the_frames(run_dir):
    # Cut UC's matrices at UCLA after 2.0 s: 1 s later (STALE_AFTER_S) UC leaves the frames
    # rather than standing frozen in them; UCLA's own robots stay.
    bag = run_dir / 'bags' / 'ucla'
    ucla = [('states', k * S // 10, ucla_states(k)) for k in range(51)]
    ucla += [('remote/states', k * S // 10 + S // 100, uc_states(k)) for k in range(3, 21)]
    ucla.sort(key=lambda item: item[1])
    for path in bag.iterdir():
        path.unlink()
    bag.rmdir()
    write_bag(bag, 'ucla', ucla)
    frames = load_run(run_dir).frames
    counts = {round(f.time_s, 1): len(f.sites) for f in frames}
    assert counts[2.0] == counts[3.0] == 5  # the last UC matrix arrived at 2.01 s
    assert counts[3.1] == counts[5.0] == 3
    assert {len(f.sites) for f in frames if f.time_s > 3.05} == {3}


def test_same_time_frames_put_every_site_where_it_was_not_where_it_was_seen():
    # UCLA's robot at x = t, UC's at x = t + 0.5 (both at 1 m/s): always 0.5 m apart. UC's
    # view of UCLA comes 0.3 s late (0.3 m behind), but the same-time frames take each site's
    # own states by stamp: 0.5 m at every instant, and UC's last matrix ends them.
    def at(site, robot, k, offset):
        stamp = int(k * 1e8)
        return (stamp + int(0.3e9), SiteStates.from_columns(
            site=site, seq=k, stamp_ns=stamp, frame_id='arena', ids=[robot],
            x=[k * 0.1 + offset], y=[1.0], vx=[1.0], vy=[0.0], theta=[0.0],
            leader_id=NO_LEADER))
    records = {'ucla': SiteRecord('ucla', states=[at('ucla', 1, k, 0.0) for k in range(40)]),
               'uc': SiteRecord('uc', states=[at('uc', 101, k, 0.5) for k in range(5, 30)])}
    frames = same_time_timeline(records)
    assert len(frames) == 25
    assert frames[0].time_s == 0.0 and frames[-1].time_s == pytest.approx(2.4)
    for frame in frames:
        assert frame.sites == ('uc', 'ucla')
        assert frame.positions[0, 0] - frame.positions[1, 0] == pytest.approx(0.5)
    assert same_time_timeline({'uc': SiteRecord('uc')}) == []


def test_body_clearance_counts_each_touch_of_a_pair_once():
    def at(k, x):
        return (k, SiteStates.from_columns(
            site='uc', seq=k, stamp_ns=k, frame_id='arena', ids=[1, 2, 3], x=[0.0, x, 2.0],
            y=[0.0] * 3, vx=[0.0] * 3, vy=[0.0] * 3, theta=[0.0] * 3, leader_id=NO_LEADER))
    # Robot 2 closes in on robot 1 (50 mm circles touch under 0.1 m), backs off, touches again.
    record = SiteRecord('uc', states=[at(k, x) for k, x in
                                      enumerate([0.5, 0.09, 0.08, 0.3, 0.05, 0.2])])
    result = body_clearance(record, Circle(0.05))
    assert result['contacts'] == 2
    assert result['min_clearance_m'] == pytest.approx(-0.05)
    assert result['pairs_in_contact'] == ['1-2']
    apart = body_clearance(SiteRecord('uc', states=[at(0, 0.5)]), Circle(0.05))
    assert apart['contacts'] == 0 and apart['min_clearance_m'] == pytest.approx(0.4)
    assert body_clearance(SiteRecord('uc'), Circle(0.05))['min_clearance_m'] is None


def test_a_cars_body_is_the_fakes_rectangle_ahead_of_its_rear_axle():
    # Car 1 faces east at x 0, car 2 west at x 0.2 (poses: rear axles). The fakes' bodies
    # (101.6 x 50.8 mm, centres 37.5 mm ahead) are 23.4 mm apart nose to nose; circles round
    # the axles would say 86 mm.
    states = SiteStates.from_columns(
        site='ucla', seq=0, stamp_ns=0, frame_id='arena', ids=[1, 2], x=[0.0, 0.2],
        y=[1.0, 1.0], vx=[0.0] * 2, vy=[0.0] * 2, theta=[0.0, math.pi], leader_id=NO_LEADER)
    record = SiteRecord('ucla', states=[(0, states)])
    footprint = BODY_FOOTPRINTS['microcar']
    assert body_clearance(record, footprint)['min_clearance_m'] == pytest.approx(
        0.2 - 2 * (0.0375 + 0.0508), abs=1e-9)
    # Car 1's tail is 13.3 mm behind its axle at x 0: through the west wall.
    walls = arena_clearance(record, (1.5, 2.0), footprint)
    assert walls['min_wall_clearance_m'] == pytest.approx(0.0375 - 0.0508, abs=1e-9)
    assert walls['robots_outside'] == [1]


def test_analyze_reports_clearance_per_site_from_the_testbeds_in_run_json(run_dir):
    (run_dir / 'run.json').write_text(json.dumps({'sites': [
        {'name': 'ucla', 'testbed': 'virtual'}, {'name': 'uc', 'testbed': 'khepera3'}]}))
    summary = analyze(run_dir)
    # UCLA's robots stay 1 m apart or more (ucla_states); UC's two are 0.5 m apart.
    assert summary['clearance']['ucla']['min_clearance_m'] == pytest.approx(1.0 - 0.1)
    assert summary['clearance']['uc'] == {
        'footprint': 'circle 130 mm across', 'min_clearance_m': pytest.approx(0.5 - 0.13),
        'contacts': 0,
        'pairs_in_contact': []}
    assert 'Clearance between the bodies' in (run_dir / 'report.html').read_text()


def test_arena_clearance_says_whether_every_body_stayed_inside():
    def at(k, x):
        return (k, SiteStates.from_columns(
            site='ucla', seq=k, stamp_ns=k, frame_id='arena', ids=[1, 2], x=[0.5, x],
            y=[1.0, 1.0], vx=[0.0] * 2, vy=[0.0] * 2, theta=[0.0] * 2, leader_id=NO_LEADER))
    inside = arena_clearance(SiteRecord('ucla', states=[at(0, 1.3), at(1, 1.4)]), (1.5, 2.0),
                             Circle(0.05))
    assert inside['inside_all_the_time'] and inside['samples_outside'] == 0
    assert inside['min_wall_clearance_m'] == pytest.approx(0.05)
    crossed = arena_clearance(SiteRecord('ucla', states=[at(0, 1.3), at(1, 1.48), at(2, 1.6)]),
                              (1.5, 2.0), Circle(0.05))
    assert not crossed['inside_all_the_time']
    assert crossed['samples_outside'] == 2 and crossed['robots_outside'] == [2]
    assert crossed['min_wall_clearance_m'] == pytest.approx(-0.15)
    empty = arena_clearance(SiteRecord('ucla'), (1.5, 2.0), Circle(0.05))
    assert empty['min_wall_clearance_m'] is None


def test_analyze_measures_the_swarm_in_the_swarm_frame_and_each_site_in_its_arena(run_dir):
    # UC plays the swarm area at twice its floor's metres, shifted: its robots 0.2 and 0.4 m/s
    # in its arena move at 0.4 and 0.8 m/s in the swarm frame.
    (run_dir / 'run.json').write_text(json.dumps({
        'sites': [{'name': 'ucla', 'testbed': 'virtual'}, {'name': 'uc', 'testbed': 'khepera3'}],
        'arenas': {'ucla': {'arena_m': [3.0, 3.0], 'frame_map': [1.0, 0.0, 0.0, 0.0]},
                   'uc': {'arena_m': [1.5, 1.6], 'frame_map': [2.0, 0.0, -1.0, 0.0]}}}))
    summary = analyze(run_dir)
    assert summary['frame_maps'] == {'ucla': '1.0,0.0,0.0,0.0', 'uc': '2.0,0.0,-1.0,0.0'}
    # Followers: 0, 0 (UCLA) and 0.4, 0.8 (UC, swarm frame).
    assert summary['final']['speed_mean'] == pytest.approx(0.3)
    assert summary['arena']['uc']['inside_all_the_time']
    assert summary['arena']['uc']['min_wall_clearance_m'] == pytest.approx(0.1 - 0.065)
    # UCLA's robots stand on its x = 0 wall: half of each 50 mm body is outside.
    assert summary['arena']['ucla']['min_wall_clearance_m'] == pytest.approx(-0.05)
    assert not summary['arena']['ucla']['inside_all_the_time']
    (run_dir / 'run.json').write_text(json.dumps({'arenas': {'uc': {'arena_m': [1.5]}}}))
    with pytest.raises(AnalysisError, match='run.json: arenas.uc'):
        analyze(run_dir)


def test_malformed_matrix_is_reported_not_dropped_silently(tmp_path):
    run = tmp_path / 'run'
    bad = state_matrix('ucla', 1, S, [1, 1], [[0, 0], [1, 1]], [[0, 0], [0, 0]])
    write_bag(run / 'bags' / 'ucla', 'ucla',
              [('states', 0, ucla_states(0)), ('states', S, bad)])
    summary = analyze(run)
    (reason,) = summary['rejected_messages']['ucla']
    assert 'duplicate ids [1]' in reason
    assert summary['messages_in_bags']['ucla']['states'] == 1


def test_malformed_link_log_row_is_named(tmp_path):
    path = tmp_path / 'link_a_from_b.csv'
    path.write_text(HEADER + '1,2,3,4,not-a-number,0,0,0,1\n')
    with pytest.raises(AnalysisError, match='link_a_from_b.csv:2: malformed row'):
        load_link_log(path)
    (tmp_path / 'link_c.csv').write_text(HEADER)
    with pytest.raises(AnalysisError, match='not link_<site>_from_<peer>.csv'):
        load_link_log(tmp_path / 'link_c.csv')
    (tmp_path / 'link_d_from_e.csv').write_text('seq,recv_ns,delay_s\n1,2,0.5\n')
    with pytest.raises(AnalysisError, match='link_d_from_e.csv: header is seq,recv_ns,delay_s'):
        load_link_log(tmp_path / 'link_d_from_e.csv')


def test_analyze_command_explains_a_folder_without_bags(tmp_path, capsys):
    assert main([str(tmp_path)]) == 1
    assert capsys.readouterr().err == f'analyze: {tmp_path}: no rosbag2 bag ' \
        '(bags/<site>/metadata.yaml)\n'


def test_metrics_without_leader_or_robots():
    empty = swarm_metrics(merge_frame(0.0, []))
    assert empty == {'robots': 0.0}
    frame = merge_frame(0.0, [])
    assert frame.leader is None


def test_sweep_figure_draws_every_loss_and_tolerates_failed_points(tmp_path):
    from swarm_experiments.figures import plot_sweep
    points = [{'delay_ms': d, 'loss_percent': loss,
               'settled': {'leader_distance_mean': 0.5 + d / 1000 + loss / 100,
                           'speed_std': 0.01 * (1 + loss)}}
              for d in (0, 100, 250) for loss in (0, 5)]
    points.append({'delay_ms': 500, 'loss_percent': 5, 'settled': {}, 'error': 'boom'})
    path = plot_sweep(points, tmp_path / 'sweep.png')
    assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_a_robot_lost_for_a_while_keeps_its_last_reported_state():
    from swarm_msgs_py.state_matrix import SiteStates

    def site(ids, x):
        n = len(ids)
        return SiteStates.from_columns(site='ucla', seq=0, stamp_ns=0, frame_id='arena',
                                       ids=ids, x=x, y=[0.0] * n, vx=[0.1] * n, vy=[0.0] * n,
                                       theta=[0.0] * n, leader_id=ids[0])
    frames = [merge_frame(0.0, [site([0], [0.0])]),          # robot 5 not seen yet
              merge_frame(0.1, [site([0, 5], [0.1, 1.0])]),
              merge_frame(0.2, [site([0], [0.2])]),          # 5 lost: held at x = 1.0
              merge_frame(0.3, [site([0, 5], [0.3, 1.3])])]
    rows = trajectories(frames)
    assert rows.times.tolist() == [0.1, 0.2, 0.3]
    assert rows.ids.tolist() == [0, 5] and rows.leader_index == 0
    assert rows.positions[:, 1, 0].tolist() == [1.0, 1.0, 1.3]
