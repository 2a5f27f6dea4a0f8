"""One reader for the YAML files people write: arenas, calibrations, intrinsics, scenarios.

Pure module (PyYAML). Each package raises its own error class, with the same two messages:
the file cannot be read (with the OS's reason), or it is not valid YAML (with the parser's).
"""

from __future__ import annotations

import pathlib
from typing import Any

import yaml


def read_yaml(path: str | pathlib.Path, what: str, error: type[Exception]) -> Any:
    """Return the document of the YAML file ``path``; raise ``error`` naming ``what`` and it.

    Args:
        path: The file.
        what: What the file is, for the messages (e.g. ``'arena file'``).
        error: The exception class to raise (the caller package's).

    Raises:
        error: The file cannot be read, or is not valid YAML.

    """
    file = pathlib.Path(path)
    try:
        text = file.read_text(encoding='utf-8')
    except OSError as exc:
        raise error(f'cannot read {what} {file}: {exc.strerror}') from exc
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise error(f'{what} {file} is not valid YAML: {exc}') from exc
