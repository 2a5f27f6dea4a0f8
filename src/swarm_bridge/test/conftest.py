"""Test the package's source tree (not a stale install); the certificates fixture."""

from __future__ import annotations

import pathlib
import sys

import pytest

_PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(_PACKAGE_ROOT) not in sys.path:
    sys.path.insert(0, str(_PACKAGE_ROOT))


@pytest.fixture
def certs(tmp_path: pathlib.Path) -> dict:
    """Make a CA and certificates of ucla, uc and sceaux, and a stranger's of another CA."""
    from swarm_bridge.certs import make_certs
    files = make_certs(tmp_path / 'ca', ['ucla', 'uc', 'sceaux'])
    files['stranger'] = make_certs(tmp_path / 'other_ca', ['uc'])['uc']
    return files
