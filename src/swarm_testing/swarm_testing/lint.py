"""The project's lint policy, shared by every package's lint tests.

- docstrings: ament_pep257 with the Google convention (Args:/Returns:/Attributes: sections);
  test modules need no docstrings (a test's name says what it checks);
- types: mypy over the package's pure modules, as its ``mypy.ini`` lists them.

Code style is ament_flake8's own configuration (99 columns, single quotes, google import
order); each package runs it directly.
"""

from __future__ import annotations

import pathlib
import subprocess
import sys

# Tests say what they check in their names; their helpers need no docstrings either.
_TEST_IGNORES = ('D100', 'D101', 'D102', 'D103', 'D104', 'D105', 'D106', 'D107')


def pep257_failures(package_root: pathlib.Path) -> list[str]:
    """Run ament_pep257 over a package; return what failed (empty when clean).

    The findings themselves are printed by ament_pep257 (pytest shows them on failure).
    """
    from ament_pep257.main import main

    public_code = [
        str(path) for path in sorted(package_root.iterdir())
        if path.name != 'test' and (path.suffix == '.py' or (path / '__init__.py').exists())]
    failures = []
    if main(argv=[*public_code, '--convention', 'google', '--add-ignore', 'D107']) != 0:
        failures.append(f'docstring errors in {package_root.name} (see output above)')
    tests = package_root / 'test'
    if main(argv=[str(tests), '--convention', 'google', '--add-ignore', *_TEST_IGNORES]) != 0:
        failures.append(f'docstring errors in {package_root.name}/test (see output above)')
    return failures


def mypy_report(package_root: pathlib.Path) -> str | None:
    """Run mypy with the package's ``mypy.ini``; return its report if it found problems."""
    result = subprocess.run(
        [sys.executable, '-m', 'mypy', '--config-file', str(package_root / 'mypy.ini')],
        cwd=package_root, capture_output=True, text=True, timeout=600)
    if result.returncode == 0:
        return None
    return f'{result.stdout}{result.stderr}'
