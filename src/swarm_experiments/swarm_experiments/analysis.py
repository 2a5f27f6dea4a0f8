"""A recorded run read back: the swarm over time, the link delays, the summary.

(About 420 lines: a run folder's readers and its summary, which reads every one of them; the
swarm over time is in ``frames``.)

Pure module (no rclpy). Inputs are what a run folder holds, whatever made it (this runner or
real robots recorded with ``ros2 bag record``):

* ``bags/<site>/``: a rosbag2 bag per site with ``/<site>/states``,
  ``/<site>/remote/<peer>/states`` (one per peer; ``/<site>/remote/states``, every peer's, in
  older bags), ``/<site>/leader/path`` and ``/<site>/bridge/link_stats``;
* ``links/link_<site>_from_<peer>.csv``: the bridge's delay log of every received matrix.

The swarm is seen from one site (the leader's by default): its own ``states`` plus the
peers' states its bridge delivered, on that site's clock (receive time of the bag). That is
the swarm its controller steps, and it needs no clock shared between hosts. With the sites'
frame maps (run.json's ``arenas``) every site's states are taken into the swarm frame, as the
controllers model them; a site without one is taken as it is (identity).
"""

from __future__ import annotations

from collections import Counter
import dataclasses
from dataclasses import dataclass, field
import pathlib
import re
from typing import Any

import numpy as np
import numpy.typing as npt
from swarm_control.metrics import closest_pair_distance
from swarm_experiments.bag import is_bag_dir, read_messages, topic_counts
from swarm_experiments.errors import AnalysisError, BagError
from swarm_experiments.frames import (closest_within_sites, finite_or_none, FloatArray,
                                      merge_frame, swarm_metrics, SwarmFrame)
from swarm_experiments.sites import SITE_NAME
from swarm_msgs_py.errors import LinkLogError
from swarm_msgs_py.frame_map import FrameMap
from swarm_msgs_py.link_log import parse_link_log_name, read_link_log
from swarm_msgs_py.state_matrix import from_msg, MalformedStateMatrix, NO_LEADER, SiteStates
from testbed_drivers.bodies import Body, clearance, Footprint, wall_clearance


@dataclass(frozen=True)
class LinkLog:
    """One direction of one link: every matrix ``site`` received from ``peer``.

    Attributes:
        site: The receiving site.
        peer: The sending site.
        seq: Sender's sequence numbers, shape (M,).
        recv_ns: Local receive times, ns.
        delay_s: One-way transfer delay (clock-offset corrected), s.

    """

    site: str
    peer: str
    seq: npt.NDArray[np.int64]
    recv_ns: npt.NDArray[np.int64]
    delay_s: FloatArray

    @property
    def direction(self) -> str:
        """``peer->site``."""
        return f'{self.peer}->{self.site}'

    @property
    def lost(self) -> int:
        """Sequence numbers never received between the first and the last received."""
        if self.seq.size == 0:
            return 0
        unique = np.unique(self.seq)
        return int(unique[-1] - unique[0] + 1 - unique.size)

    @property
    def duplicates(self) -> int:
        """Matrices received more than once."""
        return int(self.seq.size - np.unique(self.seq).size)


def load_link_log(path: pathlib.Path) -> LinkLog:
    """Read ``link_<site>_from_<peer>.csv`` as arrays; raise AnalysisError naming a bad row."""
    try:
        site, peer = parse_link_log_name(path)
        records = read_link_log(path)
    except LinkLogError as error:
        raise AnalysisError(str(error)) from None
    return LinkLog(site, peer, np.array([r.seq for r in records], dtype=np.int64),
                   np.array([r.recv_ns for r in records], dtype=np.int64),
                   np.array([r.delay_s for r in records], dtype=np.float64))


def delay_statistics(delay_s: FloatArray) -> dict[str, float | None]:
    """Mean, p50, p95 and max of delays in s (None each when there are none)."""
    if delay_s.size == 0:
        return {'mean_s': None, 'p50_s': None, 'p95_s': None, 'max_s': None}
    return {'mean_s': float(np.mean(delay_s)), 'p50_s': float(np.percentile(delay_s, 50)),
            'p95_s': float(np.percentile(delay_s, 95)), 'max_s': float(np.max(delay_s))}


@dataclass
class SiteRecord:
    """What one site's bag holds, as arrays.

    Attributes:
        site: The site (``bag_site``: the bag's directory name, as a rule).
        states: ``(log time ns, SiteStates)`` of its own ``states``.
        remote: ``(log time ns, SiteStates)`` of ``remote/<peer>/states`` (every peer's; of
            ``remote/states`` in a bag without them, as recorded before one topic per peer).
        leader_path: The leader's planned path, (K, 2) m, or None if not recorded.
        link_stats: The last ``bridge/link_stats`` per peer, as dicts of the message fields.
        rejected: Messages that failed validation, with the reason (never silently dropped).
        contacts: The last ``fleet_sim/contacts`` diagnostic's values (counts, clearances),
            or None when the bag holds none.
        commands: ``(log time ns, stamp ns)`` of the controller's commands to the followers
            (``commands_desired`` where a safety filter runs, else ``commands``; the
            leader node's, which hold the leader alone, left out).

    """

    site: str
    states: list[tuple[int, SiteStates]] = field(default_factory=list)
    remote: list[tuple[int, SiteStates]] = field(default_factory=list)
    leader_path: FloatArray | None = None
    link_stats: dict[str, dict[str, Any]] = field(default_factory=dict)
    rejected: list[str] = field(default_factory=list)
    contacts: dict[str, str] | None = None
    commands: list[tuple[int, int]] = field(default_factory=list)

    @property
    def has_leader(self) -> bool:
        """Whether this site's own matrices name a leader."""
        return any(s.leader_id != NO_LEADER for _, s in self.states)


# A site's topic of one peer's matrices, relative to /<site>/ (the bridge's remote/<peer>/states).
PEER_STATES = re.compile(rf'remote/{SITE_NAME.pattern.strip("^$")}/states')
LINK_STATS_FIELDS = ('connected', 'sent', 'received', 'lost', 'duplicates', 'reordered',
                     'dropped_overflow', 'connects', 'delay_mean', 'delay_p50', 'delay_p95',
                     'delay_max', 'rtt', 'clock_offset')


def _stat_value(name: str, value: Any) -> bool | int | float | None:
    if name == 'connected':
        return bool(value)
    if name.startswith(('delay', 'rtt', 'clock')):
        return finite_or_none(float(value))
    return int(value)


def bag_site(path: pathlib.Path) -> str:
    """Return the site whose topics the bag ``path`` holds (raise AnalysisError if unclear).

    That is the bag folder's name (``ros2 bag record -o bags/<site>``, or this runner's bags),
    unless no topic is under ``/<name>/``: a folder ``ros2 bag record`` named itself
    (``rosbag2_<date>``) is read as the one site whose ``/<site>/states`` it holds.
    """
    try:
        topics = sorted(topic_counts(path))
    except BagError as error:
        raise AnalysisError(str(error)) from None
    if not topics or any(t.startswith(f'/{path.name}/') for t in topics):
        return path.name
    sites = sorted({t.split('/')[1] for t in topics
                    if t.count('/') == 2 and t.endswith('/states')})
    if len(sites) == 1:
        return sites[0]
    found = (f'/<site>/states topics of several sites ({", ".join(sites)})' if sites
             else 'no /<site>/states topic')
    raise AnalysisError(f'{path}: not a site bag: no topic under /{path.name}/ and {found} '
                        f'(it holds {", ".join(topics)}); name the bag folder after its site')


def read_site_bag(path: pathlib.Path, site: str | None = None) -> SiteRecord:
    """Read one site's bag (topics under ``/<site>/``); raise AnalysisError if unreadable.

    ``site`` defaults to ``bag_site(path)``.
    """
    site = site or bag_site(path)
    record = SiteRecord(site)
    prefix = f'/{site}/'
    topics = {prefix + t: t for t in
              ('states', 'leader/path', 'bridge/link_stats', 'fleet_sim/contacts', 'commands',
               'commands_desired')}
    try:
        per_peer = [t for t, (_, count) in topic_counts(path).items() if count
                    and t.startswith(prefix) and PEER_STATES.fullmatch(t[len(prefix):])]
    except BagError as error:
        raise AnalysisError(str(error)) from None
    # One topic per peer site; a bag of before them has every peer on remote/states.
    topics.update(dict.fromkeys(per_peer or [prefix + 'remote/states'], 'remote/states'))
    by_topic: dict[str, list[tuple[int, int, tuple[int, ...]]]] = {
        'commands': [], 'commands_desired': []}
    try:
        for message in read_messages(path, topics):
            kind = topics[message.topic]
            if kind in ('states', 'remote/states'):
                try:
                    states = from_msg(message.msg)
                except MalformedStateMatrix as error:
                    record.rejected.append(f'{message.topic} at {message.log_time_ns}: {error}')
                    continue
                target = record.states if kind == 'states' else record.remote
                target.append((message.log_time_ns, states))
            elif kind == 'leader/path':
                poses = message.msg.poses
                record.leader_path = np.array(
                    [[p.pose.position.x, p.pose.position.y] for p in poses],
                    dtype=np.float64).reshape(-1, 2)
            elif kind in by_topic:
                stamp = message.msg.header.stamp
                by_topic[kind].append((message.log_time_ns,
                                       stamp.sec * 1_000_000_000 + stamp.nanosec,
                                       tuple(command.id for command in message.msg.commands)))
            elif kind == 'fleet_sim/contacts':
                record.contacts = {value.key: value.value
                                   for status in message.msg.status for value in status.values}
            else:
                stats = message.msg
                record.link_stats[stats.peer] = {
                    name: _stat_value(name, getattr(stats, name)) for name in LINK_STATS_FIELDS}
    except BagError as error:
        raise AnalysisError(str(error)) from None
    leaders = {states.leader_id for _, states in record.states}
    record.commands = [(log_ns, stamp_ns) for log_ns, stamp_ns, ids in
                       by_topic['commands_desired'] or by_topic['commands']
                       if ids and not (len(ids) == 1 and ids[0] in leaders)]
    return record


STALE_AFTER_S = 1.0
"""A site's matrix held longer than this (by log time) leaves the frames, s: twice the
controller's ``stale_timeout_s``, which counts from the matrix's stamp."""


def in_swarm_frame(states: SiteStates, frame_map: FrameMap | None) -> SiteStates:
    """Return ``states`` (its site's arena frame) in the swarm frame through ``frame_map``."""
    if frame_map is None or frame_map.is_identity:
        return states
    return dataclasses.replace(
        states, positions=frame_map.positions(states.positions),
        velocities=frame_map.velocities(states.velocities),
        theta=frame_map.headings(states.theta))


def swarm_timeline(view: SiteRecord, period_s: float = 0.1,
                   stale_after_s: float = STALE_AFTER_S,
                   frame_maps: dict[str, FrameMap] | None = None) -> list[SwarmFrame]:
    """Frames every ``period_s`` of the swarm as ``view``'s site saw it.

    At each instant each site contributes its latest matrix (own ``states`` or the newest
    ``remote/states`` from that peer) unless that matrix is older than ``stale_after_s``: a
    peer whose link is down leaves the frames instead of standing frozen in them, as it
    leaves the controller's model. A frame starts once the viewing site has published.
    ``frame_maps`` takes each site's states into the swarm frame (a site not listed: as it
    is).
    """
    maps = frame_maps or {}
    streams: dict[str, list[tuple[int, SiteStates]]] = {
        view.site: [(log_ns, in_swarm_frame(states, maps.get(view.site)))
                    for log_ns, states in view.states]}
    for log_ns, states in view.remote:
        streams.setdefault(states.site, []).append(
            (log_ns, in_swarm_frame(states, maps.get(states.site))))
    if not view.states:
        return []
    start_ns = view.states[0][0]
    end_ns = max(stream[-1][0] for stream in streams.values())
    order = [view.site] + sorted(s for s in streams if s != view.site)
    cursors = dict.fromkeys(order, 0)
    latest: dict[str, tuple[int, SiteStates]] = {}
    frames = []
    step_ns = int(period_s * 1e9)
    stale_ns = int(stale_after_s * 1e9)
    for now_ns in range(start_ns, end_ns + 1, step_ns):
        for site in order:
            stream = streams[site]
            while cursors[site] < len(stream) and stream[cursors[site]][0] <= now_ns:
                latest[site] = stream[cursors[site]]
                cursors[site] += 1
        fresh = [latest[s] for s in order if s in latest]
        frames.append(merge_frame((now_ns - start_ns) / 1e9,
                                  [states for log_ns, states in fresh
                                   if now_ns - log_ns <= stale_ns]))
    return frames


TARGET_WINDOW_S = 20.0
"""The window of issue 12's following targets: the last 20 s of the run."""


def same_time_timeline(records: dict[str, SiteRecord], period_s: float = 0.1,
                       stale_after_s: float = STALE_AFTER_S,
                       frame_maps: dict[str, FrameMap] | None = None) -> list[SwarmFrame]:
    """Frames every ``period_s`` of the swarm as it was: each site's own states by stamp.

    ``swarm_timeline`` shows what one site saw, peers as received (behind by the link's
    delay); here every site contributes its own ``states`` stamped at or before each instant
    (within ``stale_after_s``), so the robots of every site are where they were at that
    instant. Times count from the latest first stamp; frames end at the earliest last one.
    Sites without states are left out. ``frame_maps`` as for ``swarm_timeline``.
    """
    maps = frame_maps or {}
    streams = {site: [(states.stamp_ns, in_swarm_frame(states, maps.get(site)))
                      for states in sorted((states for _, states in record.states),
                                           key=lambda states: states.stamp_ns)]
               for site, record in records.items() if record.states}
    if not streams:
        return []
    start_ns = max(stream[0][0] for stream in streams.values())
    end_ns = min(stream[-1][0] for stream in streams.values())
    order = sorted(streams)
    cursors = dict.fromkeys(order, 0)
    frames = []
    stale_ns = int(stale_after_s * 1e9)
    for now_ns in range(start_ns, end_ns + 1, int(period_s * 1e9)):
        current = []
        for site in order:
            stream = streams[site]
            while cursors[site] + 1 < len(stream) and stream[cursors[site] + 1][0] <= now_ns:
                cursors[site] += 1
            stamp_ns, states = stream[cursors[site]]
            if stamp_ns <= now_ns and now_ns - stamp_ns <= stale_ns:
                current.append(states)
        frames.append(merge_frame((now_ns - start_ns) / 1e9, current))
    return frames


def same_time_spacing(run: Run, window_s: float = TARGET_WINDOW_S) -> dict[str, Any]:
    """Return the closest robots over the last ``window_s`` s of ``same_time_timeline``, m.

    ``closest_pair_min_m`` over every pair (the swarm frame: robots of different sites are
    model neighbours, not bodies on one floor), ``closest_same_site_min_m`` over pairs of one
    site (``closest_within_sites``), and ``closest_pair_mean_m`` (the mean over the frames of
    each frame's closest pair); ``window_s``, ``frames``. Empty without frames of two robots
    or more.
    """
    frames = [frame for frame in same_time_timeline(run.sites, frame_maps=run.frame_maps)
              if len(frame.sites) > 1]
    if not frames:
        return {}
    end = frames[-1].time_s
    window = [frame for frame in frames if frame.time_s >= end - window_s]
    closest = [closest_pair_distance(frame.positions) for frame in window]
    same_site = [gap for frame in window if (gap := closest_within_sites(frame)) is not None]
    return {'window_s': window_s, 'frames': len(closest),
            'closest_pair_min_m': finite_or_none(min(closest)),
            'closest_pair_mean_m': finite_or_none(float(np.mean(closest))),
            'closest_same_site_min_m': finite_or_none(min(same_site)) if same_site else None}


@dataclass
class Run:
    """A run folder read back.

    Attributes:
        path: The run folder.
        sites: One record per bag by site, in the order of ``bags/`` (sorted names).
        links: One delay log per direction.
        view: The site whose view of the swarm the figures show.
        frames: The swarm over time (see ``swarm_timeline``), in the swarm frame.
        frame_maps: The sites' arena-to-swarm maps the frames were made with.

    """

    path: pathlib.Path
    sites: dict[str, SiteRecord]
    links: list[LinkLog]
    view: str
    frames: list[SwarmFrame]
    frame_maps: dict[str, FrameMap] = field(default_factory=dict)

    def leader_path_in_swarm(self) -> FloatArray | None:
        """Return the viewing site's recorded leader path in the swarm frame (None if none)."""
        path = self.sites[self.view].leader_path
        frame_map = self.frame_maps.get(self.view)
        if path is None or frame_map is None:
            return path
        return frame_map.positions(path)


def load_run(run_dir: pathlib.Path, view: str | None = None, period_s: float = 0.1,
             frame_maps: dict[str, FrameMap] | None = None) -> Run:
    """Read every bag and link log of ``run_dir``; raise AnalysisError if there is no bag.

    ``frame_maps``: each site's arena-to-swarm map (``swarm_timeline``).
    """
    bags_dir = run_dir / 'bags'
    # A sqlite3 bag without metadata.yaml is not readable, and reading it says why.
    bag_paths = sorted(p for p in bags_dir.iterdir() if is_bag_dir(p) or any(p.glob('*.db3'))) \
        if bags_dir.is_dir() else []
    if not bag_paths:
        raise AnalysisError(f'{run_dir}: no rosbag2 bag (bags/<site>/metadata.yaml)')
    sites: dict[str, SiteRecord] = {}
    for bag_path in bag_paths:
        record = read_site_bag(bag_path)
        if record.site in sites:
            raise AnalysisError(f'{run_dir}: two bags of site {record.site!r} in bags/ '
                                f'(the second is {bag_path.name})')
        sites[record.site] = record
    links = [load_link_log(p) for p in sorted((run_dir / 'links').glob('link_*_from_*.csv'))]
    if view is None:
        leaders = [s for s, r in sites.items() if r.has_leader]
        view = leaders[0] if leaders else next(iter(sites))
    if view not in sites:
        raise AnalysisError(f'{run_dir}: no bag of site {view!r} (have {sorted(sites)})')
    maps = dict(frame_maps or {})
    return Run(run_dir, sites, links, view,
               swarm_timeline(sites[view], period_s, frame_maps=maps), maps)


def _bodies(states: SiteStates, footprint: Footprint) -> list[Body]:
    """Place ``footprint`` at every robot's pose of ``states`` (a car's pose: its rear axle)."""
    return [Body.at_pose(footprint, x, y, theta) for (x, y), theta in
            zip(states.positions.tolist(), states.theta.tolist())]


def body_clearance(record: SiteRecord, footprint: Footprint) -> dict[str, Any]:
    """Clearance between the site's robots' bodies, ``footprint`` at each pose, from its states.

    The bodies are the fakes' (``testbed_drivers.bodies``, the profiles' footprints: a
    micro-car's rectangle sits ahead of its rear axle), measured exactly. Every recorded
    matrix of the site's own robots counts (one arena: other sites' robots live in theirs).
    Returns ``footprint`` (its description); ``min_clearance_m``, the smallest distance
    between two outlines over the record (negative: overlapping; None with fewer than two
    robots); ``contacts``, how many times a pair went from apart (or first seen) to
    touching; ``pairs_in_contact``, the distinct pairs that ever touched, as ``"a-b"`` ids.
    """
    smallest = np.inf
    contacts = 0
    touching: set[tuple[int, int]] = set()
    ever: set[tuple[int, int]] = set()
    reach = footprint.bounding_radius_m
    for _, states in record.states:
        if states.count < 2:
            continue
        bodies = _bodies(states, footprint)
        centres = np.array([(body.x, body.y) for body in bodies])
        first, second = np.triu_indices(states.count, k=1)
        # A lower bound of each clearance; only pairs that may touch or set a new minimum
        # are measured exactly.
        bounds = np.hypot(*(centres[first] - centres[second]).T) - 2.0 * reach
        ids = states.ids.tolist()
        now = set()
        for a, b in zip(*(side[bounds < max(smallest, 0.0)] for side in (first, second))):
            gap = clearance(bodies[a], bodies[b])
            smallest = min(smallest, gap)
            if gap < 0.0:
                now.add((min(ids[a], ids[b]), max(ids[a], ids[b])))
        contacts += len(now - touching)
        ever |= now
        touching = now
    return {'footprint': footprint.describe(),
            'min_clearance_m': None if smallest == np.inf else finite_or_none(smallest),
            'contacts': contacts,
            'pairs_in_contact': [f'{a}-{b}' for a, b in sorted(ever)]}


def arena_clearance(record: SiteRecord, arena_m: tuple[float, float],
                    footprint: Footprint) -> dict[str, Any]:
    """How the site's robots' bodies (``footprint`` at each pose) kept inside [0, 0]-arena_m.

    Every recorded matrix of the site's own states counts. Returns ``arena_m``,
    ``footprint``; ``min_wall_clearance_m``, the smallest distance from a body's outline to
    a wall (negative: the body crossed it; None without states); ``samples_outside``, robot
    samples whose body crossed a wall; ``robots_outside``, the ids that ever did;
    ``inside_all_the_time``.
    """
    high = (float(arena_m[0]), float(arena_m[1]))
    smallest = np.inf
    outside = 0
    robots: set[int] = set()
    for _, states in record.states:
        for robot_id, body in zip(states.ids.tolist(), _bodies(states, footprint)):
            gap = wall_clearance(body, (0.0, 0.0), high)
            smallest = min(smallest, gap)
            if gap < 0.0:
                outside += 1
                robots.add(int(robot_id))
    return {'arena_m': [float(v) for v in arena_m], 'footprint': footprint.describe(),
            'min_wall_clearance_m': None if smallest == np.inf else finite_or_none(smallest),
            'samples_outside': outside, 'robots_outside': sorted(robots),
            'inside_all_the_time': outside == 0 and smallest != np.inf}


def _count_by_site(matrices: list[tuple[int, SiteStates]]) -> dict[str, int]:
    return dict(sorted(Counter(states.site for _, states in matrices).items()))


def following(run: Run, window_s: float = TARGET_WINDOW_S) -> dict[str, Any]:
    """Return how the followers followed the leader over the last ``window_s`` s (swarm frame).

    Means over the frames with a leader: ``leader_speed_mps``, ``follower_speed_mps`` (the
    followers' mean speed), ``speed_ratio`` (their ratio), ``spread_mps`` (the followers'
    speed standard deviation), ``centre_lag_m`` (the leader to the followers' mean
    position), and ``per_site`` follower speeds; ``window_s``, ``frames``. Empty without
    frames with a leader.
    """
    if not run.frames:
        return {}
    end = run.frames[-1].time_s
    window = [f for f in run.frames if f.time_s >= end - window_s and f.leader is not None]
    if not window:
        return {}
    leader, mean, spread, lag = [], [], [], []
    per_site: dict[str, list[float]] = {}
    for frame in window:
        speeds = np.hypot(frame.velocities[:, 0], frame.velocities[:, 1])
        followers = np.arange(len(speeds)) != frame.leader
        if not followers.any():
            continue
        leader.append(float(speeds[frame.leader]))
        mean.append(float(speeds[followers].mean()))
        spread.append(float(speeds[followers].std()))
        lag.append(float(np.hypot(*(frame.positions[followers].mean(axis=0)
                                    - frame.positions[frame.leader]))))
        sites = np.asarray(frame.sites)
        for site in sorted(set(frame.sites)):
            mine = followers & (sites == site)
            if mine.any():
                per_site.setdefault(site, []).append(float(speeds[mine].mean()))
    if not leader:
        return {}
    leader_speed = float(np.mean(leader))
    return {'window_s': window_s, 'frames': len(leader),
            'leader_speed_mps': finite_or_none(leader_speed),
            'follower_speed_mps': finite_or_none(float(np.mean(mean))),
            'speed_ratio': (finite_or_none(float(np.mean(mean)) / leader_speed)
                            if leader_speed > 0.0 else None),
            'spread_mps': finite_or_none(float(np.mean(spread))),
            'centre_lag_m': finite_or_none(float(np.mean(lag))),
            'per_site': {site: {'follower_speed_mps': finite_or_none(float(np.mean(v)))}
                         for site, v in per_site.items()}}


def sense_to_act(record: SiteRecord) -> dict[str, Any]:
    """Return the controller's sense-to-act latency at a site: command less state stamp, s.

    For each of the controller's commands (``SiteRecord.commands``), the newest state matrix
    the recorder had logged by then: this site's own (``local``) and each peer's
    (``remote``, by peer). Both stamps are the sites' clocks (one host here). Statistics
    as ``delay_statistics``; a source without states is left out. An estimate: the
    controller may have stepped on an older matrix than the newest logged.
    """
    if not record.commands:
        return {}
    log_ns = np.array([log for log, _ in record.commands], dtype=np.int64)
    stamps = np.array([stamp for _, stamp in record.commands], dtype=np.int64)
    sources: dict[str, list[tuple[int, int]]] = {
        'local': [(log, states.stamp_ns) for log, states in record.states]}
    for log, states in record.remote:
        sources.setdefault(f'remote/{states.site}', []).append((log, states.stamp_ns))
    result: dict[str, Any] = {'commands': int(len(stamps))}
    for name, stream in sources.items():
        if not stream:
            continue
        logs = np.array([log for log, _ in stream], dtype=np.int64)
        order = np.argsort(logs, kind='stable')
        logs = logs[order]
        newest = np.maximum.accumulate(np.array([stamp for _, stamp in stream],
                                                dtype=np.int64)[order])
        index = np.searchsorted(logs, log_ns, side='right') - 1
        seen = index >= 0
        if seen.any():
            result[name] = delay_statistics(
                ((stamps[seen] - newest[index[seen]]) * 1e-9).astype(np.float64))
    return result


def summarize(run: Run, settle_s: float = 5.0) -> dict[str, Any]:
    """Return the content of the run's summary.json.

    ``delay``: per direction ``peer->site`` the delay mean/p50/p95/max (s), matrices received,
    lost (sequence gaps) and duplicated, and ``sent`` as the peer's bridge last reported it
    (None when the peer's bag holds no link statistics). ``final``: the swarm metrics of the
    last frame; ``settled``: their mean over the last ``settle_s`` seconds (both in the swarm
    frame: swarm metres, as the viewing site saw the swarm: peers as received, behind by the
    link's delay); ``same_time``: the closest robots over the last 20 s with every site where
    it was at each instant (``same_time_spacing``); ``frame_maps``: the maps used,
    ``site: text``.
    """
    delay: dict[str, Any] = {}
    for link in run.links:
        entry: dict[str, Any] = dict(delay_statistics(link.delay_s))
        entry['received'] = int(link.seq.size)
        entry['lost'] = link.lost
        entry['duplicates'] = link.duplicates
        peer_stats = run.sites.get(link.peer, SiteRecord(link.peer)).link_stats.get(link.site)
        entry['sent'] = None if peer_stats is None else peer_stats['sent']
        own_stats = run.sites.get(link.site, SiteRecord(link.site)).link_stats.get(link.peer)
        entry['bridge_stats'] = own_stats
        delay[link.direction] = entry
    final = swarm_metrics(run.frames[-1]) if run.frames else {}
    settled: dict[str, float | None] = {}
    if run.frames:
        end = run.frames[-1].time_s
        window = [swarm_metrics(f) for f in run.frames if f.time_s >= end - settle_s]
        for key in final:
            values = [v for w in window if (v := w.get(key)) is not None]
            settled[key] = finite_or_none(float(np.mean(values))) if values else None
    robots_per_site = {
        site: (record.states[-1][1].count if record.states else 0)
        for site, record in run.sites.items()}
    return {
        'run': str(run.path),
        'view': run.view,
        'duration_s': run.frames[-1].time_s if run.frames else 0.0,
        'sites': sorted(run.sites),
        'robots_per_site': robots_per_site,
        'messages_in_bags': {
            site: {'states': len(r.states), 'remote_states': len(r.remote),
                   'remote_states_by_site': _count_by_site(r.remote)}
            for site, r in run.sites.items()},
        'rejected_messages': {site: r.rejected for site, r in run.sites.items() if r.rejected},
        'contacts': {site: r.contacts for site, r in run.sites.items() if r.contacts is not None},
        'delay': delay,
        'final': final,
        'settled': settled,
        'following': following(run),
        'same_time': same_time_spacing(run, TARGET_WINDOW_S),
        'sense_to_act': {site: latency for site, record in run.sites.items()
                         if (latency := sense_to_act(record))},
        'frame_maps': {site: frame_map.text() for site, frame_map in run.frame_maps.items()},
    }
