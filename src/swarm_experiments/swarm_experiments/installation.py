"""Where swarmnet's packages are installed, and the command that runs one of their executables.

Pure module (no rclpy). On a full ROS 2 install (a ``ros2`` CLI on PATH) every executable runs
as ``ros2 run <pkg> <exe>``; otherwise as ``<prefix>/lib/<pkg>/<exe>``, the prefix found on
AMENT_PREFIX_PATH as ``ament_index`` would (the first holding ``share/<pkg>/package.xml``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
import os
import pathlib
import shutil

from swarm_experiments.errors import PlanError


@dataclass(frozen=True)
class Installation:
    """Where the packages are installed, and whether a ``ros2`` CLI runs their executables.

    Attributes:
        prefixes: AMENT_PREFIX_PATH, in order.
        ros2: Whether ``ros2`` is on PATH (then every executable goes through ``ros2 run``).

    """

    prefixes: tuple[pathlib.Path, ...]
    ros2: bool

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> Installation:
        """Read AMENT_PREFIX_PATH and PATH from ``env`` (default: this process's)."""
        env = os.environ if env is None else env
        prefixes = tuple(pathlib.Path(p) for p in env.get('AMENT_PREFIX_PATH', '').split(':')
                         if p)
        return cls(prefixes, shutil.which('ros2', path=env.get('PATH', '')) is not None)

    def prefix(self, package: str) -> pathlib.Path:
        """Return the prefix ``package`` is installed in; raise PlanError if none has it."""
        for prefix in self.prefixes:
            if (prefix / 'share' / package / 'package.xml').is_file():
                return prefix
        raise PlanError(f'package {package} is not installed (run scripts/setup.sh)')

    def command(self, package: str, executable: str) -> tuple[str, ...]:
        """Return the command that runs ``executable`` of ``package``."""
        if self.ros2:
            return ('ros2', 'run', package, executable)
        return (str(self.prefix(package) / 'lib' / package / executable),)

    def params_file(self, package: str, config: str) -> pathlib.Path | None:
        """Return ``share/<package>/config/<config>.yaml`` if the package installs it."""
        path = self.prefix(package) / 'share' / package / 'config' / f'{config}.yaml'
        return path if path.is_file() else None
