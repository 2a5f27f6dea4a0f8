r"""The ``router`` command: a Zenoh router, from the same library, for the sites' bridges.

Pure of rclpy (imports zenoh). Sites connect to it as clients (``zenoh.mode:=client``,
``zenoh.connect:=[tls/<router host>:7447]``); routers connect to each other (``--connect``)
to scale out. With TLS (the default) every site must present a certificate of the CA
(``make_certs``; give the router one too, e.g. ``make_certs --sites router ...``), and
``--sites`` turns on the access control: each site publishes only under its own keys
(``<site>/**``); what it tries under another's is dropped by the router. Zenoh logs each
refusal at trace level (``RUST_LOG=zenoh::net::routing::interceptor::access_control=trace``);
the receiving bridges refuse and log any matrix whose payload names another site than its key.

Example::

    router --listen tls/0.0.0.0:7447 --ca certs/ca.pem --cert certs/router.pem \\
        --key certs/router.key --sites ucla uc eth
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
import json
import os
import signal
import sys
import threading
from types import FrameType

from swarm_bridge.certs import TlsFiles
from swarm_bridge.errors import BridgeError, LinkError
from swarm_bridge.zenoh_link.config import router_config
import zenoh

DEFAULT_LISTEN = 'tls/0.0.0.0:7447'


def open_router(listen: Sequence[str], tls: TlsFiles | None, sites: Sequence[str] = (),
                connect: Sequence[str] = ()) -> zenoh.Session:
    """Open a Zenoh session in router mode; raise LinkError if Zenoh refuses.

    ``sites`` (with TLS) turn the access control on (``swarm_bridge.zenoh_link.config``).
    """
    config = router_config(listen, tls, sites, connect)
    try:
        return zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
    except zenoh.ZError as error:
        raise LinkError(f'zenoh router on {", ".join(listen)}: {error}') from None


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='router', description='Run a Zenoh router for the sites of swarm_bridge.')
    parser.add_argument('--listen', nargs='+', default=[DEFAULT_LISTEN],
                        help=f'endpoints to listen on (default {DEFAULT_LISTEN})')
    parser.add_argument('--connect', nargs='*', default=[],
                        help='endpoints of other routers to connect to')
    parser.add_argument('--ca', help='PEM file of the CA that signed every site (make_certs)')
    parser.add_argument('--cert', help='PEM certificate of this router')
    parser.add_argument('--key', help='PEM private key of this router')
    parser.add_argument('--sites', nargs='*', default=[],
                        help='sites allowed to publish, each only under <site>/** (access '
                        'control; without it any authenticated site publishes anywhere)')
    parser.add_argument('--plain', action='store_true',
                        help='plain TCP, no TLS and no access control (trusted network only)')
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the router until SIGINT or SIGTERM; exit status 1 if it cannot start."""
    args = _parser().parse_args(argv)
    zenoh.init_log_from_env_or('warn')
    tls = None
    if not args.plain:
        if not (args.ca and args.cert and args.key):
            print('router: --ca, --cert and --key are required (or --plain)', file=sys.stderr)
            return 1
        tls = TlsFiles(ca=os.path.expanduser(args.ca), cert=os.path.expanduser(args.cert),
                       key=os.path.expanduser(args.key))
    try:
        session = open_router(args.listen, tls, [] if args.plain else args.sites, args.connect)
    except BridgeError as error:
        print(f'router: {error}', file=sys.stderr)
        return 1
    stop = threading.Event()

    def _on_signal(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    access = (f'access control for {", ".join(args.sites)}' if tls and args.sites
              else 'NO access control')
    print(f'router {session.zid()} listening on {", ".join(args.listen)} '
          f'({"mutual TLS" if tls else "PLAIN TCP"}, {access})', flush=True)
    stop.wait()
    try:
        session.close()
    except zenoh.ZError as error:  # e.g. a close that times out on a starved machine
        print(f'router: closing the session: {error}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
