"""Speed of the canonical table IO: write and read a 100,000-turn dataset as CSV and JSONL.

Run: ``.venv/bin/python benchmarks/data_io.py [N_TURNS]``. Goal: reading 100k turns (with full
validation) in a couple of seconds on one core. CPU time is printed beside wall time because
wall time is meaningless on a loaded machine.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hibridge.data.io import read_dataset, write_dataset
from hibridge.data.schema import Conversation, Dataset, Turn
from hibridge.taxonomy import FINE_ACTS


def make(n_turns: int, seed: int = 0, per_conv: int = 40) -> Dataset:
    rng = np.random.default_rng(seed)
    people = ["robot", "Ann", "Bob", "Cid"]
    convs = []
    for c in range(n_turns // per_conv):
        turns, clock = [], 0.0
        for t in range(per_conv):
            s = int(rng.integers(4))
            a = int(rng.integers(5))
            addr = None if a == 4 else ("ALL" if a == s else people[a])
            start = clock + float(rng.exponential(0.5))
            end = start + float(rng.uniform(0.3, 5))
            clock = end
            turns.append(Turn(t + 1, people[s], addr, FINE_ACTS[int(rng.integers(11))],
                              round(start, 3), round(end, 3), "some words said here"))
        convs.append(Conversation(f"conv{c:05d}", turns))
    return Dataset(convs)


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 100_000
    ds = make(n)
    with tempfile.TemporaryDirectory() as tmp:
        for suffix in (".csv", ".jsonl"):
            p = Path(tmp) / f"bench{suffix}"
            t0 = time.perf_counter()
            write_dataset(ds, p)
            t1, c1 = time.perf_counter(), time.process_time()
            back = read_dataset(p)
            t2, c2 = time.perf_counter(), time.process_time()
            assert back.n_turns == ds.n_turns
            print(f"{suffix[1:]:>5}: {ds.n_turns} turns  write {t1 - t0:.2f} s  "
                  f"read+validate {t2 - t1:.2f} s wall, {c2 - c1:.2f} s CPU  "
                  f"({ds.n_turns / (c2 - c1):,.0f} turns per CPU second)  "
                  f"{p.stat().st_size / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
