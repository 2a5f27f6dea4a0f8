"""The sites of each experiment and the processes of a site: the one description of both.

Pure module (no rclpy). ``site_plan`` turns a ``SiteConfig`` into its steps: one process per
node in the namespace ``/<site>`` with its package's config YAML and the site's own values,
run as ``ros2 run <pkg> <exe>`` where a ``ros2`` CLI is on PATH and as the installed
``<prefix>/lib/<pkg>/<exe>`` otherwise. The experiment runner starts these steps, and so does
``site`` (``scripts/site.sh``), so a site brought up by hand and one the runner starts are the
same. ``SITE_PRESETS`` are the paper's two sites.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import dataclasses
from dataclasses import dataclass, field
import math
import pathlib
import re
import shlex
import socket
from typing import Any

from swarm_control.control import GAIN_NAMES
from swarm_experiments import hardware
from swarm_experiments.errors import PlanError
from swarm_experiments.installation import Installation
from swarm_experiments.supervisor import ProcessSpec
from swarm_msgs_py.frame_map import FrameMap
from testbed_drivers.bodies import Circle
from testbed_drivers.profiles import profile

EXPERIMENTS = ('1', '2', '3', 'netem', 'sweep')
ROLES = ('server', 'client', 'none')
TESTBEDS = ('virtual', 'tracked', 'microcar', 'khepera3')
DEFAULT_LISTEN = '127.0.0.1:47470'

# Stop order: the state sources first; after a pause (see SETTLE_AFTER_SOURCES_S) the rest,
# so the bridges publish link statistics that count every matrix; the recorder last, so the
# bag holds the last message of every other node.
STOP_ORDER = {'fleet_sim': 0, 'driver': 0, 'fake_microcar': 0, 'recorder': 2}
DEFAULT_STOP_ORDER = 1
# The recorder logs this once its bag is open; the other nodes start after it.
RECORDER_READY = 'bag open:'
# Longer than the bridge's stats_period_s (1 s): its last link_stats come after the last matrix.
SETTLE_AFTER_SOURCES_S = 1.5

# Each testbed's floor, arena [0, 0] to [width, height], m: UCLA's micro-car testbed and UC's
# Khepera III testbed as built; the tracked testbed's synthetic camera floor. Virtual sites
# (fleet_sim) have no floor of their own: they play the swarm area at scale 1 (its size).
ARENA_M = {'tracked': (3.0, 3.0), 'microcar': (1.5, 2.0), 'khepera3': (2.0, 2.0)}
REAL_TESTBEDS = ('microcar', 'khepera3')
# A robot testbed plays the swarm area inside its walls less this, m: the robots at the
# area's edge keep a body and the controller's wall margin off the walls (measured: with the
# area on the whole floor, micro-cars at its edge drove 0.14 m past UCLA's x walls).
ARENA_INSET_M = 0.1


@dataclass(frozen=True)
class SwarmArea:
    """The area of the swarm frame, [0, 0] to ``size_m``, that every site plays.

    Each site's arena maps onto it (``FrameMap.fit``: as large as fits, centred), so every
    site plays the whole area at its own scale. The leader circles its centre; the model's
    ``length_scale_m`` (swarm metres per model unit) is chosen with the path so the swarm
    fits the area with room between bodies; ``gains`` (``NAME=VALUE``, model units) are the
    model gains every site's controller plays it with (a site's own ``gains`` win).
    """

    size_m: tuple[float, float]
    leader_radius_m: float
    leader_speed_mps: float
    length_scale_m: float
    gains: tuple[str, ...] = ()

    @property
    def center(self) -> tuple[float, float]:
        """The area's centre (the leader circle's), swarm m."""
        return self.size_m[0] / 2.0, self.size_m[1] / 2.0


# 'paper': the paper's 3 x 3 m area and 1 m circle at 0.2 m/s, the model's own 0.05 m per
# unit (experiments with virtual and tracked sites only: their results stay the paper's).
# 'testbeds': the square UCLA's 1.5 m width holds (at scale 1 but for ARENA_INSET_M); the leader's
# circle, speed and the model scale chosen by closed-loop runs and live runs of experiment 3
# (/work/notes/arena12-results.md): 10 + 10 robots and the leader stay inside with room
# between the bodies. Its gains: the paper's Morse repulsion packs robots closer than their
# bodies (0.05-0.1 m centre to centre in closed loop), so robots stood at the safety
# filter's margins; three times the repulsion (Cr) keeps them 0.14-0.17 m apart, and
# stronger alignment (C0) and leader attraction (Cl) keep the swarm with the leader
# (closed loop and experiment 3, /work/notes/cars12-results.md).
SWARM_AREAS = {
    'paper': SwarmArea((3.0, 3.0), 1.0, 0.2, 0.05),
    'testbeds': SwarmArea((1.5, 1.5), 0.35, 0.1, 0.05, gains=('Cr=30.0', 'C0=0.05', 'Cl=0.02')),
}
# Start grids of real-driver testbeds in the swarm frame: 0.3 m apart, four to a row, centred
# on the area; micro-cars and Kheperas offset by half a step, so two sites never overlap in
# the model.
GRID_STEP_M = 0.3
GRID_SHIFT_STEPS = {'microcar': -0.25, 'khepera3': 0.25}
# Fake Player servers listen from this port up, 32 ports per ROS domain, so sites never share.
PLAYER_BASE_PORT = 20000
# How far ahead of its centre each testbed's robots steer their control point onto the
# command (swarm_msgs_py.kinematics.PointTracking; the drivers' tracking_point_m, the
# controllers' control_point_m), m; 0: the heading law. Chosen by live runs of experiment 3
# and 2 (bench/RESULTS.md): the Khepera III follows at about twice the speed with its point;
# micro-cars (no turning on the spot) and fleet_sim's fast-turning ideal robots move
# further apart in speed and come closer with one, so they keep the heading law.
TRACKING_POINT_M = {'virtual': 0.0, 'tracked': 0.0, 'microcar': 0.0, 'khepera3': 0.05}

# The safety filter's robot_type per testbed with robot bodies (the real drivers). The
# virtual and tracked testbeds (fleet_sim's robots, which it pushes apart itself) run without
# it: they reproduce the paper's idealised swarm, which the filter would hold back
# (bench/RESULTS.md).
SAFETY_BODIES = {'microcar': 'microcar', 'khepera3': 'khepera3'}
# Whether each testbed's drivers back a robot up to a command behind it. Micro-cars do: a car
# that may only brake and drive forward deadlocks against a neighbour ahead of it (the
# safety filter holds it, and a car turns only while moving); backing up frees it.
ALLOW_REVERSE = {'microcar': True, 'khepera3': True}
# The safety filter's margin (m) and barrier gain (1/s) per testbed: room for the states'
# age and the command path's delay on a loaded machine (the filter's defaults are 0.02 m, 5).
SAFETY_TUNING = {'microcar': ('margin_m:=0.04', 'gamma:=3.0'),
                 'khepera3': ('margin_m:=0.04', 'gamma:=3.0')}
DESIRED_COMMANDS = 'commands:=commands_desired'
# The controller behind a filter remembers what the filter sent (its control points move at
# that), not its own desired commands.
FILTERED_COMMANDS = 'filtered_commands:=commands'
# Each testbed's robot bodies for the run's clearances (analyze): the fakes' own footprints
# (testbed_drivers.profiles: fleet_sim's ideal robot, the micro-car's rectangle ahead of its
# rear axle, the Khepera III), and the tracked testbed's 80 mm circle (its robot_radius_m).
BODY_FOOTPRINTS = {'virtual': profile('ideal').footprint, 'tracked': Circle(radius_m=0.08),
                   'microcar': profile('microcar').footprint,
                   'khepera3': profile('khepera3').footprint}

_SITE_NAME = re.compile(r'^[a-z][a-z0-9_]*$')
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
        peers: Bridge peers: ``NAME@HOST:PORT`` to dial (client), ``NAME`` to accept (server).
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


@dataclass(frozen=True)
class Step:
    """One step of a site plan: a one-shot command (``once``) or a node to keep running."""

    kind: str
    name: str
    argv: tuple[str, ...]
    env: Mapping[str, str] = field(default_factory=dict)

    def process(self, netns: str | None = None) -> ProcessSpec:
        """Return the process to start, inside ``netns`` when given."""
        prefix = ('ip', 'netns', 'exec', netns) if netns else ()
        node = self.name.rsplit('/', 1)[-1]
        return ProcessSpec(self.name, prefix + self.argv, dict(self.env),
                           stop_order=STOP_ORDER.get(node, DEFAULT_STOP_ORDER))

    def line(self) -> str:
        """Return ``kind<TAB>name<TAB>command``, the command as a shell would run it."""
        env = ['env', *(f'{key}={value}' for key, value in self.env.items())] \
            if self.env else []
        return f'{self.kind}\t{self.name}\t{shlex.join([*env, *self.argv])}'


@dataclass(frozen=True)
class SitePlan:
    """What bringing up one site takes: folders and files to make, then the steps in order.

    Attributes:
        site: The site planned.
        run_dir: Its run folder: ``logs/`` (one log per process), ``bags/``, ``links/``.
        steps: One-shot commands and nodes, in start order.
        files: Files the steps read, with their content (the tracker's arena file).

    """

    site: SiteConfig
    run_dir: pathlib.Path
    steps: tuple[Step, ...]
    files: Mapping[pathlib.Path, str]

    @property
    def log_dir(self) -> pathlib.Path:
        """The folder of the processes' logs (``logs/ros``: the ROS log files)."""
        return self.run_dir / 'logs'

    def prepare(self) -> None:
        """Make the folders and write the files; raise PlanError if one cannot be written."""
        try:
            for folder in (self.log_dir / 'ros', self.run_dir / 'links', self.run_dir / 'bags'):
                folder.mkdir(parents=True, exist_ok=True)
            for path, text in self.files.items():
                path.write_text(text)
        except OSError as error:
            raise PlanError(f'site {self.site.name}: {error}') from None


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


def arena_of(testbed: str, area: SwarmArea) -> tuple[float, float]:
    """Return the floor of ``testbed`` playing ``area``: its own, or the area's (virtual)."""
    return ARENA_M.get(testbed, area.size_m)


def area_map(testbed: str, area: SwarmArea) -> FrameMap:
    """Return the map of ``testbed``'s arena onto ``area`` (as large as fits, centred).

    A robot testbed's arena less ``ARENA_INSET_M`` on every side holds the whole area.
    """
    width, height = arena_of(testbed, area)
    inset = ARENA_INSET_M if testbed in REAL_TESTBEDS else 0.0
    return FrameMap.fit((inset, inset), (width - inset, height - inset), (0.0, 0.0),
                        area.size_m)


def start_poses(ids: Sequence[int], testbed: str,
                area: SwarmArea) -> list[tuple[float, float, float]]:
    """Start poses of a real-driver testbed in its arena, heading +x.

    A grid four to a row, ``GRID_STEP_M`` apart in the swarm frame, centred on the area and
    shifted by ``GRID_SHIFT_STEPS`` of a step, mapped into the arena.
    """
    rows = (len(ids) + 3) // 4
    columns = min(len(ids), 4)
    shift = GRID_SHIFT_STEPS.get(testbed, 0.0) * GRID_STEP_M
    x0 = area.center[0] - GRID_STEP_M * (columns - 1) / 2.0 + shift
    y0 = area.center[1] - GRID_STEP_M * (rows - 1) / 2.0 + shift
    swarm = [(x0 + GRID_STEP_M * (k % 4), y0 + GRID_STEP_M * (k // 4)) for k in range(len(ids))]
    back = area_map(testbed, area).inverse()
    return [(float(x), float(y), 0.0) for x, y in back.positions(swarm).reshape(-1, 2)]


def check_site(site: SiteConfig) -> None:
    """Raise PlanError naming the first setting of ``site`` that cannot be planned."""
    if not _SITE_NAME.match(site.name):
        raise PlanError(f'bad site name {site.name!r}: lower case letters, digits and _')
    where = f'site {site.name}'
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
    host, _, port = site.listen.rpartition(':')
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise PlanError(f'{where}: listen must be HOST:PORT (got {site.listen!r})')
    for entry in site.peer_testbeds:
        peer, sep, testbed = entry.partition('=')
        if not sep or not _SITE_NAME.match(peer) or testbed not in TESTBEDS:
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


def site_plan(site: SiteConfig, run_dir: pathlib.Path, certs: pathlib.Path | None = None,
              installation: Installation | None = None) -> SitePlan:
    """Plan ``site``: its logs, bag and link logs under ``run_dir``, TLS files in ``certs``.

    Args:
        site: The site.
        run_dir: ``logs/``, ``bags/<site>``, ``links/`` go here (an absolute path).
        certs: TLS certificates (default ``<run_dir>/certs``); when it holds no ``ca.pem``,
            the plan first runs ``make_certs`` for ucla, uc, the site and its peers.
        installation: Where the executables are (default: from this process's environment).

    Raises:
        PlanError: A setting of ``site`` is invalid or a package is not installed.

    """
    check_site(site)
    return _SiteBuilder(site, run_dir, certs or run_dir / 'certs',
                        installation or Installation.from_env()).build()


class _SiteBuilder:
    """The steps of one site, in start order (site_plan's work)."""

    def __init__(self, site: SiteConfig, run_dir: pathlib.Path, certs: pathlib.Path,
                 installation: Installation) -> None:
        self.site = site
        self.run_dir = run_dir
        self.certs = certs
        self.installation = installation
        self.steps: list[Step] = []
        self.files: dict[pathlib.Path, str] = {}
        self.followers = robot_ids(site.robots)
        self.fleet = self.followers if site.leader is None else [site.leader, *self.followers]
        self.leader_param = f'leader_id:={-1 if site.leader is None else site.leader}'
        width, height = site.arena
        self.arena_params = ('arena_min:=[0.0, 0.0]', f'arena_max:=[{width!r}, {height!r}]')

    def node(self, name: str, package: str, executable: str, config: str,
             *params: str, remaps: Sequence[str] = ()) -> None:
        """Add a ROS node in ``/<site>``: its config YAML, ``name:=value`` params, remaps."""
        argv = [*self.installation.command(package, executable),
                '--ros-args', '-r', f'__ns:=/{self.site.name}']
        for remap in remaps:
            argv += ['-r', remap]
        params_file = self.installation.params_file(package, config)
        if params_file is not None:
            argv += ['--params-file', str(params_file)]
        for param in params:
            argv += ['-p', param]
        env = {'ROS_DOMAIN_ID': str(self.site.domain),
               'ROS_LOG_DIR': str(self.run_dir / 'logs' / 'ros')}
        self.steps.append(Step('node', f'{self.site.name}/{name}', tuple(argv), env))

    def plain(self, kind: str, name: str, package: str, executable: str, *args: str,
              ros: bool = False) -> None:
        """Add a program that is not a ROS node (fake hardware, certificates).

        ``ros``: it publishes on the site's ROS domain (the fakes' contact reports).
        """
        argv = (*self.installation.command(package, executable), *args)
        env = ({'ROS_DOMAIN_ID': str(self.site.domain),
                'ROS_LOG_DIR': str(self.run_dir / 'logs' / 'ros')} if ros else {})
        self.steps.append(Step(kind, f'{self.site.name}/{name}', argv, env))

    def build(self) -> SitePlan:
        site = self.site
        if site.record:
            # First: the runner starts the others once its bag is open.
            self.node('recorder', 'swarm_experiments', 'recorder', 'recorder',
                      f'bag_path:={self.run_dir / "bags" / site.name}')
        {'virtual': self.virtual, 'tracked': self.tracked, 'microcar': self.microcar,
         'khepera3': self.khepera3}[site.testbed]()
        control_point = TRACKING_POINT_M[site.testbed]
        remaps: tuple[str, ...] = ()
        controller_remaps: tuple[str, ...] = ()
        filtered: tuple[str, ...] = ()
        if site.testbed in SAFETY_BODIES:
            # Robot bodies: every command passes the safety filter. The controller and the
            # leader publish what they want on commands_desired, the filter the commands
            # the robots get.
            remaps = (DESIRED_COMMANDS,)
            controller_remaps = (DESIRED_COMMANDS, FILTERED_COMMANDS)
            filtered = ('filtered_commands:=true',)
            self.node('safety_filter', 'swarm_control', 'safety_filter', 'safety_filter',
                      f'site:={site.name}', f'robot_type:={SAFETY_BODIES[site.testbed]}',
                      f'control_point_m:={control_point}',
                      f'allow_reverse:={str(ALLOW_REVERSE[site.testbed]).lower()}',
                      *SAFETY_TUNING[site.testbed], *self.arena_params)
        points = (f"site_control_points:=[{', '.join(site.control_points)}]",
                  ) if site.control_points else ()
        # Quoted: rcl's YAML reader takes a bare 'uc=1.0,0.0,...' for four values.
        maps = (f"site_frame_maps:=[{', '.join(repr(m) for m in site.frame_maps)}]",
                ) if site.frame_maps else ()
        area = site.area
        scale = () if area == SWARM_AREAS['paper'] else (
            f'length_scale_m:={area.length_scale_m!r}',)
        chosen = dict(entry.partition('=')[::2] for entry in (*area.gains, *site.gains))
        gains = tuple(f'{name}:={float(value)!r}' for name, value in chosen.items())
        self.node('controller', 'swarm_control', 'controller', 'controller',
                  f'site:={site.name}', *self.arena_params, f'control_point_m:={control_point}',
                  *points, *maps, *scale, *gains, *filtered, remaps=controller_remaps)
        if site.leader is not None:
            self.node('leader', 'swarm_control', 'leader', 'leader', f'site:={site.name}',
                      f'leader_id:={site.leader}', *self.leader_path(), remaps=remaps)
        if site.role != 'none':
            self.bridge()
        return SitePlan(site, self.run_dir, tuple(self.steps), dict(self.files))

    def leader_path(self) -> tuple[str, ...]:
        """Return the leader's circle round the swarm area's centre, in this site's arena."""
        area = self.site.area
        if area == SWARM_AREAS['paper']:
            return ()  # leader.yaml's circle is the paper's
        back = self.site.frame_map.inverse()
        cx, cy = (float(v) for v in back.positions(area.center))
        return ('path:=circle', f'center:=[{_decimal(cx)}, {_decimal(cy)}]',
                f'radius_m:={_decimal(area.leader_radius_m * back.scale)}',
                f'speed_mps:={_decimal(area.leader_speed_mps * back.scale)}')

    def fleet_sim(self, *params: str) -> None:
        seed = () if self.site.seed is None else (f'seed:={self.site.seed}',)
        self.node('fleet_sim', 'testbed_drivers', 'fleet_sim', 'fleet_sim',
                  f'site:={self.site.name}', f'robot_ids:={self.fleet}', self.leader_param,
                  *self.arena_params, *seed,
                  f'tracking_point_m:={TRACKING_POINT_M[self.site.testbed]}', *params)

    def virtual(self) -> None:
        self.fleet_sim()

    def tracked(self) -> None:
        # The real tracker code path: fleet_sim's true poses rendered by the tracker's
        # synthetic overhead camera (AprilTags on a 3 x 3 m floor), detected, calibrated and
        # filtered into the site's states.
        self.fleet_sim('publish_topic_mode:=ground_truth', 'robot_radius_m:=0.08',
                       'min_separation_m:=0.25')
        self.tracker()

    def tracker(self) -> None:
        # The site's cameras (the synthetic one renders ground_truth), its arena: the floor's
        # reference tags and the robots' tags.
        site = self.site
        params = [f'site:={site.name}', self.leader_param,
                  f'arena_file:={site.tracker_arena or self.arena_file()}']
        if site.calibration:
            params.append(f'calibration_file:={site.calibration}')
        cameras = site.camera_sources
        params.append(f"cameras:=[{', '.join(name for name, _ in cameras)}]")
        for name, source in cameras:
            if source == hardware.SYNTHETIC:
                params += [f'camera.{name}.source:=synthetic', f'camera.{name}.fps:=15.0',
                           f'camera.{name}.width:=900', f'camera.{name}.height:=900']
            else:
                # Quoted: a device index would otherwise be read as an integer.
                params.append(f"camera.{name}.source:='{source}'")
        self.node('tracker', 'overhead_tracker', 'tracker', 'tracker', *params)

    def arena_file(self) -> pathlib.Path:
        """Write (at prepare) the synthetic camera's arena: 3 x 3 m, the fleet's tags."""
        arena_file = self.run_dir / 'logs' / f'{self.site.name}-arena.yaml'
        corners = ('500, x: 0.1, y: 0.1', '501, x: 2.9, y: 0.1', '502, x: 2.9, y: 2.9',
                   '503, x: 0.1, y: 2.9')
        self.files[arena_file] = '\n'.join([
            f'# Written by swarm_experiments (testbed {self.site.testbed}): the 3 x 3 m arena, '
            '0.1 m robot '
            'tags.',
            'arena: {size_m: [3.0, 3.0], dictionary: apriltag_36h11}',
            'reference_tags:',
            *(f'  - {{id: {corner}, theta: 0.0, size_m: 0.15}}' for corner in corners),
            'robot_defaults: {tag_size_m: 0.1, heading_offset_rad: 0.0, tag_offset_m: '
            '[0.0, 0.0]}',
            'robots:',
            *(f'  - {{id: {robot}}}' for robot in self.fleet),
            'track_unlisted_tags: false', ''])
        return arena_file

    def states_source(self) -> tuple[str, ...]:
        """Return the driver's states parameters; add the tracker when the site has cameras.

        No camera: the driver publishes the robots' own reports as states, and relays no
        fixes: relaying fake micro-cars' own reports back to them (``relay_feedback``) left
        experiment 3's leader at 0.025 m/s of its 0.1 in two runs (0.100 without; the fakes
        only count fixes, so the radio's share is the suspect). The synthetic camera: the
        driver publishes
        the reports as ground_truth, the tracker renders them, and the driver relays the
        tracker's states (the lab's loop against the fakes). A real camera: the tracker's
        states, relayed.
        """
        cameras = self.site.camera_sources
        if not cameras:
            return ('feedback_states:=true', 'gps_relay:=false')
        self.tracker()
        if self.site.real_cameras:
            return ('feedback_states:=false', 'gps_relay:=true')
        return ('feedback_states:=true', 'feedback_topic:=ground_truth', 'gps_relay:=true')

    @property
    def contact_args(self) -> tuple[str, ...]:
        """The fakes' options to watch their robots' bodies and publish their contacts.

        Walls: the site's own arena.
        """
        width, height = self.site.arena
        return ('--contacts-site', self.site.name, '--arena-min', '0,0',
                '--arena-max', f'{width!r},{height!r}')

    def microcar(self) -> None:
        # The real micro-car driver code path: radio frames to the cars (fake micro-cars on
        # a pty unless a real radio is given); states from the tracker (see states_source).
        radio = self.site.radio
        if not radio:
            radio = str(self.run_dir / 'logs' / f'{self.site.name}-radio')
            poses = start_poses(self.fleet, 'microcar', self.site.area)
            self.plain('node', 'fake_microcar', 'testbed_drivers', 'fake_microcar',
                       '--robots', ','.join(map(str, self.fleet)), '--link', radio,
                       '--poses', ';'.join(f'{x:.3f},{y:.3f},0' for x, y, _ in poses),
                       *self.contact_args, ros=True)
        self.node('driver', 'testbed_drivers', 'driver', 'driver_microcar',
                  f'site:={self.site.name}', 'driver:=microcar', f'robot_ids:={self.fleet}',
                  f'port:={radio}', *self.states_source(),
                  f'allow_reverse:={str(ALLOW_REVERSE["microcar"]).lower()}',
                  self.leader_param)

    def khepera3(self) -> None:
        # The real Khepera III driver code path: Player (TCP) to each robot's Player server
        # (one fake per robot on 127.0.0.1 unless real hosts are given).
        base_port = PLAYER_BASE_PORT + 32 * self.site.domain
        poses = start_poses(self.fleet, 'khepera3', self.site.area)
        addresses = self.site.player_hosts or tuple(
            f'127.0.0.1:{base_port + k}' for k in range(len(self.fleet)))
        hosts = ', '.join(f"'{host}'" for host in addresses)
        # Each robot's odometry is set on connecting to where it was placed (all floats:
        # rclpy refuses a list mixing 0 and 0.0).
        initial = ', '.join(f'{x:.3f}, {y:.3f}, {theta:.3f}' for x, y, theta in poses)
        if not self.site.player_hosts:
            self.plain('node', 'fake_player', 'testbed_drivers', 'fake_player',
                       '--robots', ','.join(map(str, self.fleet)), '--base-port',
                       str(base_port),
                       '--poses', ';'.join(f'{x:.3f},{y:.3f},0' for x, y, _ in poses),
                       *self.contact_args, ros=True)
        self.node('driver', 'testbed_drivers', 'driver', 'driver_khepera3',
                  f'site:={self.site.name}', 'driver:=khepera3', f'robot_ids:={self.fleet}',
                  f'hosts:=[{hosts}]', f'initial_poses:=[{initial}]', *self.states_source(),
                  f'tracking_point_m:={TRACKING_POINT_M["khepera3"]}',
                  f'allow_reverse:={str(ALLOW_REVERSE["khepera3"]).lower()}',
                  self.leader_param)

    def bridge(self) -> None:
        site, certs = self.site, self.certs
        if not (certs / 'ca.pem').is_file():
            # One CA for this site and its peers; sites on other hosts need these same files.
            names = ['ucla', 'uc', site.name, *(peer.split('@', 1)[0] for peer in site.peers)]
            self.plain('once', 'make_certs', 'swarm_bridge', 'make_certs', '--out', str(certs),
                       *dict.fromkeys(names))
        # Peers quoted: rcl's YAML reader refuses a bare name@host:port inside [...].
        peers = ', '.join(f"'{peer}'" for peer in site.peers)
        params = [f'site:={site.name}', f'role:={site.role}',
                  f'log_dir:={self.run_dir / "links"}', f'tls.ca:={certs / "ca.pem"}',
                  f'tls.cert:={certs / f"{site.name}.pem"}',
                  f'tls.key:={certs / f"{site.name}.key"}', f'peers:=[{peers}]']
        if site.role == 'server':
            host, _, port = site.listen.rpartition(':')
            params += [f'listen_host:={host}', f'listen_port:={port}']
        # The role's defaults (heartbeats, queues, backoff) from bridge_<role>.yaml; the
        # site's own values given here override them.
        self.node('bridge', 'swarm_bridge', 'bridge', f'bridge_{site.role}', *params)


def _decimal(value: float) -> str:
    """Return ``value`` to the micrometre as a ROS double (always with a point)."""
    return repr(round(float(value), 6))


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
