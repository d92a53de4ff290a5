"""Per-step cost of the three interaction solvers (llm, coupled, iterative), side by side.

What it measures
----------------
The project's acceptance case: eight ICE3 ``car2d`` coaches (32 constrained contacts, 80 vehicle
DOFs) at 300 km/h over a two-span continuous beam (2 x 30 m, 200 elements per span, so 400
elements and about 800 bridge DOFs), German low-interference PSD irregularity,
generalized-alpha (rho_inf = 0.9) at dt = 1 ms. The scenario is built in this script.

Each solver runs the same scenario in-process through ``railvbi.analysis.run.run_scenario``:

- ``time_per_step_us``: wall time of the time loop divided by the number of steps. It leaves
  setup out but includes the per-step history recording (``history_row``), which costs the
  same for every solver.
- ``setup_time_s``: building the subsystems, factorizing the constant ``Khat`` matrices,
  the bridge flexibility ``Khat^-1`` and tabulating the irregularity. It is reported on its own.

The machine is shared and noisy, so the solvers run interleaved (the order rotates from one
repeat to the next) ``--repeats`` times, after one short warm-up run of each. For each solver
it reports the MEDIAN and the MIN over the repeats, and the ratios coupled/llm and
iterative/llm from the medians, from the mins, and the median of the per-repeat ratios (each
taken from runs made next to each other). The floor (``common.floor_run``) runs right next to
the llm run, before it in even repeats and after it in odd ones.

Target (project acceptance): llm at least 5x faster per step than coupled.

Correctness: a benchmark that compares wrong answers is useless. The script checks that llm
and coupled agree: for every history column c but t, ``max|llm_c - coupled_c| / max|llm_c|``,
must be <= ``--rtol`` (default 1e-8) for displacements and contact forces and <= ``--rtol-acc``
(default 1e-6) for accelerations: on this 400-element beam the round-off floor (two llm runs
differing only in the rounding of the bridge solve) is ~1e-9 on displacements and ~7e-8 on deck
accelerations, because accelerations carry the round-off of du times a0 ~ 4e6. It also prints the same
figure for iterative vs llm (only for information: the iterative solver stops at its tolerance).
The check uses the first timed repeat (the runs are deterministic).

Usage
-----
    python benchmarks/bench_solvers.py                      # default: 1.0 s simulated, 3 repeats
    python benchmarks/bench_solvers.py --quick              # smoke test: 0.2 s, 1 repeat
    python benchmarks/bench_solvers.py --repeats 5 --json bench.json

Exit status: 0 success; 1 the llm/coupled check failed (the timings are still printed and
written); 2 bad command-line usage.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

from common import (
    SOLVERS,
    add_common_arguments,
    by_quantity,
    column_rel_diff,
    environment,
    floor_run,
    quantity,
    timed_run,
    write_json,
)

from railvbi.analysis.results import RunResult
from railvbi.scenario.load import validate
from railvbi.scenario.model import Scenario

TARGET_COUPLED_OVER_LLM = 5.0
TARGETS_ISSUE_11 = {"iterative/llm >=": 3.0, "coupled/llm >=": 10.0, "llm/floor <=": 2.0}


TARGET_LLM_OVER_FLOOR = 1.15  # issue 23: llm within 1.15 x its arithmetic floor


def scenario_dict(duration: float) -> dict:
    """The acceptance scenario as the parsed TOML content."""
    return {
        "run": {
            "dt": 0.001,
            "speed": 83.3333,
            "solver": "llm",
            "integrator": "generalized-alpha",
            "rho_inf": 0.9,
            "duration": float(duration),
        },
        "bridge": {
            "kind": "beam",
            "spans": [30.0, 30.0],
            "EI": 1.0e11,
            "mass": 12000.0,
            "elements_per_span": 200,
            "damping_ratio": 0.01,
        },
        "vehicles": [
            {"kind": "car2d", "preset": "ice3", "position": -5.0, "repeat": 8, "spacing": 25.0},
        ],
        "irregularity": {"kind": "psd", "spectrum": "german-low", "seed": 1},
    }


def build(duration: float) -> Scenario:
    """The validated acceptance scenario for ``duration`` [s] of simulated time."""
    return validate(scenario_dict(duration), file="<bench_solvers>")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description="Per-step time of the llm, coupled and iterative interaction solvers on the "
        "acceptance case (8 ICE3 car2d coaches, 2 x 30 m continuous beam, 400 elements), "
        "run interleaved, with median/min over repeats and the ratios to llm.",
    )
    parser.add_argument(
        "--duration", type=float, default=1.0, help="simulated time per run [s] (default 1.0; dt = 1 ms)"
    )
    add_common_arguments(parser, "--duration 0.2 --repeats 1", repeats=3)
    parser.add_argument(
        "--rtol",
        type=float,
        default=1e-8,
        help="limit of the llm vs coupled max relative difference per column for "
        "displacements and contact forces (default 1e-8)",
    )
    parser.add_argument(
        "--rtol-acc",
        type=float,
        default=1e-6,
        help="the same limit for accelerations (default 1e-6: accelerations carry "
        "the round-off of du times a0 ~ 4e6, see README)",
    )
    parser.add_argument(
        "--no-warmup", action="store_true", help="skip the short untimed warm-up run of each solver"
    )
    args = parser.parse_args(argv)
    if args.quick:
        args.duration, args.repeats = 0.2, 1
    if not args.duration > 0.0:
        parser.error("--duration must be > 0")
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")

    env = environment()
    sc = build(args.duration)
    n_steps = sc.n_steps()
    n_elem = sc.bridge["elements_per_span"] * len(sc.bridge["spans"])
    print("railvbi solver benchmark: llm vs coupled vs iterative")
    print(
        f"  case      : 8 x car2d 'ice3' (spacing 25 m, front wheelset at -5 m), "
        f"{sc.build_train().n_constraints} contacts"
    )
    print(
        f"  bridge    : 2 x 30 m continuous beam, {n_elem} elements, EI = 1e11, m = 12000, zeta = 0.01"
    )
    print(
        f"  run       : v = {sc.run['speed']} m/s, dt = {sc.run['dt']} s, generalized-alpha "
        f"rho_inf = {sc.run['rho_inf']}, {n_steps} steps ({args.duration:g} s), "
        f"german-low PSD seed 1"
    )
    print(
        f"  repeats   : {args.repeats}, interleaved, rotating order"
        f"{'' if args.no_warmup else ', after one warm-up run of each solver'}"
    )
    load = env["loadavg_start"]
    load_text = f", load avg {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}" if load else ""
    print(
        f"  machine   : {env['cpu_count']} CPUs{load_text}; python {env['python']}, "
        f"numpy {env['numpy']}, scipy {env['scipy']}"
    )
    print(flush=True)

    if not args.no_warmup:
        warm = build(min(args.duration, 0.02))
        for solver in SOLVERS:
            timed_run(warm, solver)

    per_step: dict[str, list[float]] = {s: [] for s in SOLVERS}
    setup: dict[str, list[float]] = {s: [] for s in SOLVERS}
    first: dict[str, RunResult] = {}
    iterations: list[dict] = []
    floors: list[dict] = []
    llm_cpu: list[float] = []  # the llm time loop's CPU time per step [us] (this thread)
    t_bench = time.perf_counter()
    for rep in range(args.repeats):
        order = SOLVERS[rep % 3 :] + SOLVERS[: rep % 3]
        line = []
        for solver in order:
            if solver == "llm" and rep % 2 == 0:  # the floor next to the llm run: before, after
                floors.append(floor_run(sc))
                line.append(f"floor {floors[-1]['us_per_step']:8.1f} us")
            res = timed_run(sc, solver)
            s = res.summary
            per_step[solver].append(s["time_per_step_us"])
            setup[solver].append(s["setup_time_s"])
            if solver == "llm":
                llm_cpu.append(res.extra["loop_cpu_s"] / n_steps * 1e6)
            if solver == "iterative":
                iterations.append(s["iterations"])
            if rep == 0:
                res.extra.clear()  # drop the Simulation (bridge flexibility matrix)
                first[solver] = res
            line.append(f"{solver} {s['time_per_step_us']:8.1f} us")
            del res
            if solver == "llm" and rep % 2 == 1:
                floors.append(floor_run(sc))
                line.append(f"floor {floors[-1]['us_per_step']:8.1f} us")
        print(f"  repeat {rep + 1}/{args.repeats} ({', '.join(order)}): " + "  ".join(line), flush=True)
    bench_s = time.perf_counter() - t_bench

    med = {s: statistics.median(v) for s, v in per_step.items()}
    mn = {s: min(v) for s, v in per_step.items()}
    setup_med = {s: statistics.median(v) for s, v in setup.items()}
    paired = {
        s: statistics.median(a / b for a, b in zip(per_step[s], per_step["llm"], strict=True))
        for s in SOLVERS
    }

    print()
    print(
        f"Per-step time [us] over {args.repeats} repeat(s) of {n_steps} steps "
        "(time loop only; setup excluded)"
    )
    header = (
        f"  {'solver':<10} {'median':>10} {'min':>10} {'max':>10} {'x llm (med)':>12} "
        f"{'x llm (min)':>12} {'x llm (paired)':>15} {'setup [s]':>10}"
    )
    print(header)
    print("  " + "-" * (len(header) - 2))
    for s in SOLVERS:
        print(
            f"  {s:<10} {med[s]:10.1f} {mn[s]:10.1f} {max(per_step[s]):10.1f} "
            f"{med[s] / med['llm']:12.2f} {mn[s] / mn['llm']:12.2f} {paired[s]:15.2f} "
            f"{setup_med[s]:10.3f}"
        )
    print(
        "  (x llm = solver time / llm time: from the medians, from the mins, and the median of "
        "the per-repeat ratios)"
    )
    print()
    ratio_med = med["coupled"] / med["llm"]
    ratio_min = mn["coupled"] / mn["llm"]
    met = ratio_med >= TARGET_COUPLED_OVER_LLM
    print(
        f"Ratios  coupled/llm   = {ratio_med:.2f} (medians)  {ratio_min:.2f} (mins)  "
        f"{paired['coupled']:.2f} (paired)"
    )
    print(
        f"        iterative/llm = {med['iterative'] / med['llm']:.2f} (medians)  "
        f"{mn['iterative'] / mn['llm']:.2f} (mins)  {paired['iterative']:.2f} (paired)"
    )
    print(
        f"Target  llm >= {TARGET_COUPLED_OVER_LLM:g}x faster per step than coupled: "
        f"{'MET' if met else 'NOT MET'} (coupled/llm = {ratio_med:.2f} from the medians)"
    )

    floor_med = statistics.median(f["us_per_step"] for f in floors)
    hist_med = statistics.median(f["history_us_per_step"] for f in floors)
    llm_floor = statistics.median(
        a / f["us_per_step"] for a, f in zip(per_step["llm"], floors, strict=True)
    )
    print(
        f"Floor   minimal numerical work of an llm step (benchmarks/common.py floor_run): "
        f"{floor_med:.1f} us (median); llm/floor = {med['llm'] / floor_med:.2f} (medians), "
        f"{llm_floor:.2f} (paired)"
    )
    cpu_paired = statistics.median(
        c / f["cpu_us_per_step"] for c, f in zip(llm_cpu, floors, strict=True)
    )
    print(
        f"        by CPU time (this thread; steadier under load): llm "
        f"{statistics.median(llm_cpu):.1f} us, floor "
        f"{statistics.median(f['cpu_us_per_step'] for f in floors):.1f} us; llm/floor = "
        f"{cpu_paired:.2f} (paired)"
    )
    print(
        f"Target  (issue 23) llm/floor <= {TARGET_LLM_OVER_FLOOR:g} (CPU time, paired): "
        f"{'MET' if cpu_paired <= TARGET_LLM_OVER_FLOOR else 'NOT MET'} ({cpu_paired:.2f})"
    )
    print(
        f"History recording {hist_med:.1f} us per step = {hist_med / med['llm']:.1%} of an llm step "
        "(included in the llm time)"
    )
    got = {
        "iterative/llm >=": med["iterative"] / med["llm"],
        "coupled/llm >=": ratio_med,
        "llm/floor <=": med["llm"] / floor_med,
    }
    for name, target in TARGETS_ISSUE_11.items():
        ok_t = got[name] >= target if ">=" in name else got[name] <= target
        print(f"Target  (issue 11) {name} {target:g}: {'MET' if ok_t else 'NOT MET'} ({got[name]:.2f})")

    it = iterations[0]  # deterministic: the same in every repeat
    print(
        f"Iterative solver: {it['mean']:.3f} iterations per step on average, max {it['max']}, "
        f"min {it['min']} (tolerance {sc.run['tolerance']:g})"
    )

    rel_c = column_rel_diff(first["llm"], first["coupled"])
    rel_i = column_rel_diff(first["llm"], first["iterative"])
    limit = {"acceleration": args.rtol_acc}

    def over_limit(rel):
        return [(v, n) for v, n in rel if v > limit.get(quantity(n), args.rtol)]

    ok = not over_limit(rel_c)
    print()
    print("Agreement, max over history columns of max|a - b| / max|a| (a = llm):")
    for label, rel in (("coupled", rel_c), ("iterative", rel_i)):
        kinds = by_quantity(rel)
        detail = ", ".join(f"{k} {v:.2e} ({n})" for k, (v, n) in kinds.items())
        print(f"  llm vs {label:<9} {rel[0][0]:.3e} worst {rel[0][1]}")
        print(f"    by quantity: {detail}")
    over = over_limit(rel_c)
    lim_text = f"{args.rtol:g} (displacements, forces) / {args.rtol_acc:g} (accelerations)"
    if ok:
        print(f"Check   llm vs coupled <= {lim_text}: PASS ({len(rel_c)} columns)")
    else:
        print(
            f"Check   llm vs coupled <= {lim_text}: FAIL, {len(over)} of {len(rel_c)} columns "
            f"over: " + ", ".join(f"{n} {v:.2e}" for v, n in over[:6])
        )
        print("        see benchmarks/README.md, 'Agreement check' (round-off floor of this case)")
    print(f"\nBenchmark time {bench_s:.1f} s", flush=True)

    if args.json:
        out = {
            "scenario": scenario_dict(args.duration),
            "steps": n_steps,
            "repeats": args.repeats,
            "warmup": not args.no_warmup,
            "environment": {
                **env,
                "loadavg_end": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
            },
            "time_per_step_us": {
                s: {"runs": per_step[s], "median": med[s], "min": mn[s]} for s in SOLVERS
            },
            "setup_time_s": {s: {"runs": setup[s], "median": setup_med[s]} for s in SOLVERS},
            "ratios": {
                f"{s}/llm": {
                    "median": med[s] / med["llm"],
                    "min": mn[s] / mn["llm"],
                    "paired_median": paired[s],
                }
                for s in ("coupled", "iterative")
            },
            "target": {"coupled/llm_min_ratio": TARGET_COUPLED_OVER_LLM, "met": met},
            "iterative_iterations": iterations,
            "floor": floors,
            "llm_cpu_us_per_step": llm_cpu,
            "agreement": {
                "metric": "max over columns of max|a-b|/max|a|, a = llm",
                "rtol": args.rtol,
                "rtol_acc": args.rtol_acc,
                "passed": ok,
                "llm_vs_coupled": {
                    "max": rel_c[0][0],
                    "worst_column": rel_c[0][1],
                    "by_quantity": by_quantity(rel_c),
                },
                "llm_vs_iterative": {
                    "max": rel_i[0][0],
                    "worst_column": rel_i[0][1],
                    "by_quantity": by_quantity(rel_i),
                },
            },
            "benchmark_time_s": bench_s,
        }
        write_json(args.json, out)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
