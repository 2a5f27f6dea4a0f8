"""Test the package's source tree (not a stale install) and share fixtures."""

from __future__ import annotations

import pathlib
import sys

import numpy as np
import pytest
from swarm_msgs_py.state_matrix import SiteStates

PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(PACKAGE_ROOT) not in sys.path:
    sys.path.insert(0, str(PACKAGE_ROOT))


def make_states(site: str = 'ucla', seq: int = 0, count: int = 10,
                stamp_ns: int = 1_700_000_000_123_456_789) -> SiteStates:
    """Return a valid matrix of ``count`` robots with distinct, recognisable values."""
    ids = np.arange(count, dtype=np.int32) + 100
    k = np.arange(count, dtype=np.float64)
    return SiteStates(site=site, seq=seq, stamp_ns=stamp_ns, frame_id='arena',
                      leader_id=100 if count else -1, ids=ids,
                      positions=np.column_stack((k * 0.1, k * 0.2 + seq)),
                      velocities=np.column_stack((k * 0.01, -k * 0.01)), theta=k * 0.05)


@pytest.fixture
def certs(tmp_path: pathlib.Path) -> dict:
    """Make a CA and certificates of ucla, uc and sceaux, and a stranger's of another CA."""
    from swarm_bridge.certs import make_certs
    files = make_certs(tmp_path / 'ca', ['ucla', 'uc', 'sceaux'])
    files['stranger'] = make_certs(tmp_path / 'other_ca', ['uc'])['uc']
    return files
