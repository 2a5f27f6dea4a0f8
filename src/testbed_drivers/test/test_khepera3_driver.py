"""The Khepera III Player client against the fake Player server.

(Over 400 lines: one Player client against one fake server: connection, odometry,
commands, failures.)
"""

import contextlib
import math
import socket
import struct
import time

import pytest
from swarm_msgs_py.kinematics import DifferentialLimits, Pose
from swarm_testing.waiting import wait_for

from testbed_drivers import player_protocol as pp
from testbed_drivers.fake_player import FakePlayerServer
from testbed_drivers.khepera3 import corrected_pose
from testbed_drivers.registry import create_driver, DriverConfig

LIMITS = DifferentialLimits(axle_length_m=0.0888, max_wheel_speed_mps=0.2)


def host_of(server):
    return f'{server.address[0]}:{server.address[1]}'


POSES = ((0.5, 0.5, 0.0), (1.0, 0.5, 1.0))


@pytest.fixture
def pair():
    servers = [FakePlayerServer(Pose(*pose), LIMITS).start() for pose in POSES]
    # The odometry is set to these arena poses on connecting (PLAYER_POSITION2D_REQ_SET_ODOM).
    driver = create_driver('khepera3', DriverConfig(
        robot_ids=(11, 12), hosts=tuple(host_of(s) for s in servers), differential=LIMITS,
        reconnect_period_s=0.05, initial_poses=POSES))
    driver.connect()
    wait_for(lambda: all(driver.link(k).connected for k in (11, 12)), 5.0, 'subscriptions')
    yield servers, driver
    driver.close()
    for server in servers:
        server.stop()


def test_each_robot_gets_its_own_subscribed_connection(pair):
    servers, driver = pair
    assert [s.subscribers for s in servers] == [1, 1]
    assert driver.connections[11].server_version == '3.0.2'


def test_velocity_commands_drive_the_wheels(pair):
    servers, driver = pair
    left, right = driver.convert(11, 0.1, 0.02, 0.0)
    driver.send({11: (left, right), 12: None})
    wait_for(lambda: servers[0].commands >= 1 and servers[1].commands >= 1, 2.0, 'commands')
    assert servers[0].target_wheels == pytest.approx((left, right))
    assert servers[1].target_wheels == (0.0, 0.0)


def test_wheel_limit_is_enforced_by_the_driver(pair):
    servers, driver = pair
    left, right = driver.convert(11, 2.0, 1.0, 0.0)
    assert max(abs(left), abs(right)) == pytest.approx(0.2)
    driver.send({11: (0.5, 0.25)})  # out-of-range actuation is clamped again on send
    wait_for(lambda: servers[0].commands >= 1, 2.0, 'the command')
    assert servers[0].target_wheels == pytest.approx((0.2, 0.1))


def test_odometry_is_reported_as_feedback(pair):
    servers, driver = pair
    wait_for(lambda: set(driver.feedback()) == {11, 12}, 2.0, 'odometry of both robots')
    assert [s.odometry_requests for s in servers] == [1, 1]  # the set on connecting
    report = driver.feedback()[12]
    assert (report.x, report.y, report.theta) == pytest.approx((1.0, 0.5, 1.0))
    driver.send({12: (0.1, 0.1)})
    wait_for(lambda: driver.feedback()[12].x > 1.0, 3.0, 'odometry showing motion')
    moving = driver.feedback()[12]
    # Player's velocity is in the robot frame; the feedback is rotated into the odometry's.
    assert math.atan2(moving.vy, moving.vx) == pytest.approx(moving.theta)


def test_corrupt_stream_drops_the_connection_and_reconnects(pair):
    servers, driver = pair
    servers[0].inject(struct.pack('>IIIIIIdII', 0, 0, 4, 0, 42, 1, 0.0, 0, 0))
    wait_for(lambda: driver.connections[11].connects >= 2, 5.0, 'the reconnection')
    wait_for(lambda: driver.link(11).connected, 5.0, 'the new subscription')
    driver.send({11: (0.05, 0.05)})
    wait_for(lambda: servers[0].commands >= 1, 2.0, 'a command after reconnecting')
    assert driver.link(12).connected and driver.connections[12].connects == 1


def test_truncated_message_then_disconnect_is_reported_and_reconnected(pair):
    servers, driver = pair
    servers[0].inject(pp.Header(pp.DevAddr(), pp.MSGTYPE_DATA, pp.POSITION2D_DATA_STATE,
                                size=52).pack() + b'\0' * 20)
    servers[0].disconnect_clients()
    connection = driver.connections[11]
    wait_for(lambda: connection.connects >= 2 and driver.link(11).connected, 5.0,
             'the reconnection')
    # Unless a pushed message slipped in between (then it is a corrupt header), the reason
    # names the truncation.
    reason = connection.disconnects[0]
    assert any(text in reason for text in ('mid-message (60 bytes', 'unknown message type',
                                           'exceeds')), reason


def test_server_vanishing_and_coming_back_on_the_same_port():
    server = FakePlayerServer(Pose(0.0, 0.0, 0.0), LIMITS).start()
    address = server.address
    driver = create_driver('khepera3', DriverConfig(robot_ids=(5,), hosts=(host_of(server),),
                                                    reconnect_period_s=0.05))
    driver.connect()
    try:
        wait_for(lambda: driver.link(5).connected, 5.0, 'the subscription')
        server.stop()
        wait_for(lambda: not driver.link(5).connected, 5.0, 'the loss to be noticed')
        assert 'Player' in driver.link(5).error
        driver.send({5: (0.1, 0.1)})  # dead link: recorded, not raised
        server = FakePlayerServer(Pose(0.0, 0.0, 0.0), LIMITS, listen=address).start()
        wait_for(lambda: driver.link(5).connected, 5.0, 'the reconnection')
        driver.send({5: (0.1, 0.1)})
        wait_for(lambda: server.commands >= 1, 2.0, 'a command after reconnecting')
    finally:
        driver.close()
        server.stop()


def test_wrong_device_index_is_refused_and_reported():
    server = FakePlayerServer(Pose(0.0, 0.0, 0.0), LIMITS, index=0).start()
    driver = create_driver('khepera3', DriverConfig(
        robot_ids=(5,), hosts=(host_of(server),), player_index=3, reconnect_period_s=0.05))
    driver.connect()
    try:
        wait_for(lambda: 'refused' in driver.link(5).error, 5.0, 'the refusal')
        assert not driver.link(5).connected and server.nacks >= 1
    finally:
        driver.close()
        server.stop()


def test_non_player_server_is_reported():
    listener = socket.create_server(('127.0.0.1', 0))
    port = listener.getsockname()[1]
    driver = create_driver('khepera3', DriverConfig(
        robot_ids=(5,), hosts=(f'127.0.0.1:{port}',), reconnect_period_s=0.05))
    driver.connect()
    try:
        client, _ = listener.accept()
        client.sendall(b'SSH-2.0-OpenSSH_9.2'.ljust(pp.BANNER_SIZE, b'\n'))
        wait_for(lambda: 'not a Player banner' in driver.link(5).error, 5.0, 'the error')
        client.close()
    finally:
        driver.close()
        listener.close()


def test_pull_mode_request_data_is_answered_with_data_then_synch():
    server = FakePlayerServer(Pose(0.25, 0.0, 0.0), LIMITS).start()
    try:
        sock = socket.create_connection(server.address, timeout=2.0)
        assert pp.parse_banner(sock.recv(pp.BANNER_SIZE, socket.MSG_WAITALL)) == '3.0.2'
        request = pp.Header(pp.DevAddr(interf=pp.PLAYER_CODE), pp.MSGTYPE_REQ, 0)
        # Pull mode first, so no pushed data can come between the replies.
        for subtype, body in ((pp.PLAYER_REQ_DATAMODE, pp.pack_datamode(pp.DATAMODE_PULL)),
                              (pp.PLAYER_REQ_DEV, pp.DeviceRequest(
                                  pp.DevAddr(), pp.OPEN_MODE).pack()),
                              (pp.PLAYER_REQ_DATA, b'')):
            sock.sendall(pp.message(pp.Header(request.addr, pp.MSGTYPE_REQ, subtype), body))
        reader = pp.MessageReader()
        messages = []
        while len(messages) < 5:
            messages += reader.feed(sock.recv(4096))
        kinds = [(h.msg_type, h.subtype) for h, _ in messages]
        assert kinds == [(pp.MSGTYPE_RESP_ACK, pp.PLAYER_REQ_DATAMODE),
                         (pp.MSGTYPE_RESP_ACK, pp.PLAYER_REQ_DEV),
                         (pp.MSGTYPE_RESP_ACK, pp.PLAYER_REQ_DATA),
                         (pp.MSGTYPE_DATA, pp.POSITION2D_DATA_STATE),
                         (pp.MSGTYPE_SYNCH, pp.PLAYER_SYNCH_OK)]
        assert pp.Position2dState.unpack(messages[3][1]).x == 0.25
        sock.close()
    finally:
        server.stop()


def odometry_of(server):
    pose = server.odometry()
    return pose.x, pose.y, pose.theta


@contextlib.contextmanager
def lone_robot(**config):
    """Yield a fake Player server of a robot at (1.0, 0.5, 1.0) and a driver of it as id 5."""
    server = FakePlayerServer(Pose(1.0, 0.5, 1.0), LIMITS).start()
    driver = create_driver('khepera3', DriverConfig(robot_ids=(5,), hosts=(host_of(server),),
                                                    **config))
    driver.connect()
    try:
        yield server, driver
    finally:
        driver.close()
        server.stop()


def test_odometry_is_reset_to_zero_on_connect_without_initial_poses():
    with lone_robot(differential=LIMITS) as (server, driver):
        wait_for(lambda: 5 in driver.feedback(), 5.0, 'odometry after the reset')
        assert server.odometry_requests == 1
        report = driver.feedback()[5]
        # Nothing from before the acknowledgement survives: the robot stands at the origin
        # of its new odometry frame, heading 0, although it is at (1.0, 0.5, 1.0).
        assert (report.x, report.y, report.theta) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
        assert (server.pose.x, server.pose.y) == (1.0, 0.5)
        driver.send({5: (0.1, 0.1)})
        wait_for(lambda: driver.feedback()[5].x > 0.01, 3.0, 'odometry showing motion')
        moving = driver.feedback()[5]
        assert moving.y == pytest.approx(0.0, abs=1e-6)  # straight ahead along its new x
        assert server.pose.y > 0.5  # in the arena it drives at heading 1 rad


def test_odometry_is_set_to_the_initial_pose_on_connect():
    with lone_robot(differential=LIMITS, initial_poses=((2.0, -1.0, 0.5),)) as (
            server, driver):
        wait_for(lambda: 5 in driver.feedback(), 5.0, 'odometry after the set')
        report = driver.feedback()[5]
        assert (report.x, report.y, report.theta) == pytest.approx((2.0, -1.0, 0.5))
        assert odometry_of(server) == pytest.approx((2.0, -1.0, 0.5))
        assert server.odometry_requests == 1
        driver.send({5: (0.1, 0.1)})
        wait_for(lambda: driver.feedback()[5].x > 2.01, 3.0, 'odometry showing motion')
        moving = driver.feedback()[5]
        # Straight ahead at heading 0.5 rad in the new frame.
        assert math.atan2(moving.y + 1.0, moving.x - 2.0) == pytest.approx(0.5, abs=1e-3)


def test_odometry_is_left_alone_without_reset_on_connect():
    with lone_robot(reset_odometry_on_connect=False) as (server, driver):
        wait_for(lambda: 5 in driver.feedback(), 5.0, 'odometry')
        report = driver.feedback()[5]
        assert (report.x, report.y, report.theta) == pytest.approx((1.0, 0.5, 1.0))
        assert server.odometry_requests == 0


def test_reset_odometry_on_demand_zeroes_every_robot(pair):
    servers, driver = pair
    wait_for(lambda: set(driver.feedback()) == {11, 12}, 2.0, 'odometry of both robots')
    assert driver.reset_odometry() == {11: '', 12: ''}
    # The reports from before the acknowledgement are dropped at once.
    for report in driver.feedback().values():
        assert (report.x, report.y, report.theta) == pytest.approx((0, 0, 0), abs=1e-9)
    wait_for(lambda: set(driver.feedback()) == {11, 12}, 2.0, 'odometry after the reset')
    for server in servers:
        assert server.odometry_requests == 2
        assert odometry_of(server) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert driver.diagnostics()['odometry_resets'] == 4
    # The robots stood still: their true poses did not move.
    assert (servers[1].pose.x, servers[1].pose.theta) == (1.0, 1.0)


def test_reconnecting_keeps_the_odometry(pair):
    servers, driver = pair
    connection = driver.connections[11]
    servers[0].disconnect_clients()
    wait_for(lambda: connection.connects >= 2 and driver.link(11).connected, 5.0,
             'the reconnection')
    assert servers[0].odometry_requests == 1  # set once, on the first connection only


class NoOdometryRequests(FakePlayerServer):
    """A Player server whose position2d driver refuses odometry requests."""

    def _position2d_request(self, client, header, body):
        self.nacks += 1
        self._reply(client, header, pp.MSGTYPE_RESP_NACK, b'')


def test_a_refused_reset_on_connect_is_reported_and_names_the_way_out():
    server = NoOdometryRequests(Pose(0.0, 0.0, 0.0), LIMITS).start()
    driver = create_driver('khepera3', DriverConfig(
        robot_ids=(5,), hosts=(host_of(server),), reconnect_period_s=0.05))
    driver.connect()
    try:
        wait_for(lambda: 'did not take the odometry reset' in driver.link(5).error, 5.0,
                 'the refusal')
        assert 'RESP_NACK' in driver.link(5).error
        assert 'reset_odometry_on_connect:=false' in driver.link(5).error
        assert not driver.link(5).connected
    finally:
        driver.close()
        server.stop()


def test_reset_odometry_reports_refusals_and_dead_links():
    refusing = NoOdometryRequests(Pose(0.0, 0.0, 0.0), LIMITS).start()
    gone = FakePlayerServer(Pose(0.0, 0.0, 0.0), LIMITS).start()
    driver = create_driver('khepera3', DriverConfig(
        robot_ids=(5, 6), hosts=(host_of(refusing), host_of(gone)),
        reset_odometry_on_connect=False, reconnect_period_s=0.05))
    driver.connect()
    try:
        wait_for(lambda: driver.link(5).connected and driver.link(6).connected, 5.0,
                 'both subscriptions')
        gone.stop()
        wait_for(lambda: not driver.link(6).connected, 5.0, 'the loss to be noticed')
        results = driver.reset_odometry()
        assert results[5] == 'robot 5: request 6 refused (RESP_NACK)'
        assert results[6].startswith('robot 6 is not connected')
        assert driver.link(5).connected  # a refused request does not drop the link
    finally:
        driver.close()
        refusing.stop()


class DataBehindEveryReply(FakePlayerServer):
    """A Player server that sends odometry only in the same write as each acknowledgement."""

    def _send_data(self, client):
        pass  # no other pushes

    def _reply(self, client, header, msg_type, body):
        reply = pp.message(pp.Header(header.addr, msg_type, header.subtype, time.time(),
                                     header.seq), body)
        if msg_type == pp.MSGTYPE_RESP_ACK:
            reply += self._data_message()
        client.send(reply)


@pytest.mark.parametrize('reset', [True, False])
def test_odometry_right_behind_a_reply_is_kept(reset):
    """Issue 18: data at the earliest moment, in the read that brings the last reply.

    The server pushes nothing else: the report glued to the last acknowledgement (datamode,
    or the odometry reset) must be the one the driver keeps.
    """
    server = DataBehindEveryReply(Pose(1.0, 0.5, 1.0), LIMITS).start()
    driver = create_driver('khepera3', DriverConfig(
        robot_ids=(5,), hosts=(host_of(server),), reset_odometry_on_connect=reset))
    driver.connect()
    try:
        wait_for(lambda: 5 in driver.feedback(), 5.0, 'the odometry sent with the reply')
        report = driver.feedback()[5]
        expected = (0.0, 0.0, 0.0) if reset else (1.0, 0.5, 1.0)
        assert (report.x, report.y, report.theta) == pytest.approx(expected, abs=1e-9)
    finally:
        driver.close()
        server.stop()


def test_requests_sent_before_the_server_starts_are_answered():
    """Issue 18: a client already talking when the fake server's threads start."""
    server = FakePlayerServer(Pose(0.25, 0.0, 0.0), LIMITS)  # listening, not started
    sock = socket.create_connection(server.address, timeout=5.0)
    try:
        player = pp.DevAddr(interf=pp.PLAYER_CODE)
        sock.sendall(pp.message(pp.Header(player, pp.MSGTYPE_REQ, pp.PLAYER_REQ_DEV),
                                pp.DeviceRequest(pp.DevAddr(), pp.OPEN_MODE).pack())
                     + pp.message(pp.Header(player, pp.MSGTYPE_REQ, pp.PLAYER_REQ_DATAMODE),
                                  pp.pack_datamode(pp.DATAMODE_PUSH)))
        server.start()
        assert pp.parse_banner(sock.recv(pp.BANNER_SIZE, socket.MSG_WAITALL)) == '3.0.2'
        reader = pp.MessageReader()
        messages = []
        while not any(h.msg_type == pp.MSGTYPE_DATA for h, _ in messages):
            messages += reader.feed(sock.recv(4096))
        kinds = [(h.msg_type, h.subtype) for h, _ in messages]
        assert kinds[:2] == [(pp.MSGTYPE_RESP_ACK, pp.PLAYER_REQ_DEV),
                             (pp.MSGTYPE_RESP_ACK, pp.PLAYER_REQ_DATAMODE)]
        assert pp.Position2dState.unpack(messages[-1][1]).x == 0.25
    finally:
        sock.close()
        server.stop()


def test_a_lost_link_is_reported_once_when_it_fails_and_once_when_it_recovers():
    """Issue 17: one event when the server goes, one when it is back, not one per retry."""
    server = FakePlayerServer(Pose(0.0, 0.0, 0.0), LIMITS)
    address = server.address
    server.stop()  # nobody listens yet: the very first attempts fail
    driver = create_driver('khepera3', DriverConfig(robot_ids=(5,), hosts=(host_of(server),),
                                                    reconnect_period_s=0.02))
    driver.connect()
    try:
        wait_for(lambda: driver.connections[5].connect_failures >= 3, 5.0, 'failed attempts')
        server = FakePlayerServer(Pose(0.0, 0.0, 0.0), LIMITS, listen=address).start()
        wait_for(lambda: driver.link(5).connected, 5.0, 'the first subscription')
        first = driver.link_events()
        assert [e.failing for e in first] == [True, False]
        assert first[0].text.startswith(f'robot 5: Player {host_of(server)}: cannot subscribe')
        assert first[0].text.endswith('retrying every 0.02 s')
        assert f'robot 5: Player {host_of(server)} subscribed after ' in first[1].text
        failures = driver.connections[5].connect_failures
        server.stop()
        wait_for(lambda: driver.connections[5].connect_failures >= failures + 3, 5.0,
                 'more failed attempts')
        server = FakePlayerServer(Pose(0.0, 0.0, 0.0), LIMITS, listen=address).start()
        wait_for(lambda: driver.link(5).connected, 5.0, 'the reconnection')
        lost, back = driver.link_events()
        assert lost.failing and lost.robot_id == 5
        assert lost.text.startswith(f'robot 5: Player {host_of(server)} lost: ')
        assert not back.failing
        attempts = int(back.text.rsplit('(', 1)[1].split()[0])
        assert attempts >= 3 and back.text.endswith('failed attempts)')
        assert ' subscribed again after ' in back.text
        assert driver.link_events() == []
    finally:
        driver.close()
        server.stop()


# The GPS relay: tracked poses correct the odometry (PLAYER_POSITION2D_REQ_SET_ODOM) ------

def test_corrected_pose_moves_a_late_fix_on_by_the_odometry_since():
    # Odometry went 0.1 m ahead and turned 0.2 rad since the fix was seen; the fix puts the
    # robot elsewhere, heading +y: the correction is that motion, re-based on the fix.
    fixed = corrected_pose((2.0, 1.0, math.pi / 2), (0.0, 0.0, 0.0), (0.1, 0.0, 0.2))
    assert fixed == pytest.approx((2.0, 1.1, math.pi / 2 + 0.2))
    assert corrected_pose((1.0, 2.0, 0.3), (5.0, 5.0, 1.0), (5.0, 5.0, 1.0)) == \
        pytest.approx((1.0, 2.0, 0.3))


def test_relayed_fix_sets_the_odometry_once_per_period():
    with lone_robot(differential=LIMITS, initial_poses=((1.0, 0.5, 1.0),),
                    odometry_fix_period_s=30.0) as (server, driver):
        wait_for(lambda: 5 in driver.feedback(), 5.0, 'odometry after the set on connect')
        # The robot stands still: its odometry then and now agree; it becomes the fix.
        driver.relay_fixes({5: (1.2, 0.4, 0.9, 0.05)})
        wait_for(lambda: server.odometry_requests == 2, 3.0, 'the SET_ODOM of the fix')
        assert odometry_of(server) == pytest.approx((1.2, 0.4, 0.9))
        wait_for(lambda: driver.feedback()[5].x == pytest.approx(1.2), 3.0,
                 'odometry reports in the corrected frame')
        driver.relay_fixes({5: (1.3, 0.4, 0.9, 0.0)})  # within the period: not sent
        driver.relay_fixes({5: (1.3, 0.4, 0.9, 0.0)})
        assert driver.diagnostics()['odometry_fixes'] == 1
        assert server.odometry_requests == 2
        assert driver.diagnostics()['odometry_resets'] == 1  # the set on connect only


def test_a_server_refusing_fixes_gets_no_more_and_one_event_says_so():
    server = NoOdometryRequests(Pose(0.0, 0.0, 0.0), LIMITS).start()
    driver = create_driver('khepera3', DriverConfig(
        robot_ids=(5,), hosts=(host_of(server),), reset_odometry_on_connect=False,
        odometry_fix_period_s=0.05))
    driver.connect()
    try:
        wait_for(lambda: driver.link(5).connected, 5.0, 'the subscription')
        driver.link_events()
        driver.relay_fixes({5: (1.0, 1.0, 0.0, 0.0)})
        wait_for(lambda: server.nacks == 1, 3.0, 'the refusal')

        def refusal_seen():
            time.sleep(0.06)  # past odometry_fix_period_s: the relay may send again
            driver.relay_fixes({5: (1.0, 1.0, 0.0, 0.0)})
            return 'GPS relay off' in driver.link(5).error

        wait_for(refusal_seen, 3.0, 'the relay to notice the refusal')
        events = driver.link_events()
        assert len(events) == 1 and events[0].failing and 'RESP_NACK' in events[0].text
        driver.relay_fixes({5: (1.0, 1.0, 0.0, 0.0)})
        assert server.nacks == 1 and driver.link(5).connected
    finally:
        driver.close()
        server.stop()
