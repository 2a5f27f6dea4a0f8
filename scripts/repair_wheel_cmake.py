#!/usr/bin/env python3
"""Point the ROS wheels' CMake exports at this venv's Python and numpy include directories.

The PyPI wheels were built under /opt/python/cp311-cp311 and their
``share/*/cmake/export_*__rosidl_generator_pyExport.cmake`` files name that machine's include
paths, so building an interface package against them fails at CMake generate. Idempotent.
Usage: repair_wheel_cmake.py VENV
"""

from __future__ import annotations

import pathlib
import re
import sys
import sysconfig

import numpy


def main(argv: list[str]) -> int:
    """Rewrite the exports under ``argv[1]``/share; print how many files changed."""
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    share = pathlib.Path(argv[1]) / 'share'
    python_include = sysconfig.get_paths()['include']
    numpy_include = numpy.get_include()
    patterns = (
        (re.compile(r'/opt/python/cp\d+-cp\d+/lib/python3\.\d+/site-packages/numpy/_core/include'),
         numpy_include),
        (re.compile(r'/opt/python/cp\d+-cp\d+/include/python3\.\d+'), python_include),
    )
    changed = 0
    for path in share.glob('*/cmake/*.cmake'):
        text = path.read_text()
        new = text
        for pattern, replacement in patterns:
            new = pattern.sub(replacement, new)
        if new != text:
            path.write_text(new)
            changed += 1
    print(f'repair_wheel_cmake: {changed} CMake files repaired under {share}')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
