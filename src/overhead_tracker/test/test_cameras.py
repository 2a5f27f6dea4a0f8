"""Camera sources: kinds, timestamps, failures and retries, the synthetic camera."""

from __future__ import annotations

import socket
import threading

from arenas import make_arena
import cv2
import numpy as np
from overhead_tracker.cameras import (camera_kind, ImageFolderCamera, open_source,
                                      RetryingCamera, SyntheticCamera, VideoCaptureCamera)
from overhead_tracker.detection import TagDetector
from overhead_tracker.errors import CameraError
from overhead_tracker.pipeline import CameraFrame
from overhead_tracker.synthetic import Effects, overhead_view
import pytest


@pytest.mark.parametrize('source, kind', [
    ('synthetic', 'synthetic'), ('/dev/video2', 'v4l2'), ('0', 'v4l2'),
    ('rtsp://10.0.0.5/stream', 'stream'), ('http://cam.local/mjpg', 'stream'),
    ('run.mp4', 'video'),
])
def test_source_strings_pick_their_camera_kind(source, kind):
    assert camera_kind(source) == kind


def write_images(folder, count, size=(64, 48)):
    folder.mkdir(exist_ok=True)
    for k in range(count):
        image = np.full((size[1], size[0]), 10 * k, np.uint8)
        cv2.imwrite(str(folder / f'frame_{k:04d}.png'), image)


def test_image_folder_is_read_in_name_order_with_media_timestamps(tmp_path):
    write_images(tmp_path / 'frames', 3)
    (tmp_path / 'frames' / 'notes.txt').write_text('not an image', encoding='utf-8')
    camera = open_source('top', str(tmp_path / 'frames'), fps=20.0)
    assert isinstance(camera, ImageFolderCamera)
    camera.start()
    frames = [camera.read() for _ in range(4)]
    assert frames[3] is None
    assert [f.stamp_ns for f in frames[:3]] == [0, 50_000_000, 100_000_000]
    assert [int(f.image[0, 0]) for f in frames[:3]] == [0, 10, 20]


def test_unreadable_image_names_the_file_and_the_next_read_goes_on(tmp_path):
    write_images(tmp_path / 'frames', 2)
    (tmp_path / 'frames' / 'frame_0000.png').write_bytes(b'garbage')
    camera = ImageFolderCamera('top', str(tmp_path / 'frames'))
    camera.start()
    with pytest.raises(CameraError, match='cannot read image .*frame_0000.png'):
        camera.read()
    assert camera.read().index == 1


def test_empty_or_missing_folder_is_an_error(tmp_path):
    with pytest.raises(CameraError, match='no images'):
        ImageFolderCamera('top', str(tmp_path)).start()
    with pytest.raises(CameraError, match='no such folder'):
        ImageFolderCamera('top', str(tmp_path / 'absent')).start()


def test_video_file_frames_are_stamped_with_media_time(tmp_path):
    path = tmp_path / 'run.avi'
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*'MJPG'), 25.0, (64, 48))
    assert writer.isOpened(), 'OpenCV cannot write MJPG AVI here'
    for k in range(5):
        writer.write(np.full((48, 64, 3), 40 * k, np.uint8))
    writer.release()
    camera = open_source('top', str(path))
    assert isinstance(camera, VideoCaptureCamera) and not camera.live
    camera.start()
    stamps = []
    while (frame := camera.read()) is not None:
        stamps.append(frame.stamp_ns)
    camera.stop()
    assert stamps == [0, 40_000_000, 80_000_000, 120_000_000, 160_000_000]


def test_missing_video_file_and_device_fail_with_a_clear_error(tmp_path):
    with pytest.raises(CameraError, match='no such video file .*absent.mp4'):
        open_source('top', str(tmp_path / 'absent.mp4')).start()
    with pytest.raises(CameraError, match='cannot open /dev/video99'):
        open_source('top', '/dev/video99').start()


def test_a_stream_that_never_answers_fails_to_open_within_its_timeout():
    server = socket.create_server(('127.0.0.1', 0))          # accepts, never answers
    accepted: list[socket.socket] = []
    acceptor = threading.Thread(target=lambda: accepted.append(server.accept()[0]), daemon=True)
    acceptor.start()
    url = f'http://127.0.0.1:{server.getsockname()[1]}/stream'
    camera = VideoCaptureCamera('cam', url, live=True, open_timeout_s=0.5, read_timeout_s=0.5)
    try:
        with pytest.raises(CameraError, match=f'cannot open {url}'):
            camera.start()          # returns (does not hang) once the open timeout is over
    finally:
        server.close()
        for connection in accepted:
            connection.close()
    assert accepted, 'OpenCV did not connect to the stream'


class FlakyCamera:
    """Fails to open until told, then delivers frames until told to drop out."""

    name = 'flaky'
    live = True

    def __init__(self):
        self.available = False
        self.opens = 0
        self.index = 0

    def start(self):
        self.opens += 1
        if not self.available:
            raise CameraError('camera flaky: cannot open /dev/video7')

    def read(self):
        if not self.available:
            raise CameraError('camera flaky: /dev/video7 stopped delivering frames')
        self.index += 1
        return CameraFrame('flaky', np.zeros((2, 2), np.uint8), self.index, self.index)

    def stop(self):
        pass


def test_failed_camera_is_retried_after_the_delay_and_recovers():
    now = [0.0]
    inner = FlakyCamera()
    camera = RetryingCamera(inner, retry_s=2.0, monotonic=lambda: now[0])
    with pytest.raises(CameraError, match='cannot open /dev/video7'):
        camera.read()
    with pytest.raises(CameraError, match=r'cannot open /dev/video7; retrying in 2.0 s'):
        camera.read()
    assert inner.opens == 1
    inner.available = True
    now[0] = 2.5
    assert camera.read().stamp_ns == 1
    inner.available = False          # unplugged
    with pytest.raises(CameraError, match='stopped delivering frames'):
        camera.read()
    assert camera.failures == 2
    inner.available = True
    now[0] = 3.0
    with pytest.raises(CameraError, match='retrying in 1.5 s'):
        camera.read()
    now[0] = 4.6
    assert camera.read() is not None and inner.opens == 3


def test_synthetic_camera_renders_given_robots_stamped_with_their_time():
    arena = make_arena(robots=3)
    view = overhead_view(1280, 720, arena.size_m)
    clock = [1_000]
    camera = SyntheticCamera('sim', arena, view, Effects(noise_sigma=1.0), fps=0.0,
                             clock=lambda: clock[0], stale_timeout_s=0.05)
    camera.start()
    empty = camera.read()
    assert empty.stamp_ns == 1_000
    assert sorted(TagDetector().detect(empty.image).ids.tolist()) == [500, 501, 502, 503]
    camera.set_robots([0, 2, 42], [0.5, 1.0, 1.5], [0.5, 0.7, 1.0], [0.0, 1.0, 2.0],
                      stamp_ns=5_000)
    frame = camera.read()
    assert frame.stamp_ns == 5_000 and frame.index == 1
    # Robot 42 is not one of the arena's robots: not drawn.
    assert sorted(TagDetector().detect(frame.image).ids.tolist()) == [0, 2, 500, 501, 502, 503]
    # The same stamped poses are not rendered twice: without newer ones the camera reports.
    with pytest.raises(CameraError, match='no new robot poses'):
        camera.read()
    camera.set_robots([0], [0.5], [0.5], [0.0], stamp_ns=6_000)
    assert camera.read().stamp_ns == 6_000
