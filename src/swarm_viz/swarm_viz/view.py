"""What live_view shows, kept between the reception of messages and the scene updates.

The pure core. Pure module: foxglove-sdk's message types, no rclpy, no ROS messages.
``LiveView`` keeps, per shown site, the newest serialized matrix of every (topic, site) it
received and the leader's path, and makes a scene update (``SceneFrame``) from them when
asked. Receiving is cheap (the bytes are validated with ``swarm_msgs_py.cdr.check`` and
stored): the robots are read out and their entities built only for the newest matrix of each
source, at the scene rate. Every
method may be called from any thread (foxglove-sdk calls ``resend_static`` from its own),
``scene`` from one thread at a time.

Also here: the checks of the node's settings (sites, domains, arenas) with errors that name
the parameter.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
import re
import struct
import threading
from typing import Any

from foxglove.messages import SceneUpdate
from swarm_msgs_py import cdr
from swarm_msgs_py.state_matrix import check_site
from swarm_viz import plots, scene
from swarm_viz.errors import VizError

STATES = 'states'
REMOTE_STATES = 'remote/states'
STATE_TOPICS = (STATES, REMOTE_STATES)
# The arena and the leader's path are sent when they change, when a client subscribes, and
# this often besides (the WebSocket protocol has no latching; a panel may have missed them).
STATIC_REFRESH_S = 2.0

_SITE_NAME = re.compile(r'[A-Za-z][A-Za-z0-9_]*')


@dataclass(frozen=True)
class ViewConfig:
    """What to draw and how.

    Attributes:
        sites: The sites shown, each with its own scene topic.
        body: How a robot is drawn.
        arenas: Outline of each site's arena (a site without one has no outline).
        frame_id: Frame of the arena outlines, and of a matrix or path that names none.
        stale_timeout_s: A matrix received longer ago than this is taken off the scene.
        show_remote: Draw the robots of ``remote/states`` (see-through).

    """

    sites: tuple[str, ...]
    body: scene.Body = field(default_factory=scene.Body)
    arenas: Mapping[str, scene.Arena] = field(default_factory=dict)
    frame_id: str = 'arena'
    stale_timeout_s: float = 1.0
    show_remote: bool = True

    def __post_init__(self) -> None:
        """Check the sites (see ``check_sites``) and the timeout."""
        check_sites(self.sites)
        if not self.stale_timeout_s > 0:
            raise VizError(f'stale_timeout_s must be > 0, got {self.stale_timeout_s}')
        if not self.frame_id:
            raise VizError('frame_id is empty')


def config_from_parameters(values: Mapping[str, Any]) -> ViewConfig:
    """Return the view's settings from live_view's parameter values; VizError names the one off.

    Reads ``sites``, ``body_shape``, ``body_size``, ``arena_min``, ``arena_max``,
    ``frame_id``, ``stale_timeout_s`` and ``show_remote``.
    """
    sites = check_sites(values['sites'])
    size = values['body_size']
    if len(size) != 3:
        raise VizError(f'parameter body_size has {len(size)} values: give length, width, '
                       'height in m')
    try:
        body = scene.Body(values['body_shape'], *(float(v) for v in size))
    except VizError as error:
        raise VizError(f'parameter body_size: {error}') from None
    return ViewConfig(sites=sites, body=body,
                      arenas=arenas_for(sites, values['arena_min'], values['arena_max']),
                      frame_id=values['frame_id'], stale_timeout_s=values['stale_timeout_s'],
                      show_remote=values['show_remote'])


def check_sites(sites: Sequence[str]) -> tuple[str, ...]:
    """Return ``sites`` as a tuple; raise VizError if empty, repeated or not topic names."""
    if not sites:
        raise VizError('parameter sites is empty: give the sites to show, e.g. '
                       "-p 'sites:=[ucla, uc]'")
    for site in sites:
        if not _SITE_NAME.fullmatch(site):
            raise VizError(f'parameter sites: {site!r} is not a site name (a letter, then '
                           'letters, digits or _)')
    repeated = sorted({s for s in sites if list(sites).count(s) > 1})
    if repeated:
        raise VizError(f'parameter sites names {", ".join(repeated)} more than once')
    return tuple(sites)


def site_domains(sites: Sequence[str], domains: Sequence[int], own_domain: int
                 ) -> dict[int, tuple[str, ...]]:
    """Group the sites by the ROS domain they are read on, ``own_domain`` first.

    Args:
        sites: The sites shown.
        domains: One domain id per site, in the order of ``sites``; empty: all on
            ``own_domain``.
        own_domain: The node's own domain.

    """
    if not domains:
        return {own_domain: tuple(sites)}
    if len(domains) != len(sites):
        raise VizError(f'parameter domains has {len(domains)} ids for {len(sites)} sites: '
                       'give one per site, in the order of sites, or none')
    for domain in domains:
        if not 0 <= domain <= 232:
            raise VizError(f'parameter domains: {domain} is not a ROS domain id (0..232)')
    grouped: dict[int, tuple[str, ...]] = {}
    for domain in sorted(set(domains), key=lambda d: (d != own_domain, d)):
        grouped[domain] = tuple(s for s, d in zip(sites, domains) if d == domain)
    return grouped


def arenas_for(sites: Sequence[str], arena_min: Sequence[float], arena_max: Sequence[float]
               ) -> dict[str, scene.Arena]:
    """Return each site's arena from flat corner lists: one x, y pair for all, or one per site.

    Both lists empty: no outlines.
    """
    if not arena_min and not arena_max:
        return {}
    pairs = {}
    for name, values in (('arena_min', arena_min), ('arena_max', arena_max)):
        if len(values) == 2:
            values = list(values) * len(sites)
        if len(values) != 2 * len(sites):
            raise VizError(f'parameter {name} has {len(values)} values: give one x, y pair '
                           f'for every site or one per site ({2 * len(sites)} values)')
        pairs[name] = [(float(values[2 * i]), float(values[2 * i + 1]))
                       for i in range(len(sites))]
    arenas = {}
    for site, low, high in zip(sites, pairs['arena_min'], pairs['arena_max']):
        try:
            arenas[site] = scene.Arena(low, high)
        except VizError as error:
            raise VizError(f'site {site}: {error}') from None
    return arenas


@dataclass(frozen=True)
class SceneFrame:
    """One scene update of a site: the entities it sends (by id) and the ids it deletes."""

    entities: scene.Entities
    deleted: tuple[str, ...]
    stamp_ns: int

    def message(self) -> SceneUpdate:
        """Return the ``foxglove.SceneUpdate`` to send."""
        return SceneUpdate(deletions=scene.deletions(self.deleted, self.stamp_ns),
                           entities=list(self.entities.values()))


@dataclass
class _Matrix:
    data: bytes
    layout: cdr.Layout
    receive_ns: int

    def swarm(self, default_frame_id: str) -> scene.Swarm:
        """Read the robots out of the (validated) bytes: ids, x, y and theta."""
        layout, n = self.layout, self.layout.count
        x_offset, y_offset, _, _, theta_offset = layout.column_offsets
        columns = struct.Struct(f'<{n}d')
        return scene.Swarm(
            site=layout.site, frame_id=layout.frame_id or default_frame_id,
            stamp_ns=layout.stamp_ns, leader_id=layout.leader_id,
            ids=struct.unpack_from(f'<{n}i', self.data, layout.ids_offset),
            x=columns.unpack_from(self.data, x_offset),
            y=columns.unpack_from(self.data, y_offset),
            theta=columns.unpack_from(self.data, theta_offset))


@dataclass
class _SiteBook:
    matrices: dict[tuple[str, str], _Matrix] = field(default_factory=dict)
    changed: bool = False
    path: scene.Entities = field(default_factory=dict)
    static_due: bool = True
    last_static_ns: int | None = None
    shown: frozenset[str] = frozenset()


class LiveView:
    """The newest inputs of every shown site, and the scene updates made from them."""

    def __init__(self, config: ViewConfig) -> None:
        self.config = config
        self.palette = scene.Palette(config.sites)
        self._books = {site: _SiteBook() for site in config.sites}
        self._lock = threading.Lock()
        self._stale_ns = int(config.stale_timeout_s * 1e9)
        self._refresh_ns = int(STATIC_REFRESH_S * 1e9)
        self._arenas = {site: scene.arena_entity(arena, config.frame_id, self.palette.rgb(site),
                                                 0)
                        for site, arena in config.arenas.items()}

    def receive_states(self, site: str, topic: str, data: bytes, receive_ns: int
                       ) -> dict[str, Any]:
        """Take one serialized StateMatrix received on ``/<site>/<topic>``.

        Returns:
            The matrix's delay record (``plots.delay_record``).

        Raises:
            MalformedStateMatrix: The bytes are not a valid matrix, or ``states`` carries
                another site's matrix.

        """
        layout = cdr.check(data)
        if topic == STATES:
            check_site(layout.site, site)
        if topic == STATES or self.config.show_remote:
            book = self._books[site]
            with self._lock:
                book.matrices[(topic, layout.site)] = _Matrix(data, layout, receive_ns)
                book.changed = True
        return plots.delay_record(topic, layout.site, layout.seq, layout.stamp_ns, receive_ns)

    def receive_path(self, site: str, frame_id: str, points: Sequence[tuple[float, float]],
                     stamp_ns: int) -> None:
        """Take the leader's path published on ``/<site>/leader/path``."""
        path = scene.path_entity(points, frame_id or self.config.frame_id,
                                 self.palette.rgb(site), stamp_ns)
        with self._lock:
            self._books[site].path = path
            self._books[site].static_due = True

    def resend_static(self, site: str) -> None:
        """Send the arena and the path with the next update (a client has just subscribed)."""
        with self._lock:
            self._books[site].static_due = True

    def scene(self, site: str, now_ns: int) -> SceneFrame | None:
        """Return the site's scene update, or None.

        None when nothing changed since the last update. Robots of a matrix older than the
        stale timeout, and robots gone from their matrix, are deleted.
        """
        book = self._books[site]
        with self._lock:
            stale = [key for key, matrix in book.matrices.items()
                     if now_ns - matrix.receive_ns > self._stale_ns]
            for key in stale:
                del book.matrices[key]
            static = (book.static_due or book.last_static_ns is None
                      or now_ns - book.last_static_ns >= self._refresh_ns)
            if not (book.changed or stale or static):
                return None
            book.changed = False
            if static:
                book.static_due = False
                book.last_static_ns = now_ns
            current = sorted(book.matrices.items())
            path = book.path
            shown = book.shown
        entities: scene.Entities = {}
        for (topic, _), matrix in current:
            swarm = matrix.swarm(self.config.frame_id)
            remote = topic == REMOTE_STATES
            entities.update(scene.robot_entities(swarm, self.palette.rgb(swarm.site),
                                                 self.config.body, remote))
            entities.update(scene.leader_entity(swarm, self.config.body, remote))
        now_shown = frozenset(entities)
        if static:
            entities.update(self._arenas.get(site, {}))
            entities.update(path)
        with self._lock:
            book.shown = now_shown
        return SceneFrame(entities, tuple(sorted(shown - now_shown)), now_ns)
