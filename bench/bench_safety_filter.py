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

``--cars``: the same loops for ``certify_car_speeds`` (micro-car geometry, reverse allowed):
rear-axle cars on the heading law (speed |v| along the heading, yaw rate 3 rad/s per rad of
error within the 0.137 m turning radius), and the smallest body-circle gap seen.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from swarm_control.safety import body_radius, filter_velocities, SafetySettings
from swarm_control.safety_cars import CARS, certify_car_speeds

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


def run_cars(count: int, case: str, steps: int, seed: int = 1) -> tuple[np.ndarray, float,
                                                                       float]:
    """Run one closed loop of cars; return the per-call times, robots changed, smallest gap."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(count)))
    x = np.array([[0.9 + 0.3 * (k % side), 0.9 + 0.3 * (k // side)] for k in range(count)])
    x += rng.uniform(-0.03, 0.03, x.shape)
    theta = rng.uniform(-math.pi, math.pi, count)
    geometry = CARS['microcar']
    radii = np.full(count, body_radius('microcar', 0.0))
    ids = np.arange(count)
    times, changed, smallest = [], 0, math.inf
    first, second = np.triu_indices(count, k=1)
    for _ in range(steps):
        centres = x + geometry.offset_m * np.column_stack((np.cos(theta), np.sin(theta)))
        if case == 'packed':
            desired = 1.0 * (np.array([1.5, 1.5]) - centres)
        else:
            desired = np.array([0.1, 0.05]) + rng.normal(0.0, 0.08, x.shape)
        start = time.perf_counter()
        result = certify_car_speeds(ids, x, theta, radii, desired, SETTINGS, reverse=True,
                                    geometry=geometry)
        times.append(time.perf_counter() - start)
        changed += len(result.interventions)
        smallest = min(smallest, float((np.hypot(*(centres[first] - centres[second]).T)
                                        - 2 * radii[0]).min()))
        for k, (vx, vy) in enumerate(result.velocities):
            speed = math.hypot(vx, vy)
            if speed == 0.0:
                continue
            error = math.remainder(math.atan2(vy, vx) - theta[k], 2 * math.pi)
            forward = speed
            if math.cos(error) < 0.0:
                forward, error = -speed, math.remainder(error + math.pi, 2 * math.pi)
            turn = float(np.clip(3.0 * error, -speed / 0.137, speed / 0.137))
            x[k] += forward / RATE_HZ * np.array([math.cos(theta[k]), math.sin(theta[k])])
            theta[k] += turn / RATE_HZ
    return np.array(times), changed / steps, smallest


def main() -> None:
    """Print the timings."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--steps', type=int, default=500, help='filter calls per run')
    parser.add_argument('--cars', action='store_true', help='certify_car_speeds instead')
    arguments = parser.parse_args()
    if arguments.cars:
        print(f'{"cars":>6} {"case":>7} {"median ms":>10} {"p99 ms":>8} {"max ms":>8} '
              f'{"changed/call":>13} {"min gap mm":>11}')
        for count in (10, 20):
            for case in ('spread', 'packed'):
                times, changed, gap = run_cars(count, case, arguments.steps)
                print(f'{count:6d} {case:>7} {np.median(times) * 1e3:10.3f} '
                      f'{np.percentile(times, 99) * 1e3:8.3f} {times.max() * 1e3:8.3f} '
                      f'{changed:13.1f} {gap * 1e3:11.1f}')
        return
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
