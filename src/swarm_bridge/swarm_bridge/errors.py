"""Errors of swarm_bridge: one base, ``BridgeError``, under swarmnet's ``SwarmnetError``.

Pure module. A node's start-up raises one of these with a message naming the parameter or
file at fault; ``swarm_msgs_py.node_kit.run`` turns it into one log line and exit status 1.
"""

from __future__ import annotations

from swarm_msgs_py.errors import SwarmnetError


class BridgeError(SwarmnetError):
    """The bridge cannot do what it was asked; the message names the parameter or input."""


class AccountingError(BridgeError):
    """An input that cannot be accounted for (e.g. an echo whose times run backwards)."""


class CertificateError(BridgeError):
    """Certificates that cannot be made, loaded, or do not prove the claimed site."""


class HostTuningError(BridgeError):
    """A host setting could not be made; the message names it and the reason."""


class IntakeError(BridgeError):
    """The intake thread's callback failed; the original exception is the cause."""


class LinkError(BridgeError):
    """The link engine cannot run as configured (bad peer spec, port in use, ...)."""


class LinkClosed(BridgeError):
    """A connection ended; the message says why (peer's bye, dead path, rejection)."""


class ProtocolError(BridgeError):
    """A frame that breaks the protocol: the connection that sent it must be closed."""


class DatagramRefused(BridgeError):
    """A datagram that is not delivered; ``cause`` names the kind of refusal (a FaultLog cause).

    The message adds what was wrong with this one.
    """

    def __init__(self, cause: str, detail: str) -> None:
        """Refuse a datagram for ``cause``: ``detail``."""
        super().__init__(f'{cause}: {detail}')
        self.cause = cause
