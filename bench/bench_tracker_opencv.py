"""Run the tracker's accuracy tests against given OpenCV versions (issue 14, item 4).

Run from the repository root with the environment sourced::

    python bench/bench_tracker_opencv.py [--opencv 4.11.0.86,installed] [--tests ...]
        [--cache /tmp/swarmnet-opencv] [-k EXPRESSION]

For each version, ``opencv-python-headless==VERSION`` is installed once with pip into its own
folder (``--cache``/VERSION, ``--target``, ``--no-deps``: nothing else of the venv changes,
numpy stays the venv's), which is put first on PYTHONPATH for a pytest run of the tracker's
tests (``--tests``, default: every test of src/overhead_tracker/test except the linters).
``installed`` is the venv's own OpenCV. Each run checks that the tests import the version
asked for, then prints pytest's summary line; the last lines compare the versions. The
system-ROS set-up (Ubuntu 24.04) pins 4.11 (requirements/system-ros-extras.txt), the PyPI-wheel
set-up 5.x (requirements/python.txt): both must pass. Exit status 1 when a run fails.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import re
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / 'src' / 'overhead_tracker'
LINTERS = ('test_flake8.py', 'test_pep257.py', 'test_mypy.py')


def default_tests() -> list[str]:
    """Every test module of the tracker but the linters (their result does not move)."""
    return sorted(f'test/{p.name}' for p in (PACKAGE / 'test').glob('test_*.py')
                  if p.name not in LINTERS)


def opencv_folder(version: str, cache: pathlib.Path) -> pathlib.Path | None:
    """Return the folder holding ``version`` of OpenCV (installed there once), None: the venv's."""
    if version == 'installed':
        return None
    folder = cache / version
    if not (folder / 'cv2').is_dir():
        subprocess.run([sys.executable, '-m', 'pip', 'install', '--quiet', '--no-deps',
                        '--target', str(folder), f'opencv-python-headless=={version}'],
                       check=True)
    return folder


def run_tests(version: str, folder: pathlib.Path | None, tests: list[str],
              keyword: str | None) -> tuple[bool, str, float]:
    """Run the tests on one OpenCV; return (passed, pytest's summary line, seconds)."""
    env = dict(os.environ)
    if folder is not None:
        env['PYTHONPATH'] = os.pathsep.join(p for p in (str(folder), env.get('PYTHONPATH'))
                                            if p)
    found = subprocess.run([sys.executable, '-c', 'import cv2; print(cv2.__version__)'],
                           env=env, cwd=PACKAGE, capture_output=True, text=True, check=True)
    imported = found.stdout.strip()
    if version != 'installed' and not version.startswith(imported):
        raise SystemExit(f'asked for OpenCV {version}, the tests would import {imported}')
    command = [sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider', '-rf', *tests]
    if keyword:
        command += ['-k', keyword]
    print(f'== OpenCV {imported} ({version}): {" ".join(command[1:])}', flush=True)
    started = time.perf_counter()
    result = subprocess.run(command, env=env, cwd=PACKAGE, capture_output=True, text=True)
    seconds = time.perf_counter() - started
    lines = result.stdout.strip().splitlines()
    for line in lines:
        if line.startswith(('FAILED', 'ERROR')):
            print(line)
    summary = next((line for line in reversed(lines)
                    if re.search(r'\d+ (passed|failed|error)', line)), '(no summary)')
    print(summary, flush=True)
    return result.returncode == 0, f'OpenCV {imported}: {summary.strip("= ")}', seconds


def main() -> None:
    """Parse the arguments and run the tests once per OpenCV version."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--opencv', default='4.11.0.86,installed',
                        help='opencv-python-headless versions, comma-separated; "installed": '
                        'the venv one (default: %(default)s)')
    parser.add_argument('--tests', nargs='+', help='test files or node ids, relative to '
                        'src/overhead_tracker (default: all but the linters)')
    parser.add_argument('--cache', type=pathlib.Path, default=pathlib.Path('/tmp/swarmnet-opencv'),
                        help='folder of the pip-installed versions (default: %(default)s)')
    parser.add_argument('-k', dest='keyword', help='pytest -k expression')
    args = parser.parse_args()
    tests = args.tests or default_tests()
    outcomes = []
    for version in (v.strip() for v in args.opencv.split(',') if v.strip()):
        folder = opencv_folder(version, args.cache)
        outcomes.append(run_tests(version, folder, tests, args.keyword))
    print('\nsummary:')
    for passed, summary, seconds in outcomes:
        print(f'  {"ok  " if passed else "FAIL"} {summary} ({seconds:.0f} s)')
    sys.exit(0 if all(passed for passed, _, _ in outcomes) else 1)


if __name__ == '__main__':
    main()
