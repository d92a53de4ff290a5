"""Per-step cost of saturating creep on the 3D arch: the nonlinear contact step vs rigid llm vs coupled.

What it measures
----------------
``scenarios/arch-bridge-8-cars.toml`` (eight car3d trailers, 96 constrained contacts, 300 km/h,
full FE arch) with ``run.duration = --duration``, four cases interleaved ``--repeats`` times after a
warm-up run of each:

- ``rigid``: llm with rigid contact, vertical and lateral (``contact.vertical = "rigid"``,
  ``contact.lateral = "rigid"``): one Cholesky solve of the 96 x 96 interface system per step;
- ``linear``: llm with Hertz contact and today's linear creep (``saturation = "none"``): creep in
  the vehicles' matrices, the Hertz Newton on the 96 contacts;
- ``she``: llm with Hertz contact and Shen-Hedrick-Elkins creep (the creep forces are interface
  unknowns: one semismooth Newton on 96 contact and 128 creep unknowns, LU per iteration);
- ``coupled``: the coupled baseline with the same Hertz and Shen-Hedrick-Elkins laws (Newton on the
  global displacements).

Printed ratios (medians, mins and paired medians of ``time_per_step_us``): she/rigid (the target of
issue 20: <= 2), she/linear, coupled/she (target >= 10). Timings include the per-step history
recording.

Usage
-----
    python benchmarks/bench_creep.py                 # 0.2 s simulated, 2 repeats
    python benchmarks/bench_creep.py --quick         # smoke test: 0.01 s, 1 repeat
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from common import add_common_arguments, environment, ratio_text, ratios, timed_run, write_json

from railvbi.scenario.load import load_scenario

SCENARIO = Path(__file__).resolve().parent.parent / "scenarios" / "arch-bridge-8-cars.toml"
CASES = {
    "rigid": (["contact.vertical=rigid", "contact.lateral=rigid"], "llm"),
    "linear": (["contact.saturation=none"], "llm"),
    "she": (["contact.saturation=shen-hedrick-elkins"], "llm"),
    "coupled": (["contact.saturation=shen-hedrick-elkins"], "coupled"),
}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=0.2, help="simulated time [s] (default 0.2)")
    add_common_arguments(p, "0.01 s, 1 repeat", repeats=2)
    args = p.parse_args(argv)
    duration, repeats = (0.01, 1) if args.quick else (args.duration, args.repeats)
    scenarios = {
        name: (load_scenario(SCENARIO, [*over, f"run.duration={duration}"]), solver)
        for name, (over, solver) in CASES.items()
    }
    for sc, solver in scenarios.values():  # warm-up
        timed_run(sc, solver)
    times: dict[str, list[float]] = {name: [] for name in CASES}
    names = list(CASES)
    for r in range(repeats):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            sc, solver = scenarios[name]
            times[name].append(timed_run(sc, solver).summary["time_per_step_us"])
    print(f"arch, 8 car3d, {duration:g} s simulated, {repeats} repeat(s); time per step [us]")
    for name in names:
        print(f"  {name:8s} median {statistics.median(times[name]):10.1f}  min {min(times[name]):10.1f}")
    result = {"environment": environment(), "duration_s": duration, "times_us": times}
    for a, b in (("she", "rigid"), ("she", "linear"), ("coupled", "she")):
        r = ratios(times, a, b)
        result[f"{a}/{b}"] = r
        print(f"  {a}/{b}: {ratio_text(r)}")
    write_json(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
