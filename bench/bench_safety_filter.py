"""Benchmark of swarm_control's safety filter: time per ``filter_velocities`` call.

Run from the repository root with the environment sourced:
    python bench/bench_safety_filter.py [--steps 500]

For 10 and 20 robots (micro-car bodies, 3 m x 3 m arena, 0.3 m/s, 50 Hz), two closed loops
with the filter in the loop (single integrators, Euler at the filter's period):

- ``spread``: a swarm at about its model spacing (0.3 m grid) drifting with noise, the
  controller's usual case (few constraints near binding);
- ``packed``: every robot driven at the arena's centre, so all press against each other
  (the worst case: one group of linked constraints, many active).

Prints the median, 99th percentile and maximum time per call, and the mean number of robots
changed per call. The budget at 50 Hz is 20 ms per period.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from swarm_control.safety import body_radius, filter_velocities, SafetySettings

RATE_HZ = 50.0
SETTINGS = SafetySettings(margin_m=0.02, gamma=5.0, max_speed_mps=0.3)


def run(count: int, case: str, steps: int, seed: int = 1) -> tuple[np.ndarray, float]:
    """Run one closed loop; return the per-call times (s) and the mean robots changed."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(count)))
    grid = np.array([[0.9 + 0.3 * (k % side), 0.9 + 0.3 * (k // side)] for k in range(count)])
    x = grid + rng.uniform(-0.03, 0.03, grid.shape)
    radii = np.full(count, body_radius('microcar', 0.0))
    ids = np.arange(count)
    drift = np.array([0.1, 0.05])
    times = []
    changed = 0
    for _ in range(steps):
        if case == 'packed':
            desired = 1.0 * (np.array([1.5, 1.5]) - x)
        else:
            desired = drift + rng.normal(0.0, 0.08, x.shape)
        start = time.perf_counter()
        result = filter_velocities(ids, x, radii, desired, SETTINGS)
        times.append(time.perf_counter() - start)
        changed += len(result.interventions)
        x = x + result.velocities / RATE_HZ
        if case == 'spread' and (x[:, 0].max() > 2.7 or x[:, 1].max() > 2.7):
            drift = -drift
    return np.array(times), changed / steps


def main() -> None:
    """Print the timings."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--steps', type=int, default=500, help='filter calls per run')
    arguments = parser.parse_args()
    print(f'{"robots":>6} {"case":>7} {"median ms":>10} {"p99 ms":>8} {"max ms":>8} '
          f'{"changed/call":>13}')
    for count in (10, 20):
        for case in ('spread', 'packed'):
            times, changed = run(count, case, arguments.steps)
            print(f'{count:6d} {case:>7} {np.median(times) * 1e3:10.3f} '
                  f'{np.percentile(times, 99) * 1e3:8.3f} {times.max() * 1e3:8.3f} '
                  f'{changed:13.1f}')


if __name__ == '__main__':
    main()
