"""A site's real hardware sources: the micro-car radio, the Khepera IIIs' Player servers, cameras.

Pure module (no rclpy). The ``check_*`` functions raise PlanError for a source that cannot be
right (a malformed URL, a bad ``host:port``, a camera file that does not exist): the site is
not started. ``preflight`` returns one warning per source that is only down now (a radio not
plugged in, a Player host that does not answer, a camera device missing): the site starts
anyway, and each node names the source it cannot reach and keeps serving the others (the
micro-car driver reopens its port, each Khepera III's connection retries, the tracker reopens
a camera every ``camera_retry_s``).
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
import pathlib
import re
import socket

from swarm_experiments.errors import PlanError

# pyserial's URL handlers (serial.serial_for_url); a plain path is a device (/dev/ttyUSB0).
SERIAL_SCHEMES = ('socket', 'rfc2217', 'loop', 'spy', 'alt', 'hwgrep', 'cp2110')
# The tracker's camera kinds (overhead_tracker.cameras.camera_kind), and the one that is fake.
SYNTHETIC = 'synthetic'
NO_CAMERA = 'none'
PLAYER_PORT = 6665
PLAYER_BANNER = b'Player v.'
# How long a preflight probe waits for a host, s (all hosts are probed at once).
PROBE_TIMEOUT_S = 1.0
_STREAM_PORTS = {'rtsp': 554, 'rtsps': 322, 'http': 80, 'https': 443}
_CAMERA_NAME = re.compile(r'^([a-z][a-z0-9_]*)=(.+)$')
_URL = re.compile(r'^([a-zA-Z][a-zA-Z0-9+.-]*)://(.*)$')


def _host_port(text: str, default_port: int | None, what: str) -> tuple[str, int]:
    """Split ``host:port`` (``[v6]:port`` too); raise PlanError naming ``what``."""
    host, sep, port = text.rpartition(':')
    if not sep:
        host, port = text, '' if default_port is None else str(default_port)
    host = host.strip('[]')
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise PlanError(f'{what} {text!r}: expected HOST:PORT, port 1..65535')
    return host, int(port)


def check_radio(url: str) -> None:
    """Raise PlanError unless ``url`` is a serial device path or a pyserial URL."""
    match = _URL.match(url)
    if match is None:
        if not url.startswith('/'):
            raise PlanError(f'radio {url!r}: expected a device path (/dev/ttyUSB0) or a '
                            'pyserial URL (socket://HOST:PORT, rfc2217://HOST:PORT, loop://)')
        return
    scheme, rest = match[1].lower(), match[2]
    if scheme not in SERIAL_SCHEMES:
        raise PlanError(f'radio {url!r}: unknown scheme {scheme}:// (pyserial knows '
                        f'{", ".join(s + "://" for s in SERIAL_SCHEMES)})')
    if scheme in ('socket', 'rfc2217'):
        _host_port(rest.split('?', 1)[0].rstrip('/'), None, f'radio {scheme}://')


def check_player_hosts(hosts: Sequence[str], robots: int) -> None:
    """Raise PlanError unless there is one ``host[:port]`` per robot."""
    if len(hosts) != robots:
        raise PlanError(f'{len(hosts)} Player hosts for {robots} robots: give one HOST[:PORT] '
                        'per robot, in robot_ids order (the leader first, then the followers)')
    for host in hosts:
        _host_port(host, PLAYER_PORT, 'Player host')


def parse_cameras(specs: Sequence[str]) -> list[tuple[str, str]]:
    """Return (name, source) of each ``[NAME=]SOURCE``: unnamed ones are top, top2, top3, ...

    Raises:
        PlanError: A name given twice, or a source with a quote (the tracker's parameter
            value is quoted).

    """
    cameras: list[tuple[str, str]] = []
    for k, spec in enumerate(specs):
        match = _CAMERA_NAME.match(spec)
        if match:
            name, source = match[1], match[2]
        else:
            name, source = ('top' if k == 0 else f'top{k + 1}'), spec
        if any(name == seen for seen, _ in cameras):
            raise PlanError(f'camera name {name!r} given twice (NAME=SOURCE names a camera)')
        if "'" in source or '"' in source:
            raise PlanError(f'camera {name}: a source with a quote is not supported '
                            f'({source!r})')
        cameras.append((name, source))
    return cameras


def camera_kind(source: str) -> str:
    """Return ``synthetic``, ``v4l2``, ``stream`` or ``file`` (a video file or image folder)."""
    if source == SYNTHETIC:
        return 'synthetic'
    if source.isdigit() or source.startswith('/dev/video'):
        return 'v4l2'
    if _URL.match(source):
        return 'stream'
    return 'file'


def check_camera(name: str, source: str) -> None:
    """Raise PlanError for a camera file or folder that does not exist."""
    if camera_kind(source) == 'file' and not pathlib.Path(source).exists():
        raise PlanError(f'camera {name}: {source!r} is no camera (a device index, /dev/videoN, '
                        'a stream URL such as rtsp://HOST/PATH) and no such video file or '
                        'image folder exists')


def camera_device(source: str) -> str | None:
    """Return the V4L2 device path of a ``v4l2`` source (``2`` is ``/dev/video2``)."""
    if source.isdigit():
        return f'/dev/video{source}'
    return source if source.startswith('/dev/video') else None


def _probe_tcp(host: str, port: int, banner: bytes = b'') -> str:
    """Return '' if ``host:port`` accepts a connection (and sends ``banner`` first)."""
    try:
        with socket.create_connection((host, port), timeout=PROBE_TIMEOUT_S) as sock:
            if banner:
                sock.settimeout(PROBE_TIMEOUT_S)
                received = b''
                while len(received) < len(banner):
                    chunk = sock.recv(len(banner) - len(received))
                    if not chunk:
                        break
                    received += chunk
                if received != banner:
                    return f'answers, but not as a Player server (first bytes {received!r})'
    except OSError as error:
        return f'unreachable: {error}'
    return ''


def radio_problem(url: str) -> str:
    """Return what is wrong with the radio now ('' when it looks reachable)."""
    match = _URL.match(url)
    if match is None:
        return '' if pathlib.Path(url).exists() else \
            'no such device (is the radio plugged in? ls /dev/serial/by-id)'
    scheme, rest = match[1].lower(), match[2]
    if scheme in ('socket', 'rfc2217'):
        return _probe_tcp(*_host_port(rest.split('?', 1)[0].rstrip('/'), None, 'radio'))
    return ''


def camera_problem(source: str) -> str:
    """Return what is wrong with a camera now ('' when it looks reachable)."""
    device = camera_device(source)
    if device is not None:
        return '' if pathlib.Path(device).exists() else \
            f'no such device {device} (plugged in? v4l2-ctl --list-devices)'
    match = _URL.match(source)
    if match is not None and match[1].lower() in _STREAM_PORTS:
        authority = match[2].split('/', 1)[0].rsplit('@', 1)[-1]
        host, _, port = authority.rpartition(':')
        if not port.isdigit():
            host, port = authority, str(_STREAM_PORTS[match[1].lower()])
        return _probe_tcp(host.strip('[]'), int(port))
    return ''


def preflight(radio: str = '', player_hosts: Sequence[str] = (),
              cameras: Sequence[tuple[str, str]] = ()) -> list[str]:
    """Probe the real sources (at once, at most about PROBE_TIMEOUT_S); return the warnings."""
    probes: list[tuple[str, Future[str]]] = []
    with ThreadPoolExecutor(max_workers=8) as pool:
        if radio:
            probes.append((f'radio {radio}', pool.submit(radio_problem, radio)))
        for host in player_hosts:
            probes.append((f'Player host {host}', pool.submit(
                _probe_tcp, *_host_port(host, PLAYER_PORT, 'Player host'), PLAYER_BANNER)))
        for name, source in cameras:
            if source != SYNTHETIC:
                probes.append((f'camera {name} ({source})',
                               pool.submit(camera_problem, source)))
        return [f'{what}: {problem}' for what, future in probes
                if (problem := future.result())]
