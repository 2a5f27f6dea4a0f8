"""mypy over the package's pure modules (those that import neither rclpy nor messages)."""

import pathlib

import pytest
from swarm_testing.lint import mypy_report


@pytest.mark.linter
@pytest.mark.mypy
def test_mypy():
    report = mypy_report(pathlib.Path(__file__).resolve().parents[1])
    assert report is None, f'mypy found problems:\n{report}'
