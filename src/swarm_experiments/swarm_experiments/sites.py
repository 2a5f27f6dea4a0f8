"""The sites of each experiment: a site's settings, the paper's two sites, their checks.

Pure module (no rclpy). ``SiteConfig`` is one site (ROS domain, bridge role, testbed,
robots, real hardware sources); ``check_site`` names the first setting that cannot be
planned. ``SITE_PRESETS`` are the paper's two sites, ``experiment_sites`` the sites of each
experiment; ``plan.site_plan`` turns a site into its processes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import dataclasses
from dataclasses import dataclass
import math
import pathlib
import re
import socket
from typing import Any

from swarm_control.control import GAIN_NAMES
from swarm_experiments import hardware
from swarm_experiments.errors import PlanError
from swarm_experiments.testbeds import (area_map, arena_of, REAL_TESTBEDS, SWARM_AREAS,
                                        SwarmArea, TESTBEDS, TRACKING_POINT_M)
from swarm_msgs_py.frame_map import FrameMap

EXPERIMENTS = ('1', '2', '3', 'netem', 'sweep')
ROLES = ('server', 'client', 'none')
# The bridge's transports (swarm_bridge.transport.TRANSPORTS): TLS/TCP links, or Zenoh
# clients of one router (the runner starts it for sites it runs).
TRANSPORTS = ('tls', 'zenoh')
DEFAULT_LISTEN = '127.0.0.1:47470'
SITE_NAME = re.compile(r'^[a-z][a-z0-9_]*$')
# The SiteConfig fields that name a site's real hardware (the runner's per-site options).
HARDWARE_FIELDS = ('radio', 'player_hosts', 'cameras', 'tracker_arena', 'calibration')


@dataclass(frozen=True)
class SiteConfig:
    """One site.

    Attributes:
        name: Site name (namespace ``/<name>``), e.g. ``ucla``.
        domain: Its ROS_DOMAIN_ID (0..232).
        role: Bridge role: ``server``, ``client`` or ``none`` (no bridge).
        testbed: ``virtual`` (fleet_sim), ``tracked`` (fleet_sim's true poses seen by the
            tracker's synthetic camera), ``microcar`` (the micro-car driver against fake
            micro-cars on a pty) or ``khepera3`` (the Khepera III driver against fake Player
            servers on 127.0.0.1).
        robots: Follower ids: ``1-10`` or ``1,2,3``.
        leader: This site's leader robot id (it follows the leader path), or None.
        netns: Network namespace to run in, or None for the host's.
        listen: Where a server's bridge listens, ``HOST:PORT``.
        peers: Bridge peers: ``NAME@HOST:PORT`` to dial (client), ``NAME`` to accept (server);
            with transport zenoh, ``NAME`` of every other site.
        transport: The bridge's transport: ``tls`` (links dialled or accepted) or ``zenoh``
            (a client of the Zenoh router at ``router``).
        router: zenoh: the router's endpoint, e.g. ``tls/127.0.0.1:7447``.
        seed: Fleet simulator seed (start poses), or None for its config's.
        record: Whether the site runs a recorder (a rosbag2 bag of its topics).
        peer_testbeds: ``site=testbed`` of the peers whose robots track another control
            point than this site's, or play another arena (their controllers must model
            them there too).
        swarm_area: Name of the swarm area played (``SWARM_AREAS``); empty: ``testbeds``
            when this site or a peer is on a real testbed, else ``paper``.
        gains: ``NAME=VALUE`` model gains of this site's controller (``GAIN_NAMES``), in
            place of its config's: per-site gains.
        radio: microcar: the radio's serial URL (``/dev/ttyUSB0``, ``socket://HOST:PORT``,
            ``rfc2217://HOST:PORT``); '' for fake micro-cars on a pty.
        player_hosts: khepera3: each robot's Player server ``HOST[:PORT]``, in robot_ids
            order (the leader first); () for fake Player servers on 127.0.0.1.
        cameras: The tracker's cameras, ``[NAME=]SOURCE`` (a device index, ``/dev/videoN``,
            a stream URL, a video file, an image folder, ``synthetic``); () for the
            testbed's default: ``synthetic`` (tracked) or none (microcar, khepera3: states
            from the robots' own reports). ``none``: no tracker. With a tracker, the drivers
            relay its poses (GPS relay); ``synthetic`` at a microcar or khepera3 site renders
            the robots' reports (the lab's camera loop against the fakes).
        tracker_arena: The arena YAML of the floor's reference tags (required with a real
            camera); '' for the generated one (the synthetic camera's).
        calibration: The tracker's calibration file (``calibrate``); '' to calibrate from
            the reference tags at start.

    """

    name: str
    domain: int
    role: str = 'none'
    testbed: str = 'virtual'
    robots: str = ''
    leader: int | None = None
    netns: str | None = None
    listen: str = DEFAULT_LISTEN
    peers: tuple[str, ...] = ()
    transport: str = 'tls'
    router: str = ''
    seed: int | None = None
    record: bool = True
    peer_testbeds: tuple[str, ...] = ()
    radio: str = ''
    player_hosts: tuple[str, ...] = ()
    cameras: tuple[str, ...] = ()
    tracker_arena: str = ''
    calibration: str = ''
    swarm_area: str = ''
    gains: tuple[str, ...] = ()

    @property
    def peer_names(self) -> tuple[str, ...]:
        """The peer sites' names (``peers`` without their addresses)."""
        return tuple(peer.split('@', 1)[0] for peer in self.peers)

    @property
    def camera_sources(self) -> list[tuple[str, str]]:
        """Return the tracker's cameras (name, source), the testbed's default if none given."""
        if not self.cameras:
            return [('top', hardware.SYNTHETIC)] if self.testbed == 'tracked' else []
        if self.cameras == (hardware.NO_CAMERA,):
            return []
        return hardware.parse_cameras(self.cameras)

    @property
    def real_cameras(self) -> bool:
        """Whether the tracker sees through real cameras (not the synthetic one)."""
        return any(source != hardware.SYNTHETIC for _, source in self.camera_sources)

    @property
    def peers_by_testbed(self) -> dict[str, str]:
        """Peer site -> testbed, from ``peer_testbeds``."""
        return dict(entry.partition('=')[::2] for entry in self.peer_testbeds)

    @property
    def area(self) -> SwarmArea:
        """The swarm area this site plays."""
        name = self.swarm_area or ('testbeds' if {self.testbed, *self.peers_by_testbed.values()}
                                   & set(REAL_TESTBEDS) else 'paper')
        return SWARM_AREAS[name]

    @property
    def arena(self) -> tuple[float, float]:
        """This site's floor, [0, 0] to (width, height), m."""
        return arena_of(self.testbed, self.area)

    @property
    def frame_map(self) -> FrameMap:
        """The map from this site's arena to the swarm frame."""
        return area_map(self.testbed, self.area)

    @property
    def frame_maps(self) -> tuple[str, ...]:
        """``site=map`` of this site and its peers (the controller's ``site_frame_maps``)."""
        maps = {self.name: self.frame_map, **{
            peer: area_map(testbed, self.area)
            for peer, testbed in self.peers_by_testbed.items()}}
        if all(m.is_identity for m in maps.values()):
            return ()
        return tuple(f'{site}={m.text()}' for site, m in maps.items())

    @property
    def control_points(self) -> tuple[str, ...]:
        """``site=metres`` of the peers in ``peer_testbeds`` (the controller's parameter)."""
        points = []
        for entry in self.peer_testbeds:
            site, _, testbed = entry.partition('=')
            points.append(f'{site}={TRACKING_POINT_M[testbed]}')
        return tuple(points)


# The paper's two sites: UCLA (client, followers 1-10, the leader) and UC (server).
SITE_PRESETS = {
    'ucla': SiteConfig('ucla', 51, 'client', robots='1-10', leader=0,
                       peers=(f'uc@{DEFAULT_LISTEN}',), seed=1),
    'uc': SiteConfig('uc', 52, 'server', robots='101-110', peers=('ucla',), seed=2),
}


def robot_ids(spec: str) -> list[int]:
    """Parse robot ids as ``1-10`` or ``1,5,7`` (or both: ``1-3,7``); raise PlanError."""
    ids: list[int] = []
    for part in spec.split(','):
        match = re.fullmatch(r'(\d+)-(\d+)', part)
        if match:
            ids.extend(range(int(match[1]), int(match[2]) + 1))
        elif part.isdigit():
            ids.append(int(part))
        else:
            raise PlanError(f'bad robot ids {spec!r}: expected e.g. 1-10 or 1,2,3')
    return ids


def check_site(site: SiteConfig) -> None:
    """Raise PlanError naming the first setting of ``site`` that cannot be planned."""
    if not SITE_NAME.match(site.name):
        raise PlanError(f'bad site name {site.name!r}: lower case letters, digits and _')
    where = f'site {site.name}'
    if site.transport == 'zenoh' and site.name == ROUTER_CERT_NAME:
        raise PlanError(f'{where}: on zenoh, {ROUTER_CERT_NAME!r} names the router (its '
                        'certificate), not a site')
    if not 0 <= site.domain <= 232:
        raise PlanError(f'{where}: domain must be 0..232 (got {site.domain})')
    if site.role not in ROLES:
        raise PlanError(f'{where}: role must be server, client or none (got {site.role!r})')
    if site.testbed not in TESTBEDS:
        raise PlanError(f'{where}: testbed must be {", ".join(TESTBEDS[:-1])} or '
                        f'{TESTBEDS[-1]} (got {site.testbed!r})')
    if not site.robots:
        raise PlanError(f'{where}: robots are required (e.g. 1-10)')
    robot_ids(site.robots)
    if site.leader is not None and site.leader < 0:
        raise PlanError(f'{where}: leader must be a robot id or None (got {site.leader})')
    if site.transport not in TRANSPORTS:
        raise PlanError(f'{where}: transport must be tls or zenoh (got {site.transport!r})')
    if site.transport == 'zenoh' and site.role != 'none':
        if not site.router:
            raise PlanError(f"{where}: transport zenoh needs the router's endpoint (e.g. "
                            'tls/127.0.0.1:7447)')
        if any('@' in peer for peer in site.peers):
            raise PlanError(f'{where}: with transport zenoh, peers are site names (got '
                            f'{", ".join(site.peers)})')
    if site.name in site.peer_names or len(set(site.peer_names)) != len(site.peers):
        raise PlanError(f'{where}: peers must be other sites, each once (got '
                        f'{", ".join(site.peers)})')
    host, _, port = site.listen.rpartition(':')
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise PlanError(f'{where}: listen must be HOST:PORT (got {site.listen!r})')
    for entry in site.peer_testbeds:
        peer, sep, testbed = entry.partition('=')
        if not sep or not SITE_NAME.match(peer) or testbed not in TESTBEDS:
            raise PlanError(f'{where}: peer testbed {entry!r} must be site=testbed, testbed '
                            f'one of {", ".join(TESTBEDS)}')
    if site.swarm_area and site.swarm_area not in SWARM_AREAS:
        raise PlanError(f'{where}: swarm area must be one of {", ".join(SWARM_AREAS)} '
                        f'(got {site.swarm_area!r})')
    for entry in site.gains:
        name, sep, value = entry.partition('=')
        try:
            number = float(value)
        except ValueError:
            number = math.nan
        if not sep or name not in GAIN_NAMES or not math.isfinite(number):
            raise PlanError(f'{where}: gain {entry!r} must be NAME=NUMBER, NAME one of '
                            f'{", ".join(GAIN_NAMES)}')
    check_hardware(site)


def check_hardware(site: SiteConfig) -> None:
    """Raise PlanError naming the first hardware source of ``site`` that cannot be right."""
    where = f'site {site.name}'
    if site.radio:
        if site.testbed != 'microcar':
            raise PlanError(f'{where}: a radio is for the microcar testbed (testbed '
                            f'{site.testbed})')
        hardware.check_radio(site.radio)
    if site.player_hosts:
        if site.testbed != 'khepera3':
            raise PlanError(f'{where}: Player hosts are for the khepera3 testbed (testbed '
                            f'{site.testbed})')
        fleet = len(robot_ids(site.robots)) + (site.leader is not None)
        hardware.check_player_hosts(site.player_hosts, fleet)
    if site.cameras and site.testbed == 'virtual':
        raise PlanError(f'{where}: the virtual testbed has no tracker (cameras are for '
                        'tracked, microcar and khepera3)')
    if hardware.NO_CAMERA in site.cameras and len(site.cameras) > 1:
        raise PlanError(f'{where}: camera none (no tracker) goes alone')
    cameras = site.camera_sources
    if site.testbed == 'tracked' and site.real_cameras:
        raise PlanError(f"{where}: the tracked testbed shows fleet_sim's virtual robots to the "
                        'synthetic camera; a real camera sees real robots: use testbed '
                        'microcar or khepera3 with the camera')
    if site.testbed == 'tracked' and not cameras:
        raise PlanError(f'{where}: the tracked testbed needs its (synthetic) camera')
    for name, source in cameras:
        hardware.check_camera(name, source)
    if site.real_cameras and not site.tracker_arena:
        raise PlanError(f"{where}: a real camera needs the arena file of the floor's "
                        'reference tags (tracker arena, see docs/bringup.md)')
    if site.tracker_arena and not pathlib.Path(site.tracker_arena).is_file():
        raise PlanError(f'{where}: tracker arena {site.tracker_arena!r}: no such file')
    if (site.tracker_arena or site.calibration) and not cameras:
        raise PlanError(f'{where}: a tracker arena or calibration without a camera (no '
                        'tracker runs)')


def free_tcp_port(host: str = '127.0.0.1') -> int:
    """Return a TCP port nobody listens on now (the bridge server binds it a moment later)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind((host, 0))
        return int(probe.getsockname()[1])


def experiment_sites(experiment: str, domain_base: int, port: int,
                     server_host: str = '127.0.0.1', netns: Sequence[str] = (),
                     uc_testbed: str = 'virtual',
                     ucla_testbed: str | None = None,
                     hardware_sources: Mapping[str, Mapping[str, Any]] | None = None
                     ) -> list[SiteConfig]:
    """Return the sites of ``experiment`` ('1', '2', '3' or 'netem'), servers first.

    The presets' UCLA (client, followers 1-10, leader 0) on ``domain_base + 1`` and UC
    (server, followers 101-110) on ``domain_base + 2``, listening on ``server_host:port``.
    ``netns`` gives the namespaces of UCLA and UC for 'netem'; ``uc_testbed`` UC's testbed
    (``virtual`` or ``khepera3``); ``ucla_testbed`` UCLA's (default ``microcar`` for '3', else
    ``virtual``; or ``tracked``). ``hardware_sources``: per site name, its real sources
    (SiteConfig fields ``radio``, ``player_hosts``, ``cameras``, ``tracker_arena``,
    ``calibration``).
    """
    if uc_testbed not in ('virtual', 'khepera3'):
        raise PlanError(f'UC testbed {uc_testbed!r} is not virtual or khepera3')
    if ucla_testbed is None:
        ucla_testbed = 'microcar' if experiment == '3' else 'virtual'
    if ucla_testbed not in ('virtual', 'tracked', 'microcar'):
        raise PlanError(f'UCLA testbed {ucla_testbed!r} is not virtual, tracked or microcar')
    if experiment not in ('1', '2', '3', 'netem'):
        raise PlanError(f'experiment {experiment!r} is not one of 1, 2, 3, netem')
    if experiment == 'netem' and len(netns) != 2:
        raise PlanError('experiment netem needs two network namespaces (UCLA, UC)')
    for domain in (domain_base + 1, domain_base + 2):
        if not 0 <= domain <= 232:
            raise PlanError(f'ROS domain {domain} is outside 0..232 (domain base {domain_base})')
    sources = dict(hardware_sources or {})
    unknown = set(sources) - ({'ucla'} if experiment == '1' else {'ucla', 'uc'})
    if unknown:
        raise PlanError(f'hardware sources for sites {sorted(unknown)}, which experiment '
                        f'{experiment} does not run')
    for name, fields in sources.items():
        bad = set(fields) - set(HARDWARE_FIELDS)
        if bad:
            raise PlanError(f'site {name}: {sorted(bad)} are no hardware sources '
                            f'({", ".join(HARDWARE_FIELDS)})')
    ucla = dataclasses.replace(SITE_PRESETS['ucla'], domain=domain_base + 1,
                               testbed=ucla_testbed, **sources.get('ucla', {}))
    if experiment == '1':
        return [dataclasses.replace(ucla, role='none', peers=())]
    address = f'{server_host}:{port}'
    ucla_ns, uc_ns = (netns[0], netns[1]) if experiment == 'netem' else (None, None)
    uc = dataclasses.replace(SITE_PRESETS['uc'], domain=domain_base + 2, testbed=uc_testbed,
                             netns=uc_ns, listen=address, **sources.get('uc', {}))
    ucla = dataclasses.replace(ucla, netns=ucla_ns, peers=(f'uc@{address}',))
    real = {ucla.testbed, uc.testbed} & set(REAL_TESTBEDS)
    area = 'testbeds' if real else 'paper'
    uc = dataclasses.replace(uc, swarm_area=area)
    ucla = dataclasses.replace(ucla, swarm_area=area)
    if TRACKING_POINT_M[ucla.testbed] != TRACKING_POINT_M[uc.testbed] or \
            ucla.frame_map != uc.frame_map:
        uc = dataclasses.replace(uc, peer_testbeds=(f'ucla={ucla.testbed}',))
        ucla = dataclasses.replace(ucla, peer_testbeds=(f'uc={uc.testbed}',))
    # The server first, so the client's first dial finds it listening.
    return [uc, ucla]


ROUTER_CERT_NAME = 'router'
"""The common name of the router's certificate (made with the sites')."""


def router_sites(names: Sequence[str], domain_base: int, router: str,
                 robots: int = 10) -> list[SiteConfig]:
    """Return the sites of a run of ``names`` through one Zenoh router at ``router``.

    Site k (from 0) runs ``robots`` virtual followers ``100 k + 1 ..`` on ROS domain
    ``domain_base + 1 + k``, seed ``k + 1``; the first also runs the leader (robot 0). Each is
    a client of the router and lists every other site as a peer, so every site receives every
    other site's matrices. ``ucla,uc`` are the paper's two sites (followers 1-10 and 101-110).
    """
    if len(names) < 2:
        raise PlanError(f'--sites needs two sites or more (got {", ".join(names) or "none"})')
    if len(set(names)) != len(names):
        raise PlanError(f'--sites lists a site twice: {", ".join(names)}')
    if ROUTER_CERT_NAME in names:  # Its certificate is the router's.
        raise PlanError(f'--sites: {ROUTER_CERT_NAME!r} names the router, not a site')
    if not 1 <= robots <= 99:
        raise PlanError(f'robots per site must be 1..99 (got {robots})')
    last = domain_base + len(names)
    if domain_base + 1 < 0 or last > 232:
        raise PlanError(f'ROS domains {domain_base + 1}..{last} are not all inside 0..232 '
                        f'(domain base {domain_base})')
    return [SiteConfig(name, domain_base + 1 + k, 'client',
                       robots=f'{100 * k + 1}-{100 * k + robots}',
                       leader=0 if k == 0 else None, seed=k + 1, transport='zenoh',
                       router=router, peers=tuple(n for n in names if n != name),
                       swarm_area='paper')
            for k, name in enumerate(names)]
