"""Benchmark of swarm_control's model: one acceleration evaluation, per N, and the cutoff.

Run from the repository root with the environment sourced:
    python bench/bench_control_model.py [--repeats 30]

Prints the median and the minimum time of one ``accelerations`` call for several N (all
pairs), the growth exponent fitted over the larger N, the cutoff variant at N = 10,000 (a
spread-out swarm, mean spacing the Morse equilibrium distance) with its error against the
exact sum, and the cost of one controller step (RK4 over one 20 Hz period, 21 robots).
Targets on a 2-core machine: N = 20 under 50 us, N = 1000 all pairs under 20 ms, N = 10,000
with the cutoff under 100 ms.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from swarm_control import control, model, units
from swarm_control.limits import Limits
from swarm_control.state_book import StateBook
from swarm_msgs_py.state_matrix import SiteStates

PARAMS = model.MorseParams()


def timings(function, repeats: int) -> tuple[float, float]:
    """Median and minimum wall time of ``function()`` over ``repeats`` calls after a warm-up, s.

    The machine is shared: the minimum is what the code costs, the median what it got.
    """
    function()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        samples.append(time.perf_counter() - start)
    return float(np.median(samples)), float(np.min(samples))


def swarm(n: int, rng: np.random.Generator, density: float = 0.25):
    """N robots uniform in a square holding ``density`` robots per square model unit."""
    side = math.sqrt(n / density)
    return rng.uniform(0.0, side, (n, 2)), rng.normal(0.0, 0.5, (n, 2))


def main() -> None:
    """Print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=30)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    leader = np.array([5.0, 5.0])
    print('swarm_control model: one accelerations() call, all pairs (median / min)')
    sizes = [20, 50, 100, 200, 500, 1000, 2000]
    results = []
    for n in sizes:
        x, v = swarm(n, rng)
        repeats = args.repeats if n <= 1000 else max(5, args.repeats // 5)
        seconds, best = timings(lambda: model.accelerations(x, v, leader, PARAMS), repeats)
        results.append(best)
        print(f'  N = {n:6d}: {seconds * 1e3:9.3f} / {best * 1e3:9.3f} ms  '
              f'({best * 1e6 / n:7.2f} us per robot)')
    large = [i for i, n in enumerate(sizes) if n >= 200]
    exponent = np.polyfit(np.log([sizes[i] for i in large]),
                          np.log([results[i] for i in large]), 1)[0]
    print(f'  growth exponent of the minima (N >= 200): {exponent:.2f}  (2 = all pairs)')
    print(f'  targets (minima): N=20 {results[0] * 1e6:.1f} us (< 50 us), '
          f'N=1000 {results[sizes.index(1000)] * 1e3:.2f} ms (< 20 ms)')

    n = 10_000
    spacing = 5.71  # the Morse equilibrium distance of two robots, model units
    x, v = swarm(n, rng, density=1.0 / spacing ** 2)
    side = math.sqrt(n) * spacing
    morse_only = PARAMS.replace(C0=0.0, Cl=0.0, beta=0.0)
    print(f'cutoff variant, N = {n} spread over {side:.0f} x {side:.0f} model units '
          f'(mean spacing {spacing} = the Morse equilibrium distance), cKDTree')
    start = time.perf_counter()
    exact = model.accelerations(x, v, leader, PARAMS)
    exact_s = time.perf_counter() - start
    exact_morse = np.hypot(*model.accelerations(x, v, None, morse_only).T)
    print(f'  all pairs (row blocks): {exact_s * 1e3:9.1f} ms')
    for cutoff in (24.0, 36.0, 60.0):
        seconds, best = timings(
            lambda: model.accelerations(x, v, leader, PARAMS, cutoff=cutoff),
            max(5, args.repeats // 3))
        error = np.hypot(*(model.accelerations(x, v, leader, PARAMS, cutoff=cutoff)
                           - exact).T)
        print(f'  cutoff {cutoff:4.0f}: {seconds * 1e3:6.1f} / {best * 1e3:6.1f} ms '
              f'(x{exact_s / best:5.1f} faster); error max {error.max():.3f}, '
              f'median {np.median(error):.3f} '
              f'(median Morse force {np.median(exact_morse):.3f}); bound per robot beyond the '
              f'cutoff {model.cutoff_force_bound(PARAMS, cutoff):.1e}')

    print('controller step: 10 + 10 robots + leader, RK4 over one 20 Hz period')
    ids = np.arange(11, dtype=np.int32)
    book = StateBook('ucla')
    positions = rng.uniform(0.5, 2.5, (21, 2))

    def site(name, rows, leader_id):
        return SiteStates.from_columns(
            site=name, seq=0, stamp_ns=0, frame_id='arena', ids=ids[:len(rows)],
            x=positions[rows, 0], y=positions[rows, 1], vx=np.zeros(len(rows)),
            vy=np.zeros(len(rows)), theta=np.zeros(len(rows)), leader_id=leader_id)

    book.update_local(site('ucla', list(range(11)), 0))
    book.update_remote(site('uc', list(range(11, 21)), -1))
    limits = Limits()
    scale_units = units.ModelScale()

    def controller_step():
        merged = book.merge(0, 1.0)
        control.follower_commands(merged, PARAMS, scale_units, 0.05, limits)

    seconds, best = timings(controller_step, args.repeats * 3)
    print(f'  merge + RK4 step + limits: {seconds * 1e3:.3f} / {best * 1e3:.3f} ms of a '
          '50 ms period')


if __name__ == '__main__':
    main()
