"""Docstrings, checked by ament_pep257 with the project's policy (swarm_testing.lint)."""

import pathlib

import pytest
from swarm_testing.lint import pep257_failures


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    failures = pep257_failures(pathlib.Path(__file__).resolve().parents[1])
    assert not failures, '; '.join(failures)
