"""Fault injection into the controller on a live graph (issue 17): bad input never silences it.

Each case feeds good matrices at 20 Hz, injects one kind of bad input, then good input again,
and checks: a site left out of the steps by bad input is used again as its first good matrix
arrives (that matrix is what the next command is computed from, with no other input or step
in between), the controller's status never says every site is fresh while no finite command
goes out, and every distinct rejection cause is logged (read from /rosout) once when it
starts and once when it ends.

The cases that leave a site out print "commands resumed N s after ...": from the stamp of
the first good matrix to the stamp of the first command computed from it, i.e. the matrix's
trip to the controller, its checks and the step (and, after a failing model step, from the
fix to the next tick: up to one period). bench/bench_fault_injection.py collects them. After
the hour-ahead matrix the commands never stop (the held states stay fresh): that case prints
how long the good matrix waited for the next tick, not a resumption.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from rcl_interfaces.msg import Log
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from swarm_control import control
from swarm_control.controller_node import ControllerNode
from swarm_msgs.msg import CommandArray, ControllerStatus, StateMatrix
from swarm_msgs_py import qos, state_matrix
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, spin_until, spinning
from two_contexts import two_contexts

NAMESPACE = '/ctrl_bad'
LOGGER = 'ctrl_bad.controller'
PERIOD_S = 0.05
# Commands go out every period; a gap this long means the controller stopped (or blocked).
MAX_GAP_S = 1.0
LOCAL = [[1.0, 1.0], [1.2, 1.0], [1.0, 1.25]]
REMOTE = [[1.3, 1.3], [1.5, 1.1], [0.8, 1.4]]
HOUR_NS = 3600 * 10**9


def matrix(site, ids, positions, stamp_ns, *, leader_id=state_matrix.NO_LEADER,
           velocities=None, x_extra=(), theta=None):
    msg = StateMatrix(site=site, leader_id=leader_id, ids=list(ids),
                      x=[float(p[0]) for p in positions] + list(x_extra),
                      y=[float(p[1]) for p in positions],
                      vx=[float(v[0]) for v in velocities] if velocities else [0.0] * len(ids),
                      vy=[float(v[1]) for v in velocities] if velocities else [0.0] * len(ids),
                      theta=list(theta) if theta is not None else [0.0] * len(ids))
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    msg.header.frame_id = 'arena'
    return msg


def good_local(stamp_ns):
    return matrix('ucla', [0, 1, 2], LOCAL, stamp_ns, leader_id=0)


def good_remote(stamp_ns):
    return matrix('uc', [0, 1, 2], REMOTE, stamp_ns)


class Feed:
    """Plays the tracker (``states``) and the bridge (``remote/states``); records outputs.

    ``local`` and ``remote`` make each tick's matrices from the stamp (ns): the good ones
    unless a test swaps in bad ones; ``extra`` holds one-off matrices, one sent per tick
    instead of that tick's matrix on its topic. ``good_from_ns`` is the stamp of the first
    good tick after ``restore``.
    """

    def __init__(self, context):
        self.node = rclpy.create_node('feed', context=context, namespace=NAMESPACE)
        self.pubs = {
            'states': self.node.create_publisher(StateMatrix, 'states', qos.STATE_QOS),
            'remote/states': self.node.create_publisher(
                StateMatrix, 'remote/states', qos.STATE_QOS)}
        self.local = good_local
        self.remote = good_remote
        self.extra: list[tuple[str, StateMatrix]] = []
        self.commands: list[CommandArray] = []
        self.status: list[ControllerStatus] = []
        self.logs: list[str] = []
        self.last_stamp_ns = 0
        self.good_from_ns: int | None = None
        self._restored = False
        self.node.create_subscription(CommandArray, 'commands', self.commands.append,
                                      qos.COMMAND_QOS)
        self.node.create_subscription(ControllerStatus, 'controller/status',
                                      self.status.append, qos.STATUS_QOS)
        self.node.create_subscription(
            Log, '/rosout', self._on_log,
            # Transient local as rosout itself: lines logged before the match arrive too.
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.node.create_timer(PERIOD_S, self.publish)

    def _on_log(self, msg):
        if msg.name == LOGGER:
            self.logs.append(msg.msg)

    def publish(self):
        stamp_ns = self.node.get_clock().now().nanoseconds
        self.last_stamp_ns = stamp_ns
        extra_topic = None
        if self.extra:  # one per tick, in place of that tick's matrix on its topic: the
            # controller reads only the newest matrix of a topic (LATEST_STATE_QOS)
            extra_topic, msg = self.extra.pop(0)
            self.pubs[extra_topic].publish(msg)
        for topic, source in (('states', self.local), ('remote/states', self.remote)):
            msg = source(stamp_ns)
            if msg is not None and topic != extra_topic:
                self.pubs[topic].publish(msg)
        if self._restored:
            self.good_from_ns, self._restored = stamp_ns, False

    def restore(self):
        """Good input again from the next tick (its stamp: ``good_from_ns``)."""
        self.local, self.remote = good_local, good_remote
        self.good_from_ns, self._restored = None, True

    def logged(self, *parts):
        return any(all(part in line for part in parts) for line in self.logs)


def stamp_ns(header):
    return header.stamp.sec * 10**9 + header.stamp.nanosec


def finite(command_array):
    return all(math.isfinite(c.vx) and math.isfinite(c.vy) for c in command_array.commands)


def check_status_fresh_only_while_commanding(feed):
    """Check the invariant: a status saying all is fresh has a finite command just before."""
    command_stamps = [stamp_ns(c.header) for c in feed.commands if finite(c)]
    for status in feed.status:
        if status.stale_sites or status.local_robots == 0:
            continue
        at = stamp_ns(status.header)
        recent = [s for s in command_stamps if at - MAX_GAP_S * 1e9 <= s <= at]
        assert recent, (f'status at {at * 1e-9:.2f} s says every site is fresh, but no '
                        f'finite command went out in the {MAX_GAP_S} s before it')


class Basis:
    """What the controller filed and what each command was computed from, in order.

    Recorded on the controller's own thread: ``events`` holds ``('filed', site, stamp_ns,
    fresh)`` for every matrix the state book kept (``fresh``: younger than the stale timeout
    as it arrived) and ``('sent', command stamp_ns, {site: stamp_ns})`` for every command
    message, with the matrices of the sites that fed its step.
    """

    def __init__(self, controller):
        self.events = []
        self._controller = controller
        book = controller._book
        for name in ('update_local', 'update_remote'):
            setattr(book, name, self._filing(getattr(book, name)))
        publish = controller._commands_pub.publish

        def sent(msg):
            held = {'ucla': book._local, **book._remote}
            self.events.append(('sent', stamp_ns(msg.header), {
                site: held[site].stamp_ns for site in controller._fed_sites}))
            publish(msg)
        controller._commands_pub.publish = sent

    def _filing(self, update):
        def filed(states, *, now_ns, **kwargs):
            kept = update(states, now_ns=now_ns, **kwargs)
            if kept:
                fresh = (now_ns - states.stamp_ns) * 1e-9 <= (
                    self._controller._config.stale_timeout_s)
                self.events.append(('filed', states.site, states.stamp_ns, fresh))
            return kept
        return filed

    def first_command_from(self, site, since_ns):
        """Return the index in ``events`` of the first command from ``since_ns`` on, or None.

        That is the first command using a matrix of ``site`` stamped ``since_ns`` or later.
        """
        return next((index for index, event in enumerate(list(self.events))
                     if event[0] == 'sent' and event[2].get(site, -1) >= since_ns), None)


def check_resumed(feed, executors, basis, site, *, left_out=True):
    """Check the first command from ``site``'s good input after the bad input stopped.

    With ``left_out`` (the bad input had left ``site`` out of the steps) it is computed from
    the first good matrix that arrived fresh (on a loaded host one can arrive stale), and
    sent as that matrix arrives: the very next thing the controller does after filing it.
    Print how long after that matrix's stamp the command went out.
    """
    spin_until(executors, lambda: feed.good_from_ns is not None and basis.first_command_from(
        site, feed.good_from_ns) is not None, 10.0, f'a command from good {site} states')
    index = basis.first_command_from(site, feed.good_from_ns)
    _, command_ns, used = basis.events[index]
    if not left_out:
        print(f'commands went on; the good matrix was used at the next tick, '
              f'{(command_ns - used[site]) * 1e-9:.3f} s after its stamp ({site})')
        return
    first_good = next(event for event in basis.events if event[:2] == ('filed', site)
                      and event[2] >= feed.good_from_ns and event[3])
    assert used[site] == first_good[2], 'not computed from the first good matrix'
    assert basis.events[index - 1] == first_good, (
        f'the first good {site} matrix waited: {basis.events[index - 5:index + 1]}')
    print(f'commands resumed {(command_ns - used[site]) * 1e-9:.3f} s after the first '
          f'good matrix ({site})')


def check_no_gap(feed, since_ns):
    stamps = [stamp_ns(c.header) for c in feed.commands if stamp_ns(c.header) >= since_ns]
    gaps = [(b - a) * 1e-9 for a, b in zip(stamps, stamps[1:])]
    assert stamps and max(gaps, default=0.0) <= MAX_GAP_S, f'longest command gap {max(gaps)} s'


@pytest.fixture
def graph(ros_domain):
    with two_contexts(ros_domain) as (node_context, feed_context, node_executor,
                                      feed_executor):
        controller = ControllerNode(
            context=node_context, namespace=NAMESPACE,
            parameter_overrides=[Parameter('site', value='ucla'),
                                 Parameter('rate_hz', value=1.0 / PERIOD_S)])
        feed = Feed(feed_context)
        basis = Basis(controller)
        node_executor.add_node(controller)
        feed_executor.add_node(feed.node)
        # The controller spins on its own thread, as it runs: the test thread spins only the
        # feed (the controller's 20 Hz work and the feed's must not take turns at one
        # callback each on a loaded host, or states arrive stale).
        executors = [feed_executor]
        try:
            with spinning(node_executor):
                spin_until(executors, lambda: len(feed.commands) >= 5 and feed.logs and any(
                    s.remote_robots == 3 and not s.stale_sites for s in feed.status),
                    DISCOVERY_TIMEOUT_S + 5, 'commands, logs and a status with both sites '
                    'fresh')
                yield controller, feed, executors, basis
        finally:
            controller.destroy_node()
            feed.node.destroy_node()


def run_for(executors, feed, seconds):
    until = feed.node.get_clock().now().nanoseconds + int(seconds * 1e9)
    spin_until(executors, lambda: feed.last_stamp_ns >= until, seconds + 10.0,
               f'{seconds} s of feed')


@pytest.mark.parametrize('topic', ['states', 'remote/states'])
def test_one_second_of_huge_finite_speeds_never_freezes_the_controller(graph, topic):
    controller, feed, executors, basis = graph
    start_ns = feed.last_stamp_ns
    good = good_local if topic == 'states' else good_remote
    site = 'ucla' if topic == 'states' else 'uc'

    def huge(stamp):
        msg = good(stamp)
        msg.vx = [1e300] * 3
        return msg
    if topic == 'states':
        feed.local = huge
    else:
        feed.remote = huge
    run_for(executors, feed, 1.0)
    check_status_fresh_only_while_commanding(feed)
    feed.restore()
    check_resumed(feed, executors, basis, site)
    run_for(executors, feed, 1.5)
    check_status_fresh_only_while_commanding(feed)
    if topic == 'remote/states':
        check_no_gap(feed, start_ns)  # local input stayed good: commands never stopped
    assert feed.logged(f"remote/states from site '{site}'" if topic != 'states'
                       else "states from site 'ucla'", 'speed', 'rejected')
    spin_until(executors, lambda: feed.logged('speed ended after'), 5.0, 'the end line')
    assert all(math.isfinite(h) for h in controller._limiter.headings().values())


def test_a_matrix_stamped_an_hour_ahead_is_rejected_and_never_blocks_later_ones(graph):
    controller, feed, executors, basis = graph
    start_ns = feed.last_stamp_ns
    ahead = good_local(feed.last_stamp_ns + HOUR_NS)
    ahead.x = [2.5, 2.5, 2.5]
    feed.extra = [('states', ahead)]
    feed.local = lambda stamp: None  # the hour-ahead matrix alone on the topic for a tick
    run_for(executors, feed, 2 * PERIOD_S)
    feed.restore()
    # The local states held before stayed fresh: the steps went on, the good matrix is used
    # at the next one.
    check_resumed(feed, executors, basis, 'ucla', left_out=False)
    spin_until(executors, lambda: feed.logged('stamp in the future', 'rejected'), 5.0,
               'the future stamp logged')
    run_for(executors, feed, 1.0)
    # The controller computes from the current positions, not the hour-ahead ones.
    np.testing.assert_allclose(controller._last_swarm.positions[:3], LOCAL)
    check_status_fresh_only_while_commanding(feed)
    check_no_gap(feed, start_ns)


def test_ten_thousand_robots_in_a_matrix_are_rejected_before_any_model_work(graph):
    controller, feed, executors, basis = graph
    start_ns = feed.last_stamp_ns
    crowd_ids = range(10_000)
    # Built once and re-stamped: the feed's one thread also spins the probe subscriptions.
    crowd = matrix('uc', crowd_ids, [[1.5 + 1e-4 * (k % 100), 1.5 + 1e-4 * (k // 100)]
                                     for k in crowd_ids], 0)
    ticks = iter(range(10**6))

    def at_5_hz(stamp):
        if next(ticks) % 4:
            return None
        crowd.header.stamp.sec, crowd.header.stamp.nanosec = divmod(stamp, 10**9)
        return crowd
    feed.remote = at_5_hz
    run_for(executors, feed, 1.0)
    feed.restore()
    check_resumed(feed, executors, basis, 'uc')
    run_for(executors, feed, 1.0)
    check_no_gap(feed, start_ns)
    check_status_fresh_only_while_commanding(feed)
    assert feed.logged('robot count: 10000 robots, more than max_robots 100')
    spin_until(executors, lambda: feed.logged('robot count ended after'), 5.0, 'the end line')


def test_every_distinct_rejection_is_logged_when_it_starts_and_when_it_ends(graph):
    controller, feed, executors, basis = graph
    now = feed.last_stamp_ns
    ids = [0, 1, 2]
    many = list(range(150))
    feed.extra = [
        ('states', matrix('ucla', ids, LOCAL, now, x_extra=[5.0])),
        ('states', matrix('ucla', ids, [[1.0, math.nan], *LOCAL[1:]], now)),
        ('states', matrix('ucla', [0, 1, 1], LOCAL, now)),
        ('states', matrix('uc', ids, LOCAL, now)),
        ('states', matrix('ucla', ids, LOCAL, now, leader_id=9)),
        ('states', matrix('ucla', ids, LOCAL, now, theta=[0.0, math.inf, 0.0])),
        ('remote/states', matrix('ucla', ids, REMOTE, now)),
        ('remote/states', matrix('uc', ids, REMOTE, now, velocities=[[1e300, 0.0]] * 3)),
        ('remote/states', matrix('uc', ids, [[50.0, 50.0], *REMOTE[1:]], now)),
        ('remote/states', matrix('uc', ids, REMOTE, now + HOUR_NS)),
        ('remote/states', matrix('uc', many, [[1.5, 1.5]] * len(many), now)),
    ]
    starts = ['StateMatrix.x', 'StateMatrix.y', 'StateMatrix.ids', 'StateMatrix.site',
              'StateMatrix.leader_id', 'StateMatrix.theta', 'claims this site',
              'speed: robot id 0', 'position outside the arena: robot id 0',
              'stamp in the future: stamped', 'robot count: 150 robots']
    ends = ['malformed x', 'malformed y', 'malformed ids', 'malformed site',
            'malformed leader_id', 'malformed theta', 'claims this site', 'speed',
            'position outside the arena', 'stamp in the future', 'robot count']
    spin_until(executors, lambda: all(feed.logged(part, 'rejected') for part in starts),
               10.0, 'a start line for every cause')
    spin_until(executors, lambda: all(feed.logged(f'{cause} ended after') for cause in ends),
               10.0, 'an end line for every cause')
    for part in starts:
        assert sum(part in line and 'rejected' in line for line in feed.logs) == 1, part
    check_status_fresh_only_while_commanding(feed)


def test_a_step_without_finite_commands_sends_zero_and_says_so(graph, monkeypatch):
    controller, feed, executors, basis = graph
    real = control.follower_commands
    broken = {'on': True}

    def non_finite(*args, **kwargs):
        result = real(*args, **kwargs)
        if not broken['on']:
            return result
        return control.Commands(ids=result.ids, velocities=result.velocities * math.nan,
                                model_velocities=result.model_velocities)
    monkeypatch.setattr(control, 'follower_commands', non_finite)
    failing_from = feed.last_stamp_ns
    run_for(executors, feed, 1.5)
    during = [c for c in feed.commands if stamp_ns(c.header) > failing_from + PERIOD_S * 1e9]
    assert during and all(finite(c) for c in during)
    assert all(c.vx == 0.0 and c.vy == 0.0 for message in during for c in message.commands)
    assert sorted(c.id for c in during[-1].commands) == [1, 2]
    spin_until(executors, lambda: any(stamp_ns(s.header) > failing_from + 10**9
                                      for s in feed.status), 5.0, 'a status while failing')
    failing = [s for s in feed.status if stamp_ns(s.header) > failing_from + 0.2e9]
    assert all({'ucla', 'uc'} <= set(s.stale_sites) for s in failing)
    assert feed.logged('model step: unusable commands', 'zero velocity')
    broken['on'] = False
    good_from = feed.node.get_clock().now().nanoseconds
    # The input stayed good: the next step, at most one period on, commands again.
    spin_until(executors, lambda: any(
        c.vx != 0.0 or c.vy != 0.0 for m in feed.commands if stamp_ns(m.header) >= good_from
        for c in m.commands), 10.0, 'a moving command after the failure')
    first = next(m for m in feed.commands if stamp_ns(m.header) >= good_from
                 and any(c.vx != 0.0 or c.vy != 0.0 for c in m.commands))
    print(f'commands resumed {(stamp_ns(first.header) - good_from) * 1e-9:.3f} s after the '
          'model step works again')
    spin_until(executors, lambda: feed.logged('unusable commands ended after'), 5.0,
               'the end line')
