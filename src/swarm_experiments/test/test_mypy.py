"""mypy over the package's pure modules (those that import neither rclpy nor messages)."""

import pathlib
import subprocess
import sys

import pytest

PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.linter
@pytest.mark.mypy
def test_mypy():
    config = PACKAGE_ROOT / 'mypy.ini'
    result = subprocess.run(
        [sys.executable, '-m', 'mypy', '--config-file', str(config)],
        cwd=PACKAGE_ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, f'mypy found problems:\n{result.stdout}{result.stderr}'
