"""Benchmark of swarm_experiments' recording and analysis paths; prints its figures.

  python bench/bench_experiments_bag.py        (from the repo root, scripts/env.sh sourced)

* write: raw CDR StateMatrix messages (21 robots, as the recorder gets them from a raw=True
  subscription) into a rosbag2 bag, MCAP against sqlite3, messages per second;
* read: the same bag read back and deserialized (what analyze does), messages per second;
* analyze: the whole analysis (bags, CSVs, metrics, three figures) of a synthetic 60 s
  two-site run at 20 Hz, seconds.

The recorder needs 20 Hz x a few topics per site; the ratios say how much headroom that is.
"""

from __future__ import annotations

import pathlib
import tempfile
import time

import numpy as np
from swarm_experiments.analyze import analyze
from swarm_experiments.bag import (BagWriter, build_typestore, installed_msg_dirs,
                                   read_messages, TopicQos)

STATE = 'swarm_msgs/msg/StateMatrix'
TYPESTORE = build_typestore(installed_msg_dirs())
T = TYPESTORE.types


def matrix(site: str, seq: int, ns: int, ids: list[int], leader: int = -1) -> object:
    """Return a StateMatrix (rosbags class) of random states."""
    rng = np.random.default_rng(seq)
    n = len(ids)
    sec, nanosec = divmod(ns, 10**9)
    header = T['std_msgs/msg/Header'](
        stamp=T['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec), frame_id='arena')
    return T[STATE](header=header, site=site, seq=seq, leader_id=leader,
                    ids=np.asarray(ids, dtype=np.int32), x=rng.uniform(0, 3, n),
                    y=rng.uniform(0, 3, n), vx=rng.normal(0, 0.1, n), vy=rng.normal(0, 0.1, n),
                    theta=np.zeros(n))


def bench_write(directory: pathlib.Path, storage: str, raws: list[bytes]) -> float:
    """Write ``raws`` into a new bag; return messages per second."""
    start = time.perf_counter()
    with BagWriter(directory / storage, TYPESTORE, storage=storage) as bag:
        bag.add_topic('/ucla/states', STATE, [TopicQos()])
        for k, raw in enumerate(raws):
            bag.write('/ucla/states', k * 50_000_000, raw)
    return len(raws) / (time.perf_counter() - start)


def bench_read(path: pathlib.Path) -> float:
    """Read and deserialize a bag; return messages per second."""
    start = time.perf_counter()
    count = sum(1 for _ in read_messages(path))
    return count / (time.perf_counter() - start)


def synthetic_run(run: pathlib.Path, seconds: float = 60.0, rate_hz: float = 20.0) -> None:
    """Write a two-site run folder (bags and link CSVs) of ``seconds`` at ``rate_hz``."""
    steps = int(seconds * rate_hz)
    period = int(1e9 / rate_hz)
    (run / 'links').mkdir(parents=True)
    for site, peer, ids, leader in (('ucla', 'uc', list(range(11)), 0),
                                    ('uc', 'ucla', list(range(101, 111)), -1)):
        peer_ids = list(range(101, 111)) if site == 'ucla' else list(range(11))
        with BagWriter(run / 'bags' / site, TYPESTORE) as bag:
            bag.add_topic(f'/{site}/states', STATE)
            bag.add_topic(f'/{site}/remote/states', STATE)
            for k in range(steps):
                bag.write(f'/{site}/states', k * period, TYPESTORE.serialize_cdr(
                    matrix(site, k, k * period, ids, leader), STATE))
                bag.write(f'/{site}/remote/states', k * period + 1_000_000,
                          TYPESTORE.serialize_cdr(matrix(peer, k, k * period, peer_ids,
                                                         0 if peer == 'ucla' else -1), STATE))
        rows = ['seq,send_ns,recv_ns,stamp_ns,delay_s,publish_delay_s,rtt_s,clock_offset_s,'
                'connected_epoch']
        rows += [f'{k},{k * period},{k * period + 10**6},{k * period},0.001,0.0,0.002,0.0,1'
                 for k in range(steps)]
        (run / 'links' / f'link_{site}_from_{peer}.csv').write_text('\n'.join(rows) + '\n')


def main() -> None:
    """Run the benchmarks and print their figures."""
    count = 5000
    raws = [bytes(TYPESTORE.serialize_cdr(matrix('ucla', k, k, list(range(21)), 0), STATE))
            for k in range(count)]
    with tempfile.TemporaryDirectory() as tmp:
        directory = pathlib.Path(tmp)
        write = {storage: bench_write(directory, storage, raws)
                 for storage in ('mcap', 'sqlite3')}
        read = {storage: bench_read(directory / storage) for storage in write}
        print(f'bench_experiments_bag: {count} StateMatrix of 21 robots ({len(raws[0])} B each)')
        for storage in write:
            print(f'  {storage:8s} write {write[storage]:9.0f} msg/s   read+deserialize '
                  f'{read[storage]:8.0f} msg/s')
        print(f'  mcap/sqlite3 write ratio {write["mcap"] / write["sqlite3"]:.2f}, '
              f'read ratio {read["mcap"] / read["sqlite3"]:.2f}')
        need = 20 * 10  # 20 Hz x about ten topics of one site
        print(f"  headroom over a site's ~{need} msg/s: mcap write x{write['mcap'] / need:.0f}")
        run = directory / 'run'
        synthetic_run(run)
        start = time.perf_counter()
        summary = analyze(run)
        elapsed = time.perf_counter() - start
        print(f'  analyze of a 60 s two-site run (2 x 2400 matrices, 2 x 1200 CSV rows): '
              f'{elapsed:.2f} s, {len(summary["figures"])} figures')


if __name__ == '__main__':
    main()
