"""What the Zenoh transport is told, and the Zenoh configurations made from it.

Pure module (no zenoh, no rclpy): the configurations are plain dicts, turned into
``zenoh.Config`` (JSON5) by the engine and the router. Keys of Zenoh's configuration as in its
DEFAULT_CONFIG.json5 (eclipse-zenoh 1.10): ``transport.link.tls`` (``root_ca_certificate``,
``listen_*``/``connect_*`` certificate and key, ``enable_mtls``, ``verify_name_on_connect``) and
``access_control`` (rules, subjects by certificate common name, policies; default deny).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
import math
import re
from typing import Any

from swarm_bridge.certs import SITE_NAME, TlsFiles
from swarm_bridge.errors import LinkError
from swarm_bridge.link.timeouts import LinkTimeouts
from swarm_bridge.zenoh_link.keys import own_keys

MODES = ('peer', 'client')
_ENDPOINT = re.compile(r'^(?P<protocol>[a-z0-9-]+)/(?P<address>[^?#]+)(?P<options>[?#].*)?$')
_SECURE_PROTOCOLS = ('tls', 'quic')
# Every message kind Zenoh's access control knows (1.10).
_FORWARDED = ('put', 'delete', 'declare_subscriber', 'query', 'reply', 'declare_queryable',
              'liveliness_token', 'liveliness_query', 'declare_liveliness_subscriber')
_READ = ('declare_subscriber', 'query')  # Anyone authenticated: subscribe to, ask anything.
_OWN = ('put', 'delete', 'declare_queryable', 'reply')  # Only on one's own keys.
# A QUIC endpoint with mixed_rel=1 is two links of one transport: its reliable stream and its
# datagrams (best effort, the latest-value mode's). Zenoh admits one link per transport
# unless told more.
MAX_LINKS = 2


def check_endpoints(what: str, endpoints: Sequence[str], secure: bool) -> None:
    """Raise LinkError unless each endpoint is ``protocol/address``, tls/quic if ``secure``."""
    for endpoint in endpoints:
        match = _ENDPOINT.match(endpoint)
        if match is None:
            raise LinkError(f'{what} endpoint {endpoint!r} is not "protocol/host:port" '
                            '(e.g. tls/192.0.2.1:7447)')
        if secure and match['protocol'] not in _SECURE_PROTOCOLS:
            raise LinkError(f'{what} endpoint {endpoint!r}: with TLS on, the protocol must be '
                            f'one of {", ".join(_SECURE_PROTOCOLS)}')


@dataclass(frozen=True)
class ZenohLinkConfig:
    """Everything the Zenoh transport needs (times in s).

    ``peers`` are site names; ``mode`` ``client`` connects to the routers in ``connect``, ``peer``
    listens on ``listen`` and connects to ``connect`` (other peers, or routers). ``tls`` None is
    plain TCP (tests on a trusted network). ``reliable`` False is the latest-value mode (best
    effort; see ``swarm_bridge.zenoh_link.engine``). A peer that answers no clock echo for
    its dead timeout is disconnected: one heartbeat plus three round-trip timeouts of its
    echoes, within ``dead_timeout_s`` and ``dead_timeout_max_s`` (``timeouts``).
    """

    site: str
    peers: tuple[str, ...]
    tls: TlsFiles | None
    mode: str = 'peer'
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    reliable: bool = True
    heartbeat_period_s: float = 0.1
    dead_timeout_s: float = 1.0
    dead_timeout_max_s: float = 10.0
    receive_queue_size: int = 100
    send_queue_size: int = 100
    max_frame_bytes: int = 1 << 20
    delay_window: int = 1000

    @property
    def timeouts(self) -> LinkTimeouts:
        """The dead-link timeout's floor and ceiling, as the TLS link's follow the round trip."""
        return LinkTimeouts(heartbeat_period_s=self.heartbeat_period_s,
                            dead_floor_s=self.dead_timeout_s,
                            dead_ceiling_s=self.dead_timeout_max_s)

    def check(self) -> None:
        """Raise LinkError naming the first bad setting (CertificateError for TLS files)."""
        for name in (self.site, *self.peers):
            if not SITE_NAME.match(name):
                raise LinkError(f'site name {name!r} must match {SITE_NAME.pattern}')
        if self.site in self.peers:
            raise LinkError(f'site {self.site} lists itself as a peer')
        if len(set(self.peers)) != len(self.peers):
            raise LinkError(f'peers listed twice: {", ".join(self.peers)}')
        if self.mode not in MODES:
            raise LinkError(f'zenoh mode {self.mode!r} is not one of {", ".join(MODES)}')
        if self.mode == 'client' and (not self.connect or self.listen):
            raise LinkError('zenoh mode client: connect names the routers (at least one) and '
                            'listen must be empty')
        if self.mode == 'peer' and not (self.connect or self.listen):
            raise LinkError('zenoh mode peer: give listen or connect endpoints (or both)')
        check_endpoints('connect', self.connect, self.tls is not None)
        check_endpoints('listen', self.listen, self.tls is not None)
        for name in ('heartbeat_period_s', 'dead_timeout_s', 'dead_timeout_max_s'):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise LinkError(f'{name} must be > 0, got {value}')
        if self.dead_timeout_s <= self.heartbeat_period_s:
            raise LinkError(f'dead_timeout_s {self.dead_timeout_s} must exceed '
                            f'heartbeat_period_s {self.heartbeat_period_s}')
        if min(self.receive_queue_size, self.send_queue_size, self.max_frame_bytes) < 1:
            raise LinkError('receive_queue_size, send_queue_size and max_frame_bytes must be '
                            '>= 1')
        if self.tls is not None:
            self.tls.check()


def _tls(files: TlsFiles, listens: bool) -> dict[str, Any]:
    # Site certificates name sites, not hosts (make_certs): the CA vouches for the name, the
    # access control binds each name to its keys, so the host name is not checked.
    tls: dict[str, Any] = {
        'root_ca_certificate': files.ca, 'enable_mtls': True,
        'verify_name_on_connect': False,
        'connect_certificate': files.cert, 'connect_private_key': files.key}
    if listens:
        tls.update(listen_certificate=files.cert, listen_private_key=files.key)
    return tls


def access_control(sites: Sequence[str]) -> dict[str, Any]:
    """Return the ACL: each of ``sites`` publishes and answers only under ``<site>/**``.

    Deny by default; any peer with a certificate of the CA may subscribe and query anything
    (a lab's viewer too), every message may be forwarded out, and only the site named by the
    certificate's common name may put, delete, declare a queryable or reply under its keys.
    """
    rules: list[dict[str, Any]] = [
        {'id': 'forward', 'messages': list(_FORWARDED), 'flows': ['egress'],
         'permission': 'allow', 'key_exprs': ['**']},
        {'id': 'read', 'messages': list(_READ), 'flows': ['ingress'], 'permission': 'allow',
         'key_exprs': ['**']}]
    subjects: list[dict[str, Any]] = [
        {'id': 'authenticated', 'link_protocols': list(_SECURE_PROTOCOLS)}]
    policies: list[dict[str, Any]] = [
        {'rules': ['forward', 'read'], 'subjects': ['authenticated']}]
    for site in sites:
        rules.append({'id': f'own_{site}', 'messages': list(_OWN), 'flows': ['ingress'],
                      'permission': 'allow', 'key_exprs': [own_keys(site)]})
        subjects.append({'id': f'site_{site}', 'cert_common_names': [site]})
        policies.append({'rules': [f'own_{site}'], 'subjects': [f'site_{site}']})
    return {'enabled': True, 'default_permission': 'deny', 'rules': rules,
            'subjects': subjects, 'policies': policies}


def session_config(config: ZenohLinkConfig) -> dict[str, Any]:
    """Return the Zenoh configuration of a site's session.

    A peer enforces the access control itself (its peers' messages come straight from them);
    a client leaves it to its routers (every message reaches it through one).
    """
    zenoh: dict[str, Any] = {
        'mode': config.mode,
        'connect': {'endpoints': list(config.connect)},
        'listen': {'endpoints': list(config.listen)},
        'scouting': {'multicast': {'enabled': False}},
        'transport': {'unicast': {'max_links': MAX_LINKS}},
    }
    if config.tls is not None:
        zenoh['transport']['link'] = {'tls': _tls(config.tls, bool(config.listen))}
        if config.mode == 'peer':
            zenoh['access_control'] = access_control(config.peers)
    return zenoh


def router_config(listen: Sequence[str], tls: TlsFiles | None, sites: Sequence[str],
                  connect: Sequence[str] = ()) -> dict[str, Any]:
    """Return a router's Zenoh configuration; raise LinkError if an endpoint is bad.

    ``sites`` (with TLS) turn the access control on; ``connect`` names other routers.
    """
    if not listen:
        raise LinkError('a router needs at least one listen endpoint')
    check_endpoints('listen', listen, tls is not None)
    check_endpoints('connect', connect, tls is not None)
    for site in sites:
        if not SITE_NAME.match(site):
            raise LinkError(f'site name {site!r} must match {SITE_NAME.pattern}')
    zenoh: dict[str, Any] = {
        'mode': 'router',
        'listen': {'endpoints': list(listen)},
        'connect': {'endpoints': list(connect)},
        'scouting': {'multicast': {'enabled': False}},
        'transport': {'unicast': {'max_links': MAX_LINKS}},
    }
    if tls is not None:
        tls.check()
        zenoh['transport']['link'] = {'tls': _tls(tls, listens=True)}
        if sites:
            zenoh['access_control'] = access_control(sites)
    return zenoh
