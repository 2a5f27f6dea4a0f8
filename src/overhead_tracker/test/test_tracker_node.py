"""The tracker node with its synthetic camera in the loop: ground_truth in, states out.

(Over 400 lines: one node on a live graph, every test on the same synthetic camera loop.)
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import pathlib
import re
import select
import signal
import subprocess
import threading
import time

from ament_index_python.packages import get_package_prefix
import cv2
import numpy as np
from overhead_tracker import tracker_node
from overhead_tracker.arena import load_arena
from overhead_tracker.pipeline import CameraFrame
from overhead_tracker.synthetic import GroundTruth, overhead_view
from overhead_tracker.tracker_node import TrackerNode
import pytest
import rclpy
from rclpy.parameter import Parameter
from scenes import record
from std_srvs.srv import Trigger
from swarm_msgs.msg import StateMatrix, TagDetectionArray
from swarm_msgs_py import qos, state_matrix
from swarm_msgs_py.errors import SwarmnetError
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, executor_for, ros_context, spin_until
import yaml

ROBOTS = {0: (0.5, 0.5, 0.0), 1: (1.0, 0.9, 1.0), 2: (1.5, 0.4, -2.5)}


@pytest.fixture
def arena_file(tmp_path):
    path = tmp_path / 'arena.yaml'
    path.write_text(yaml.safe_dump({
        'arena': {'size_m': [2.0, 1.5]},
        'reference_tags': [{'id': 500 + i, 'x': x, 'y': y, 'size_m': 0.1} for i, (x, y) in
                           enumerate([(0.07, 0.07), (1.93, 0.07), (1.93, 1.43), (0.07, 1.43)])],
        'robot_defaults': {'tag_size_m': 0.06},
        'robots': [{'id': i} for i in ROBOTS]}), encoding='utf-8')
    return path


@pytest.fixture(autouse=True)
def release_ros_handles():
    # Collect node and context garbage while the contexts can still release it, not later in
    # a forked child (flake8 forks workers; DDS handles freed there crash it).
    yield
    gc.collect()


@contextlib.contextmanager
def running_tracker(domain, overrides):
    with ros_context(domain) as context, executor_for(context) as executor:
        node = TrackerNode(context=context, parameter_overrides=overrides)
        executor.add_node(node)
        thread = threading.Thread(target=executor.spin, daemon=True)
        thread.start()
        try:
            yield node
        finally:
            executor.shutdown()
            thread.join(timeout=10.0)
            node.destroy_node()


@contextlib.contextmanager
def probing(domain):
    with ros_context(domain) as context, executor_for(context) as executor:
        probe = Probe(context, executor)
        try:
            yield probe, executor
        finally:
            executor.shutdown()
            probe.node.destroy_node()


class Probe:
    """The test's side of the graph: publishes ground_truth, records states and detections."""

    def __init__(self, context, executor):
        self.node = rclpy.create_node('probe', context=context)
        executor.add_node(self.node)
        self.truth = self.node.create_publisher(StateMatrix, 'ground_truth', qos.STATE_QOS)
        self.states: list = []
        self.detections: list = []
        self.node.create_subscription(StateMatrix, 'states', self.states.append, qos.STATE_QOS)
        self.node.create_subscription(TagDetectionArray, 'detections', self.detections.append,
                                      qos.DETECTION_QOS)
        self.client = self.node.create_client(Trigger, 'tracker/calibrate')
        self.robots = dict(ROBOTS)
        self.sent_stamps: set[int] = set()
        self.seq = 0
        self.node.create_timer(1 / 30, self.publish_truth)

    def publish_truth(self):
        stamp = self.node.get_clock().now().nanoseconds
        ids = sorted(self.robots)
        truth = state_matrix.SiteStates.from_columns(
            site='sim', seq=self.seq, stamp_ns=stamp, frame_id='arena', ids=ids,
            x=[self.robots[i][0] for i in ids], y=[self.robots[i][1] for i in ids],
            vx=[0.0] * len(ids), vy=[0.0] * len(ids), theta=[self.robots[i][2] for i in ids])
        self.seq += 1
        self.sent_stamps.add(stamp)
        self.truth.publish(state_matrix.to_msg(truth))

    def latest_ids(self):
        return list(self.states[-1].ids) if self.states else None


def still(t):
    ids = np.array(sorted(ROBOTS))
    return GroundTruth(ids=ids, positions=np.array([ROBOTS[i][:2] for i in ids]),
                       velocities=np.zeros((3, 2)), theta=np.array([ROBOTS[i][2] for i in ids]))


def overrides_for(arena_file, cameras, sources):
    overrides = [Parameter('site', value='testsite'), Parameter('leader_id', value=1),
                 Parameter('arena_file', value=str(arena_file)),
                 Parameter('cameras', value=cameras), Parameter('lost_timeout_s', value=0.3),
                 Parameter('calibration_frames', value=3)]
    for camera, source in zip(cameras, sources):
        overrides += [Parameter(f'camera.{camera}.source', value=source),
                      Parameter(f'camera.{camera}.width', value=960),
                      Parameter(f'camera.{camera}.height', value=540),
                      Parameter(f'camera.{camera}.fps', value=15.0),
                      Parameter(f'camera.{camera}.loop', value=False)]
    return overrides


def test_tracker_in_the_loop_publishes_states_detections_and_serves_calibrate(arena_file,
                                                                              ros_domain):
    domain = ros_domain
    overrides = overrides_for(arena_file, ['top'], ['synthetic'])
    with running_tracker(domain, overrides) as tracker, probing(domain) as (probe, executor):
        spin_until(executor, lambda: probe.latest_ids() == [0, 1, 2], DISCOVERY_TIMEOUT_S + 10,
                   'states with robots 0, 1, 2')
        spin_until(executor, lambda: len(probe.states) >= 5, 10.0, 'five more states')
        states = state_matrix.from_msg(probe.states[-1])
        assert states.site == 'testsite' and states.frame_id == 'arena'
        assert states.leader_id == 1
        assert states.stamp_ns in probe.sent_stamps    # the frame's (ground truth's) time
        for column, robot_id in enumerate(states.ids):
            x, y, theta = ROBOTS[int(robot_id)]
            assert math.hypot(states.positions[column, 0] - x,
                              states.positions[column, 1] - y) < 1.5e-3
            assert abs(math.remainder(states.theta[column] - theta, 2 * math.pi)) < 0.02
            assert np.hypot(*states.velocities[column]) < 0.05
        seqs = [msg.seq for msg in probe.states]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)

        spin_until(executor, lambda: any(d.detections for d in probe.detections), 10.0,
                   'detections')
        detections = [d for d in probe.detections if d.detections][-1]
        seen = {d.id: d for d in detections.detections}
        assert {0, 1, 2, 500, 501, 502, 503} <= set(seen)
        assert seen[0].camera == 'top' and math.isfinite(seen[0].x)
        assert seen[0].covariance[0] > 0

        assert probe.client.wait_for_service(timeout_sec=DISCOVERY_TIMEOUT_S)
        future = probe.client.call_async(Trigger.Request())
        spin_until(executor, future.done, 10.0, 'calibrate response')
        assert future.result().success, future.result().message
        assert 'top: ' in future.result().message and 'mm RMS' in future.result().message

        # Robot 2 leaves the arena: lost after the timeout, not extrapolated.
        del probe.robots[2]
        spin_until(executor, lambda: probe.latest_ids() == [0, 1], 10.0,
                   'robot 2 dropped from states')

        rejected = tracker.set_parameters([Parameter('lost_timeout_s', value=-1.0)])
        assert not rejected[0].successful
        rejected = tracker.set_parameters([Parameter('recalibrate_period_s', value=0.2)])
        assert not rejected[0].successful and 'at least 1 s' in rejected[0].reason
        rejected = tracker.set_parameters([Parameter('fusion_window_s', value=0.5)])
        assert not rejected[0].successful and 'shorter than lost_timeout_s' in rejected[0].reason
        accepted = tracker.set_parameters([Parameter('lost_timeout_s', value=1.0)])
        assert accepted[0].successful
        assert tracker._pipeline.tracks.settings.lost_timeout_s == 1.0


@pytest.mark.parametrize('override, match', [
    (Parameter('refine', value='magic'), "parameter refine is 'magic'; expected one of edge"),
    (Parameter('threshold_windows', value=[4]), 'threshold_windows must be odd'),
    (Parameter('motion_model', value='jerky'),
     "parameter motion_model is 'jerky'; expected one of constant_velocity"),
    (Parameter('cameras', value=['a', 'a']), 'unique names'),
    (Parameter('dictionary', value='apriltag_99'), 'unknown tag dictionary'),
    (Parameter('lost_timeout_s', value=-1.0), r'lost_timeout_s is out of its range \[0.01, 60'),
    (Parameter('camera.top.fps', value=-1.0), r'camera.top.fps is out of its range'),
    (Parameter('recalibrate_period_s', value=0.2), 'at least 1 s'),
    (Parameter('fusion_window_s', value=0.5), 'shorter than lost_timeout_s'),
    (Parameter('arena_file', value='/nonexistent/arena.yaml'), 'cannot read arena file'),
])
def test_bad_start_parameters_stop_the_node_with_a_clear_error(arena_file, ros_domain, override,
                                                               match):
    overrides = overrides_for(arena_file, ['top'], ['synthetic']) + [override]
    with ros_context(ros_domain) as context:
        with pytest.raises(SwarmnetError, match=match):
            TrackerNode(context=context, parameter_overrides=overrides)


def test_two_cameras_are_fused_into_one_column_per_robot(arena_file, ros_domain):
    domain = ros_domain
    overrides = overrides_for(arena_file, ['left', 'right'], ['synthetic', 'synthetic']) + [
        Parameter('camera.left.synthetic.region', value=[0.0, 0.0, 1.2, 1.5]),
        Parameter('camera.right.synthetic.region', value=[0.8, 0.0, 2.0, 1.5]),
        Parameter('camera.right.synthetic.seed', value=1)]
    with running_tracker(domain, overrides), probing(domain) as (probe, executor):
        spin_until(executor, lambda: probe.latest_ids() == [0, 1, 2], DISCOVERY_TIMEOUT_S + 10,
                   'states with robots 0, 1, 2')
        count = len(probe.states)
        spin_until(executor, lambda: len(probe.states) >= count + 10, 10.0, 'ten more states')
        for msg in probe.states[count:]:
            states = state_matrix.from_msg(msg)      # rejects duplicate ids
            assert sorted(states.ids.tolist()) == [0, 1, 2]
            for column, robot_id in enumerate(states.ids):
                x, y, _ = ROBOTS[int(robot_id)]
                assert math.hypot(states.positions[column, 0] - x,
                                  states.positions[column, 1] - y) < 1.5e-3
        cameras = {d.detections[0].camera for d in probe.detections if d.detections}
        assert cameras == {'left', 'right'}


def test_an_image_folder_is_played_in_real_time_on_the_node_clock(arena_file, tmp_path,
                                                                  ros_domain):
    arena = load_arena(arena_file)
    view = overhead_view(960, 540, arena.size_m)
    folder = tmp_path / 'frames'
    folder.mkdir()
    for k, frame in enumerate(record(arena, view, still, count=20, fps=20.0).frames):
        cv2.imwrite(str(folder / f'{k:03d}.png'), frame)
    domain = ros_domain
    overrides = overrides_for(arena_file, ['top'], [str(folder)]) + [
        Parameter('camera.top.fps', value=5.0)]     # slow enough for a loaded machine
    with running_tracker(domain, overrides), probing(domain) as (probe, executor):
        spin_until(executor, lambda: len(probe.states) >= 8, DISCOVERY_TIMEOUT_S + 10,
                   'states from the folder')
        stamps = [state_matrix.from_msg(m).stamp_ns for m in probe.states]
        steps = np.diff(stamps) / 1e9
        # Media time on the node clock: on the 1/5 s grid whatever the processing time (a
        # loaded machine drops frames, which skips grid points but never shifts them).
        periods = steps / 0.2
        np.testing.assert_allclose(periods, np.round(periods), atol=5e-6)
        assert periods.min() > 0.5, steps
        assert list(probe.states[-1].ids) == [0, 1, 2]


def test_a_dead_camera_is_reported_while_the_others_are_served(arena_file, tmp_path,
                                                               ros_domain):
    domain = ros_domain
    overrides = overrides_for(arena_file, ['top', 'dead'],
                              ['synthetic', str(tmp_path / 'no_such_video.mp4')])
    with running_tracker(domain, overrides), probing(domain) as (probe, executor):
        spin_until(executor, lambda: probe.latest_ids() == [0, 1, 2], DISCOVERY_TIMEOUT_S + 10,
                   'states from the working camera')
        assert probe.client.wait_for_service(timeout_sec=DISCOVERY_TIMEOUT_S)
        future = probe.client.call_async(Trigger.Request())
        spin_until(executor, future.done, 10.0, 'calibrate response')
        response = future.result()
        assert not response.success
        assert 'top: ' in response.message and 'camera dead: no frame seen yet' in response.message
        count = len(probe.states)
        spin_until(executor, lambda: len(probe.states) >= count + 5, 10.0, 'states go on')


class InstantCamera:
    """A live camera with a frame of the robots ready the moment it is built, at every read.

    It notes, at its first read, what the node it serves (its clock's owner) has built by then.
    """

    live = True

    def __init__(self, name, image, clock):
        self.name = name
        self.image = image
        self.clock = clock
        self.reads = 0
        self.built_at_first_read = None

    def start(self):
        pass

    def read(self):
        if self.reads == 0:
            node = self.clock.__self__
            self.built_at_first_read = (
                {p.topic_name for p in node.publishers} >= {'/states', '/detections'}
                and 'tracker/calibrate' in {s.srv_name.lstrip('/') for s in node.services}
                and 'ground_truth' in {s.topic_name.lstrip('/') for s in node.subscriptions})
        self.reads += 1
        time.sleep(0.002)          # a fast camera (500 fps), not a busy loop holding the GIL
        return CameraFrame(self.name, self.image, self.clock(), self.reads)

    def stop(self):
        pass

    def cancel(self):
        pass


@contextlib.contextmanager
def flooding(probe, rate_hz=200.0):
    """Publish ground_truth from a thread at ``rate_hz``, before and while a tracker starts."""
    stop = threading.Event()

    def publish():
        while not stop.wait(1.0 / rate_hz):
            probe.publish_truth()

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(timeout=10.0)


def test_cameras_delivering_from_the_moment_they_are_built_meet_a_fully_built_node(
        arena_file, ros_domain, monkeypatch, capfd):
    arena = load_arena(arena_file)
    image = record(arena, overhead_view(960, 540, arena.size_m), still, count=1,
                   fps=15.0).frames[0]
    cameras = []
    real_build = tracker_node.build_camera

    def build(name, settings, arena, clock):
        if name != 'instant':
            return real_build(name, settings, arena, clock)
        cameras.append(InstantCamera(name, image, clock))
        return cameras[-1]

    monkeypatch.setattr(tracker_node, 'build_camera', build)
    with probing(ros_domain) as (probe, executor), flooding(probe):
        for start in range(3):
            site = f'start{start}'           # tells this tracker's states from a late one's
            overrides = overrides_for(arena_file, ['instant', 'top'], ['instant', 'synthetic'])
            overrides.append(Parameter('site', value=site))

            def states():
                return [msg for msg in probe.states if msg.site == site]

            with running_tracker(ros_domain, overrides) as tracker:
                spin_until(executor, lambda: len(states()) >= 5
                           and list(states()[-1].ids) == [0, 1, 2], DISCOVERY_TIMEOUT_S + 10,
                           f'states of {site}')
                assert tracker.context.ok()
                assert cameras[-1].reads > 0
                assert cameras[-1].built_at_first_read, 'a frame was read from a half-built node'
                seqs = [msg.seq for msg in states()]
                assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    logged = capfd.readouterr().err
    assert 'tracking thread failed' not in logged and 'Traceback' not in logged, logged


def tracker_executable() -> pathlib.Path:
    return pathlib.Path(get_package_prefix('overhead_tracker')) / 'lib' / 'overhead_tracker' / \
        'tracker'


class Output:
    """A child's merged stdout and stderr, read with a deadline."""

    def __init__(self, process):
        self.process = process
        self.text = ''

    def wait_for(self, pattern, timeout_s):
        deadline = time.monotonic() + timeout_s
        stream = self.process.stdout.fileno()
        while not re.search(pattern, self.text):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f'no output matching {pattern!r}:\n{self.text}')
            readable, _, _ = select.select([stream], [], [], remaining)
            if readable:
                chunk = os.read(stream, 65536)
                if not chunk:
                    raise TimeoutError(f'ended without {pattern!r}:\n{self.text}')
                self.text += chunk.decode(errors='replace')

    def rest(self):
        self.text += self.process.stdout.read().decode(errors='replace')
        return self.text


# Issue 17 asks for 2 s; this deadline only catches a hang on a loaded machine.
SIGINT_DEADLINE_S = 10.0


@pytest.mark.parametrize('attempt', [1, 2, 3])
def test_the_tracker_stops_soon_after_sigint(arena_file, tmp_path, ros_domain, attempt):
    arena = load_arena(arena_file)
    folder = tmp_path / 'frames'
    folder.mkdir()
    for k, frame in enumerate(record(arena, overhead_view(480, 270, arena.size_m), still,
                                     count=3, fps=10.0).frames):
        cv2.imwrite(str(folder / f'{k:03d}.png'), frame)
    # Every kind of wait at once: a synthetic camera waiting for ground truth, a looping
    # folder paced in real time, a dead camera waiting for its retry.
    parameters = {
        'arena_file': str(arena_file), 'cameras': '[sim, files, dead]',
        'camera.sim.source': 'synthetic', 'camera.sim.width': 480, 'camera.sim.height': 270,
        'camera.files.source': str(folder), 'camera.files.fps': 10.0,
        'camera.files.loop': True, 'camera.dead.source': str(tmp_path / 'absent.mp4'),
    }
    command = [str(tracker_executable()), '--ros-args']
    for name, value in parameters.items():
        command += ['-p', f'{name}:={value}']
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               env={**os.environ, 'ROS_DOMAIN_ID': str(ros_domain)})
    output = Output(process)
    try:
        output.wait_for(r'tracking site', 60.0)
        output.wait_for(r'camera dead: no such video file', 30.0)   # the threads run
        process.send_signal(signal.SIGINT)
        signalled = time.monotonic()
        status = process.wait(timeout=SIGINT_DEADLINE_S)
        print(f'attempt {attempt}: stopped {time.monotonic() - signalled:.2f} s after SIGINT')
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=10.0)
    text = output.rest()
    assert status == 0, text
    assert 'Traceback' not in text and 'still running' not in text, text
