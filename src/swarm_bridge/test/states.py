"""Matrices for the tests: valid, recognisable, one site's."""

from __future__ import annotations

import numpy as np
from swarm_msgs_py.state_matrix import SiteStates


def make_states(site: str = 'ucla', seq: int = 0, count: int = 10,
                stamp_ns: int = 1_700_000_000_123_456_789) -> SiteStates:
    """Return a valid matrix of ``count`` robots with distinct, recognisable values."""
    ids = np.arange(count, dtype=np.int32) + 100
    k = np.arange(count, dtype=np.float64)
    return SiteStates(site=site, seq=seq, stamp_ns=stamp_ns, frame_id='arena',
                      leader_id=100 if count else -1, ids=ids,
                      positions=np.column_stack((k * 0.1, k * 0.2 + seq)),
                      velocities=np.column_stack((k * 0.01, -k * 0.01)), theta=k * 0.05)
