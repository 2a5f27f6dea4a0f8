"""The processes of a site: the one description both the runner and ``site`` start.

Pure module (no rclpy). ``site_plan`` turns a ``SiteConfig`` (``sites``) into its steps: one
process per node in the namespace ``/<site>`` with its package's config YAML and the site's
own values, run as ``ros2 run <pkg> <exe>`` where a ``ros2`` CLI is on PATH and as the
installed ``<prefix>/lib/<pkg>/<exe>`` otherwise. The experiment runner starts these steps,
and so does ``site`` (``scripts/site.sh``), so a site brought up by hand and one the runner
starts are the same.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
import pathlib
import shlex

from swarm_experiments import hardware
from swarm_experiments.errors import PlanError
from swarm_experiments.installation import Installation
from swarm_experiments.sites import check_site, robot_ids, ROUTER_CERT_NAME, SiteConfig
from swarm_experiments.supervisor import ProcessSpec
from swarm_experiments.testbeds import (ALLOW_REVERSE, SAFETY_BODIES, SAFETY_TUNING,
                                        start_poses, SWARM_AREAS, TRACKING_POINT_M)

# Stop order: the state sources first; after a pause (see SETTLE_AFTER_SOURCES_S) the rest,
# so the bridges publish link statistics that count every matrix; the recorder last, so the
# bag holds the last message of every other node.
STOP_ORDER = {'fleet_sim': 0, 'driver': 0, 'fake_microcar': 0, 'recorder': 2, 'router': 2}
DEFAULT_STOP_ORDER = 1
# The recorder logs this once its bag is open; the other nodes start after it.
RECORDER_READY = 'bag open:'
# The Zenoh router prints this once it listens; the sites' bridges start after it.
ROUTER_READY = 'listening on'
# Longer than the bridge's stats_period_s (1 s): its last link_stats come after the last matrix.
SETTLE_AFTER_SOURCES_S = 1.5
# Fake Player servers listen from this port up, 32 ports per ROS domain, so sites never share.
PLAYER_BASE_PORT = 20000
DESIRED_COMMANDS = 'commands:=commands_desired'
# The controller behind a filter remembers what the filter sent (its control points move at
# that), not its own desired commands.
FILTERED_COMMANDS = 'filtered_commands:=commands'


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
                      f'bag_path:={self.run_dir / "bags" / site.name}', *self.peer_sites)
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
                  *points, *maps, *scale, *gains, *filtered, *self.peer_sites,
                  remaps=controller_remaps)
        if site.leader is not None:
            self.node('leader', 'swarm_control', 'leader', 'leader', f'site:={site.name}',
                      f'leader_id:={site.leader}', *self.leader_path(), remaps=remaps)
        if site.role != 'none':
            self.bridge()
        return SitePlan(site, self.run_dir, tuple(self.steps), dict(self.files))

    @property
    def peer_sites(self) -> tuple[str, ...]:
        """The peer sites, for the nodes that read each one's ``remote/<peer>/states``."""
        names = self.site.peer_names
        return (f"peer_sites:=[{', '.join(names)}]",) if names else ()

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
        zenoh = site.transport == 'zenoh'
        if not (certs / 'ca.pem').is_file():
            # One CA for this site and its peers; sites on other hosts need these same files.
            # Through a router: every site of the run and the router, in the same order at
            # every site (the certificates are made once).
            names = ['ucla', 'uc', *sorted({site.name, *site.peer_names}), ROUTER_CERT_NAME] \
                if zenoh \
                else ['ucla', 'uc', site.name, *site.peer_names]
            self.plain('once', 'make_certs', 'swarm_bridge', 'make_certs', '--out', str(certs),
                       *dict.fromkeys(names))
        # Peers quoted: rcl's YAML reader refuses a bare name@host:port inside [...].
        peers = ', '.join(f"'{peer}'" for peer in site.peers)
        params = [f'site:={site.name}', f'log_dir:={self.run_dir / "links"}',
                  f'tls.ca:={certs / "ca.pem"}', f'tls.cert:={certs / f"{site.name}.pem"}',
                  f'tls.key:={certs / f"{site.name}.key"}', f'peers:=[{peers}]']
        if zenoh:
            params += ['transport:=zenoh', 'zenoh.mode:=client',
                       f"zenoh.connect:=['{site.router}']"]
            self.node('bridge', 'swarm_bridge', 'bridge', 'bridge_zenoh', *params)
            return
        params.insert(1, f'role:={site.role}')
        if site.role == 'server':
            host, _, port = site.listen.rpartition(':')
            params += [f'listen_host:={host}', f'listen_port:={port}']
        # The role's defaults (heartbeats, queues, backoff) from bridge_<role>.yaml; the
        # site's own values given here override them.
        self.node('bridge', 'swarm_bridge', 'bridge', f'bridge_{site.role}', *params)


def router_step(sites: Sequence[SiteConfig], run_dir: pathlib.Path,
                certs: pathlib.Path | None = None,
                installation: Installation | None = None) -> Step:
    """Return the Zenoh router of ``sites`` (transport zenoh, all through one endpoint).

    It listens on the sites' ``router`` endpoint with the certificates in ``certs`` (default
    ``<run_dir>/certs``; ``router.pem``, made by the sites' ``make_certs`` step) and lets each
    site, and each of their peers, publish only under its own keys (access control). Its
    ``ROS_LOG_DIR`` is the run's, as the nodes' (it marks the run's processes).

    Raises:
        PlanError: The sites are not all on transport zenoh through the same router.

    """
    endpoints = {site.router for site in sites}
    if not sites or any(site.transport != 'zenoh' for site in sites) or len(endpoints) != 1:
        raise PlanError('a router serves sites on transport zenoh through one endpoint (got '
                        f'{", ".join(f"{s.name}: {s.transport} {s.router}" for s in sites)})')
    names = dict.fromkeys(name for site in sites for name in (site.name, *site.peer_names))
    certs = certs or run_dir / 'certs'
    installation = installation or Installation.from_env()
    argv = (*installation.command('swarm_bridge', 'router'), '--listen', endpoints.pop(),
            '--ca', str(certs / 'ca.pem'), '--cert', str(certs / f'{ROUTER_CERT_NAME}.pem'),
            '--key', str(certs / f'{ROUTER_CERT_NAME}.key'), '--sites', *names)
    return Step('node', 'router', argv, {'ROS_LOG_DIR': str(run_dir / 'logs' / 'ros')})


def _decimal(value: float) -> str:
    """Return ``value`` to the micrometre as a ROS double (always with a point)."""
    return repr(round(float(value), 6))
