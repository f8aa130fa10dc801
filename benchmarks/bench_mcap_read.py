"""Reading recordings back: the verifying reader (every chunk's CRC, message indexes, write order,
duplicates) against mcap's own StreamReader (no CRC check), side by side on one file in one run.

Target: verification costs replay no more than mcap's reader takes (ratio ≤ 1.2).

    .venv/bin/python benchmarks/bench_mcap_read.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.records import Message
from mcap.stream_reader import StreamReader

from quasirigid_sim import SimParameters, simulate
from quasirigid_sim.telemetry.mcap_read import McapScan, read_run
from quasirigid_sim.telemetry.recording import write_trajectory


def _scan(path: Path) -> int:
    return sum(1 for _ in McapScan(path).iter_messages())


def _stream_reader(path: Path) -> int:
    with open(path, "rb") as fh:
        return sum(1 for r in StreamReader(fh).records if isinstance(r, Message))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "case_e_300.mcap"
        traj = simulate(SimParameters(initial_rotvec=[np.pi / 2, 0, 0.01], d=0.1, gamma=0.05), 300.0, 0.01).trajectory
        count = write_trajectory(path, traj, [])
        size = path.stat().st_size
        times: dict[str, list[float]] = {"McapScan (verifying)": [], "mcap StreamReader": [], "read_run": []}
        for _ in range(args.repeats):   # interleaved, so load on the machine hits both alike
            for name, read in (("McapScan (verifying)", _scan), ("mcap StreamReader", _stream_reader),
                               ("read_run", lambda p: len(read_run(p)[0]))):
                t0 = time.perf_counter()
                n = read(path)
                times[name].append(time.perf_counter() - t0)
                assert name == "read_run" or n == count, (name, n, count)
    best = {name: min(t) for name, t in times.items()}
    print(f"{count} messages, {size / 1e6:.1f} MB "
          f"(300 time units at 100 Hz), best of {args.repeats}:")
    for name, t in best.items():
        print(f"  {name:22s} {t:6.2f} s")
    ratio = best["McapScan (verifying)"] / best["mcap StreamReader"]
    print(f"  verifying / mcap's reader: {ratio:.2f}  (target ≤ 1.2 -> {'met' if ratio <= 1.2 else 'MISSED'})")


if __name__ == "__main__":
    main()
