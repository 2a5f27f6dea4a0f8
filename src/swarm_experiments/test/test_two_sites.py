"""Both sites as processes (their plans, as site.sh runs them), virtual robots, the bridge.

Launch-free: the nodes are the installed executables, started from the sites' plans as the
runner and site.sh start them, each site on its own ROS domain (two leased for the module);
the test watches each domain on its own rclpy context. Checks: remote states arrive only
through the bridge and stop when it stops; the swarm gathers and heads for the leader, which
follows its circle; the bags hold what was published.
"""

import csv
import math
import time

from ament_index_python.packages import get_package_share_directory
import numpy as np
import pytest
from rclpy.node import Node
from swarm_experiments.analysis import load_run
from swarm_experiments.bag import read_messages
from swarm_experiments.bringup import run_once_steps, start_nodes
from swarm_experiments.frames import closest_within_sites, swarm_metrics, trajectories
from swarm_experiments.plan import site_plan
from swarm_experiments.sites import experiment_sites, free_tcp_port
from swarm_experiments.supervisor import Supervisor
from swarm_msgs.msg import LinkStats, StateMatrix
from swarm_msgs_py.qos import STATE_QOS, STATUS_QOS
from swarm_testing.domains import DomainLease
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, executor_for, ros_context, spin_until

pytestmark = pytest.mark.integration

# Swarm time, counted from when both sites first hold the other's states: the swarm needs
# about 20 s to gather and come up to the leader's speed (18 s in a 60 s run of experiment
# 2), and the speed claim is checked over the last SETTLED_S of it.
RUN_S = 35.0
SETTLED_S = 8.0


class Watcher(Node):
    """Counts one site's own and remote matrices and keeps its link statistics."""

    def __init__(self, site, context):
        super().__init__(f'test_watcher_{site}', namespace=f'/{site}', context=context)
        self.own_seqs = []
        self.remote = []  # (site, seq)
        self.links = {}
        self.create_subscription(StateMatrix, 'states',
                                 lambda m: self.own_seqs.append(m.seq), STATE_QOS)
        self.create_subscription(StateMatrix, 'remote/states',
                                 lambda m: self.remote.append((m.site, m.seq)), STATE_QOS)
        self.create_subscription(LinkStats, 'bridge/link_stats',
                                 lambda m: self.links.__setitem__(m.peer, m), STATUS_QOS)


@pytest.fixture(scope='module')
def two_sites(tmp_path_factory):
    assert get_package_share_directory('swarm_bridge'), 'swarm_bridge is not installed'
    run_dir = tmp_path_factory.mktemp('run')
    # Module-scoped (one run for every test here): the lease behind the ros_domains fixture,
    # held for the module.
    with DomainLease(2) as lease:
        base = lease.ids[0] - 1
        plans = [site_plan(site, run_dir) for site in experiment_sites('2', base, free_tcp_port())]
        for plan in plans:
            plan.prepare()
        with ros_context(base + 1) as ucla_ctx, ros_context(base + 2) as uc_ctx, \
                executor_for(ucla_ctx) as ucla_exec, executor_for(uc_ctx) as uc_exec:
            ucla = Watcher('ucla', ucla_ctx)
            uc = Watcher('uc', uc_ctx)
            ucla_exec.add_node(ucla)
            uc_exec.add_node(uc)
            with Supervisor(run_dir / 'logs') as supervisor:
                run_once_steps(plans)
                start_nodes(supervisor, plans)
                yield {'run_dir': run_dir, 'supervisor': supervisor, 'ucla': ucla, 'uc': uc,
                       'executors': (ucla_exec, uc_exec)}
            ucla.destroy_node()
            uc.destroy_node()


@pytest.fixture(scope='module')
def finished(two_sites):
    """Run the sites, then stop UCLA's bridge, then everything; the bags are closed."""
    s = two_sites
    executors, ucla, uc, supervisor = s['executors'], s['ucla'], s['uc'], s['supervisor']
    spin_until(executors, lambda: supervisor.check_alive() or (
        uc.remote and ucla.remote), 2 * DISCOVERY_TIMEOUT_S,
        'remote states at both sites through the bridge')
    live = time.monotonic()
    spin_until(executors, lambda: supervisor.check_alive() or (
        time.monotonic() - live > RUN_S), RUN_S + 10, 'the run to last')
    s['bridge_stop_ns'] = time.time_ns()  # the bags' clock
    supervisor.stop(['ucla/bridge'])
    s['own_at_bridge_stop'] = len(ucla.own_seqs)
    spin_until(executors, lambda: 'ucla' in uc.links and not uc.links['ucla'].connected,
               10.0, "UC's bridge to notice the link is down")
    # Everything UCLA publishes from now on does so with its bridge gone: none of it may
    # reach UC (matrices received before the stop may still be on their way out of UC's
    # bridge), and UCLA, whose bridge published its remote states, gets nothing more.
    s['seq_limit'] = max(ucla.own_seqs)
    s['remote_at_ucla_after_stop'] = len(ucla.remote)
    try:
        spin_until(executors, lambda: any(seq > s['seq_limit'] for _, seq in uc.remote) or
                   len(ucla.remote) > s['remote_at_ucla_after_stop'], 3.0,
                   'a remote state without the bridge (expected none)')
    except TimeoutError:
        pass
    else:
        pytest.fail(f'remote states arrived after the bridge stopped: UC {uc.remote[-3:]} '
                    f"(limit seq {s['seq_limit']}), UCLA {ucla.remote[-3:]} "
                    f"(had {s['remote_at_ucla_after_stop']})")
    s['own_at_end'] = len(ucla.own_seqs)
    # What was published before the stop began: a state matrix sent as its publisher is
    # shut down may reach one subscriber and not another (its resends die with it).
    s['own_before_stop'] = max(ucla.own_seqs)
    supervisor.stop()
    return s


def test_remote_states_come_only_through_the_bridge(finished):
    ucla, uc = finished['ucla'], finished['uc']
    assert {site for site, _ in uc.remote} == {'ucla'}
    assert {site for site, _ in ucla.remote} == {'uc'}
    # The domains are separate graphs: UC's domain never saw UCLA's own topic.
    assert uc.get_publishers_info_by_topic('/ucla/states') == []
    assert ucla.get_publishers_info_by_topic('/uc/states') == []
    # UCLA's matrices reached UC in order, none twice.
    seqs = [seq for _, seq in uc.remote]
    assert seqs == sorted(set(seqs))
    # UCLA kept publishing after its bridge stopped, but nothing more reached UC.
    assert finished['own_at_end'] > finished['own_at_bridge_stop']
    assert max(seq for _, seq in uc.remote) <= finished['seq_limit']
    assert len(ucla.remote) == finished['remote_at_ucla_after_stop']


def test_the_swarm_gathers_and_heads_for_the_leader(finished):
    run = load_run(finished['run_dir'])
    rows = trajectories(run.frames)
    assert rows is not None and len(rows.sites) == 21
    assert rows.sites.count('ucla') == 11 and rows.sites.count('uc') == 10
    leader = rows.leader_index
    followers = np.ones(len(rows.sites), dtype=bool)
    followers[leader] = False
    centroid = rows.positions[:, followers].mean(axis=1)
    radius = np.linalg.norm(rows.positions[:, followers] - centroid[:, None], axis=2).mean(1)
    assert radius[-1] < 0.6 * radius[0], f'swarm radius {radius[0]:.2f} -> {radius[-1]:.2f} m'
    # While it gathers, the swarm as a whole moves toward the leader.
    early = rows.times < rows.times[0] + 10.0
    heading = rows.velocities[early][:, followers].mean(axis=1)
    to_leader = rows.positions[early, leader] - centroid[early]
    cosine = (heading * to_leader).sum(1) / (
        np.linalg.norm(heading, axis=1) * np.linalg.norm(to_leader, axis=1) + 1e-12)
    assert cosine.mean() > 0.3, f'mean cosine to the leader {cosine.mean():.2f}'
    # The leader itself follows its circle (centre 1.5, 1.5, radius 1 m) once it reached it.
    late = rows.times > rows.times[-1] - 5.0
    off_circle = np.abs(np.linalg.norm(rows.positions[late, leader] - [1.5, 1.5], axis=1) - 1.0)
    assert off_circle.max() < 0.15, f'leader {off_circle.max():.2f} m off its circle'
    path = run.sites['ucla'].leader_path
    assert path is not None and len(path) > 10


def test_the_swarm_follows_the_leader_at_its_speed(finished):
    """The paper's claim, live: speeds converge to a common magnitude near the leader's."""
    run = load_run(finished['run_dir'])
    # The swarm is one until UCLA's bridge stops: the settled span ends there (frames count
    # from UCLA's first recorded matrix).
    end = (finished['bridge_stop_ns'] - run.sites['ucla'].states[0][0]) / 1e9
    settled = [frame for frame in run.frames
               if end - SETTLED_S < frame.time_s <= end and len(frame.sites) == 21]
    # Frames are every 0.1 s: at least a quarter of the settled span must hold the whole swarm.
    assert len(settled) >= 2.5 * SETTLED_S, \
        f'only {len(settled)} complete frames in the settled span'
    last = [swarm_metrics(frame) for frame in settled]
    mean = {key: float(np.mean([m[key] for m in last]))
            for key in ('speed_mean', 'speed_std', 'leader_speed', 'leader_distance_mean')}
    # Measured here: 0.93-0.94 of the leader's speed, spread 0.009 m/s, 0.86-1.40 m to the
    # leader (1.40 at load 9.5); a swarm that lost the leader's 1 m circle is 2 m off.
    assert 0.85 * mean['leader_speed'] < mean['speed_mean'] < 1.15 * mean['leader_speed'], mean
    assert mean['speed_std'] < 0.03, mean
    assert mean['leader_distance_mean'] < 1.6, mean
    # Once settled, no two robots of a site come closer than 0.08 m in any frame: the model's
    # repulsion holds (a broken one lets them pile up). Not yet "no contact": fleet_sim's
    # ideal bodies are 0.10 m across and the paper's gains hold the swarm 0.10-0.12 m apart,
    # so bodies touch now and then (closest 0.097-0.114 m in three runs; bench/RESULTS.md).
    closest = min(closest_within_sites(frame) for frame in settled)
    assert closest > 0.08, f'closest pair {closest:.3f} m'
    # No robot ever goes faster than the controllers' and the leader's 0.3 m/s limit, but for
    # what a turn adds to fleet_sim's velocity (0.313 m/s at most in three runs here).
    fastest = max(float(np.hypot(*frame.velocities.T).max()) for frame in run.frames
                  if len(frame.sites))
    assert fastest < 0.3 * 1.2, f'a robot at {fastest:.3f} m/s'


def test_the_bags_hold_what_was_published(finished):
    run_dir = finished['run_dir']
    own = [m.msg.seq for m in read_messages(run_dir / 'bags' / 'ucla', ['/ucla/states'])]
    assert own, 'no /ucla/states in the bag'
    assert own == list(range(own[0], own[-1] + 1)), "the bag misses some of UCLA's states"
    # The recorder stopped last: it has everything the test saw published before the stop.
    assert own[-1] >= finished['own_before_stop']
    # UC's bag holds every matrix UC's bridge received (its CSV log) since recording began:
    # aligned from the last one, each pair has the same stamp (the bridge moved the bag's into
    # UC's clock by the logged clock offset), so none is missing in between.
    remote = [m.msg for m in read_messages(run_dir / 'bags' / 'uc', ['/uc/remote/ucla/states'])]
    with open(run_dir / 'links' / 'link_uc_from_ucla.csv', newline='') as stream:
        logged = [int(row['stamp_ns']) - round(float(row['clock_offset_s']) * 1e9)
                  for row in csv.DictReader(stream)]
    assert remote and len(logged) >= len(remote)
    bag_stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in remote]
    gaps = np.abs(np.array(logged[-len(remote):]) - np.array(bag_stamps))
    assert gaps.max() <= 1_000, f'bag and delay log disagree by {gaps.max()} ns'
    stats = [m.msg for m in read_messages(run_dir / 'bags' / 'uc', ['/uc/bridge/link_stats'])]
    assert stats and stats[-1].peer == 'ucla'
    assert not math.isnan(stats[-1].delay_mean)
