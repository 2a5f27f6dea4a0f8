"""Mutation score of the pure cores: mutmut over a scratch copy, per module and per package.

Run from the repository root with the environment sourced (mutmut from requirements/dev.txt):
    nice -n 10 python bench/bench_mutation.py [--only model accounting ...] [--resume]
                                              [--functions '*x__solve*' ...]

Each target is one pure module with the test files that exercise it, so a run is bounded:
mutmut copies the package into ``<work>/<target>/mutants``, mutates that module (or only the
functions matching the target's patterns), runs the selected tests against each mutant (only
those that call the mutated function) and records killed and surviving mutants. The source tree
is never touched. Prints each target's score (killed, timeouts and type-check catches over all
checked mutants; a mutant no test reaches counts as surviving), then the score per package,
and writes the surviving mutants' diffs to ``<work>/<target>/survivors.txt``.

The targets named first are the ones issue 20 asks about (model, accounting, CDR check,
detection refinement, safety filter); the rest are the other pure cores.
"""

from __future__ import annotations

import argparse
import ast
from collections import Counter
import configparser
import dataclasses
from dataclasses import dataclass
import difflib
import fnmatch
import json
import os
from pathlib import Path
import shutil
import subprocess
import sys
import time

ROOT = Path(__file__).resolve().parent.parent
# mutmut's exit codes per mutant (mutmut.stats.status_by_exit_code), folded into three.
KILLED = {1: 'killed', 3: 'killed', 36: 'timeout', -24: 'timeout', 24: 'timeout',
          152: 'timeout', 255: 'timeout', 37: 'type check', -11: 'crash', -9: 'crash'}
SURVIVED = {0: 'survived', 5: 'no tests', 33: 'no tests'}


@dataclass(frozen=True)
class Target:
    """One pure module, the tests that exercise it and optionally some of its functions."""

    name: str
    package: str  # Folder under src/.
    module: str  # Path inside the package folder.
    tests: tuple[str, ...]
    functions: tuple[str, ...] = ()  # mutmut name globs; empty: the whole module.

    @property
    def dotted(self) -> str:
        """Return the module's import name."""
        return self.module.removesuffix('.py').replace('/', '.')


TARGETS = (
    Target('model', 'swarm_control', 'swarm_control/model.py',
           ('test/test_model.py', 'test/test_model_mutants.py')),
    Target('accounting', 'swarm_bridge', 'swarm_bridge/accounting.py',
           ('test/test_accounting.py', 'test/test_accounting_mutants.py')),
    Target('cdr', 'swarm_msgs', 'swarm_msgs_py/cdr.py',
           ('test/test_cdr.py', 'test/test_cdr_mutants.py')),
    Target('refinement', 'overhead_tracker', 'overhead_tracker/detection.py',
           ('test/test_detection.py', 'test/test_refinement_mutants.py'),
           ('*xǁEdgeRefinerǁ*', '*x__fit_lines__*')),
    Target('safety', 'swarm_control', 'swarm_control/safety.py',
           ('test/test_safety.py', 'test/test_safety_mutants.py')),
    Target('safety_cars', 'swarm_control', 'swarm_control/safety_cars.py',
           ('test/test_safety.py',)),
    Target('limits', 'swarm_control', 'swarm_control/limits.py', ('test/test_limits.py',)),
    Target('plausibility', 'swarm_control', 'swarm_control/plausibility.py',
           ('test/test_plausibility.py',)),
    Target('state_book', 'swarm_control', 'swarm_control/state_book.py',
           ('test/test_state_book.py',)),
    Target('protocol', 'swarm_bridge', 'swarm_bridge/protocol.py', ('test/test_protocol.py',)),
    Target('angles', 'swarm_msgs', 'swarm_msgs_py/angles.py', ('test/test_angles.py',)),
    Target('kinematics', 'swarm_msgs', 'swarm_msgs_py/kinematics.py',
           ('test/test_kinematics.py',)),
    Target('state_matrix', 'swarm_msgs', 'swarm_msgs_py/state_matrix.py',
           ('test/test_state_matrix.py',)),
    Target('filtering', 'overhead_tracker', 'overhead_tracker/filtering.py',
           ('test/test_filtering.py',)),
)


def prepare(target: Target, work: Path, resume: bool) -> Path:
    """Copy the target's package to a scratch folder with mutmut's configuration; return it."""
    scratch = work / target.name
    if scratch.exists() and not resume:
        shutil.rmtree(scratch)
    if not scratch.exists():
        shutil.copytree(ROOT / 'src' / target.package, scratch,
                        ignore=shutil.ignore_patterns('__pycache__', '*.egg-info', 'mutants'))
    tests = [test for test in target.tests if (scratch / test).exists()]
    config = configparser.ConfigParser()
    config.read(scratch / 'setup.cfg')
    config['mutmut'] = {
        'source_paths': target.module.split('/')[0],
        'only_mutate': target.module,
        'tests_dir': '\n'.join(tests),
        'pytest_add_cli_args': '-p\nno:cacheprovider\n-q',
        'use_git_change_detection': 'False',
        # A shared, loaded machine stretches a test run several times over: a slow mutant must
        # not be counted a kill (a timeout) for that alone.
        'timeout_multiplier': '50.0',
        'timeout_constant': '30.0',
    }
    with (scratch / 'setup.cfg').open('w') as out:
        config.write(out)
    return scratch


def mutmut_env() -> dict[str, str]:
    """Return the environment for mutmut; MUTMUT_PATH may name a private install folder."""
    env = dict(os.environ)
    extra = env.get('MUTMUT_PATH')
    if extra:
        env['PYTHONPATH'] = os.pathsep.join(filter(None, [extra, env.get('PYTHONPATH')]))
    return env


def refresh_tests(target: Target, scratch: Path) -> None:
    """Copy the package's tests into the scratch copy again (new tests for a recheck)."""
    # Which tests reach which function is measured again, the new tests included.
    (scratch / 'mutants' / 'mutmut-stats.json').unlink(missing_ok=True)
    for copy in (scratch / 'test', scratch / 'mutants' / 'test'):
        if copy.exists():
            shutil.copytree(ROOT / 'src' / target.package / 'test', copy, dirs_exist_ok=True,
                            ignore=shutil.ignore_patterns('__pycache__'))


def run(target: Target, scratch: Path, max_children: int | None, log: Path,
        names: list[str]) -> float:
    """Run mutmut on the target (or only the named mutants); return its wall time, s."""
    command = [sys.executable, '-m', 'mutmut', 'run']
    if max_children:
        command += ['--max-children', str(max_children)]
    command += names or [f'{target.dotted}.{pattern}' for pattern in target.functions]
    start = time.monotonic()
    with log.open('w') as out:
        subprocess.run(command, cwd=scratch, env=mutmut_env(), stdout=out,
                       stderr=subprocess.STDOUT, check=False)
    return time.monotonic() - start


def outcomes(target: Target, scratch: Path) -> dict[str, str]:
    """Return each checked mutant's outcome: killed/timeout/type check/survived/no tests."""
    meta = scratch / 'mutants' / (target.module + '.meta')
    if not meta.exists():
        return {}
    codes = json.loads(meta.read_text())['exit_code_by_key']
    selected = {}
    for key, code in codes.items():
        if target.functions and not any(fnmatch.fnmatchcase(key, f'{target.dotted}.{pattern}')
                                        for pattern in target.functions):
            continue
        if code is None:
            continue  # Not run (outside the selection, or the run was cut short).
        selected[key] = KILLED.get(code) or SURVIVED.get(code) or f'suspicious ({code})'
    return selected


def _functions(source: str) -> dict[str, list[str]]:
    """Return every function's source lines by name (mutmut's copies are named apart)."""
    lines = source.splitlines()
    return {node.name: lines[node.lineno - 1:node.end_lineno]
            for node in ast.walk(ast.parse(source))
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))}


def write_survivors(target: Target, scratch: Path, survivors: list[str]) -> Path:
    """Write each surviving mutant's diff to survivors.txt; return its path.

    Read from mutmut's mutated copy (each mutant is a function ``<name>__mutmut_<k>`` beside
    ``<name>__mutmut_orig``), which is much faster than ``mutmut show`` per mutant.
    """
    functions = _functions((scratch / 'mutants' / target.module).read_text())
    path = scratch / 'survivors.txt'
    with path.open('w') as out:
        for key in survivors:
            name = key.rsplit('.', 1)[1]
            mutant = functions.get(name)
            original_name = name.rsplit('__mutmut_', 1)[0] + '__mutmut_orig'
            original = functions.get(original_name)
            out.write(f'## {key}\n')
            if not mutant or not original:
                out.write('   (source not found: mutmut show names it)\n')
                continue
            # The def lines differ by the name only, unless a default value was mutated.
            mutant = [mutant[0].replace(name, original_name, 1), *mutant[1:]]
            for line in difflib.unified_diff(original, mutant, lineterm='', n=0):
                if line.startswith(('+', '-')) and not line.startswith(('+++', '---')):
                    out.write(f'   {line.strip()}\n')
    return path


def score(counts: Counter[str]) -> tuple[int, int, float]:
    """Return killed, checked and the score in percent (nan when nothing was checked)."""
    checked = sum(counts.values())
    killed = sum(n for status, n in counts.items()
                 if status in set(KILLED.values()) or status.startswith('suspicious'))
    return killed, checked, 100.0 * killed / checked if checked else float('nan')


def main() -> None:
    """Run the selected targets and print the scores."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--only', nargs='*', default=None,
                        help=f'targets to run (default all): {" ".join(t.name for t in TARGETS)}')
    parser.add_argument('--work', type=Path, default=Path('/tmp/swarmnet-mutation'),
                        help='scratch folder for the copies and mutmut state')
    parser.add_argument('--resume', action='store_true',
                        help='keep the scratch copies and mutmut results of an earlier run')
    parser.add_argument('--recheck', action='store_true',
                        help='copy the tests again and rerun only the earlier survivors')
    parser.add_argument('--report-only', action='store_true',
                        help='print the scores of an earlier run without running mutmut')
    parser.add_argument('--functions', nargs='*', default=None,
                        help="mutmut name globs (e.g. '*x__solve*') in place of each chosen "
                        "target's own: only those functions' mutants")
    parser.add_argument('--max-children', type=int, default=None,
                        help='parallel mutants (default: the number of CPUs)')
    arguments = parser.parse_args()
    names = set(arguments.only) if arguments.only else {t.name for t in TARGETS}
    unknown = names - {t.name for t in TARGETS}
    if unknown:
        parser.error(f'unknown targets: {sorted(unknown)}')
    arguments.work.mkdir(parents=True, exist_ok=True)
    by_package: dict[str, Counter[str]] = {}
    order = arguments.only or [t.name for t in TARGETS]
    chosen = sorted((t for t in TARGETS if t.name in names), key=lambda t: order.index(t.name))
    if arguments.functions:
        chosen = [dataclasses.replace(t, functions=tuple(arguments.functions)) for t in chosen]
    for target in chosen:
        scratch = arguments.work / target.name
        wall_s = 0.0
        if not arguments.report_only:
            again = []
            if arguments.recheck:
                again = [key for key, status in outcomes(target, scratch).items()
                         if status in SURVIVED.values()]
                refresh_tests(target, scratch)
            scratch = prepare(target, arguments.work, arguments.resume or arguments.recheck)
            if again or not arguments.recheck:
                wall_s = run(target, scratch, arguments.max_children, scratch / 'mutmut.log',
                             again)
        results = outcomes(target, scratch)
        counts = Counter(results.values())
        by_package.setdefault(target.package, Counter()).update(counts)
        killed, checked, percent = score(counts)
        survivors = sorted(key for key, status in results.items() if status in SURVIVED.values())
        detail = ', '.join(f'{n} {status}' for status, n in sorted(counts.items()))
        print(f'{target.name:13s} {target.package}/{target.module}: {percent:5.1f} % '
              f'({killed}/{checked}; {detail}) in {wall_s:.0f} s', flush=True)
        if survivors and not arguments.report_only:
            print(f'  survivors: {write_survivors(target, scratch, survivors)}', flush=True)
    print('per package:')
    for package, counts in by_package.items():
        killed, checked, percent = score(counts)
        print(f'  {package:17s} {percent:5.1f} % ({killed}/{checked})')


if __name__ == '__main__':
    main()
