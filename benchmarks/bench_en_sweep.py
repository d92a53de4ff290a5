"""The EN sweep as a user runs it, whole process timed: `railvbi sweep
scenarios/hslm-20m-simply-supported.toml --trains HSLM-A --speeds 120:420:5 --engine fast
--set run.dt=auto` (610 analyses at the step the rule chooses, envelopes over the whole deck,
report.html and report.pdf) with --jobs 1 and --jobs 2, interleaved. Prints the wall times, the
ratio jobs 1 / jobs 2 and the issue's target (<= 2.5 s with --jobs 2, and --jobs 2 faster than
one job). ``--quick``: two trains, seven speeds.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import add_common_arguments, environment, write_json

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "hslm-20m-simply-supported.toml"


def timed(jobs: int, trains: str, speeds: str, out: Path) -> float:
    cmd = [sys.executable, "-m", "railvbi", "sweep", str(SCENARIO), "--trains", trains]
    cmd += ["--speeds", speeds, "--engine", "fast", "--set", "run.dt=auto", "--jobs", str(jobs)]
    cmd += ["--out", str(out), "--restart"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, timeout=900)
    return time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    add_common_arguments(p, "two trains, seven speeds, one repeat", repeats=3)
    args = p.parse_args()
    trains, speeds = ("HSLM-A1,HSLM-A2", "120:420:50") if args.quick else ("HSLM-A", "120:420:5")
    repeats = 1 if args.quick else args.repeats
    times: dict[int, list[float]] = {1: [], 2: []}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            for jobs in (1, 2):
                times[jobs].append(timed(jobs, trains, speeds, Path(tmp) / f"j{jobs}"))
    med = {j: statistics.median(t) for j, t in times.items()}
    print(f"sweep {trains} x {speeds} km/h, fast engine, dt = auto, whole deck, whole process:")
    for j in (1, 2):
        print(f"  --jobs {j}: median {med[j]:.2f} s of {', '.join(f'{t:.2f}' for t in times[j])}")
    print(f"ratio jobs 1 / jobs 2: {med[1] / med[2]:.2f} (target: > 1, and jobs 2 <= 2.5 s)")
    write_json(args.json, {"environment": environment(), "times_s": times, "median_s": med})


if __name__ == "__main__":
    main()
