"""What checkpoints cost on the arch example, and how long a resume takes (docs/guide/checkpoints.md).

What it measures
----------------
``scenarios/arch-bridge-8-cars.toml`` (eight car3d coaches, Hertz contact and creep on the 2519-DOF
tied arch; 4259 steps) in process, interleaved ``--repeats`` times, three cases:

- ``plain``: no checkpoints (``run_scenario`` without ``checkpoints``);
- ``default``: the default policy (``run.checkpoint_seconds = 60``, ``run.checkpoint_every = 0``):
  a run of a few seconds writes none, so this is the cost of the policy's test per step;
- ``every``: a checkpoint every ``--every`` steps (default 500: 8 checkpoints), each file
  fsync'ed (the default).

It reports the median time loop per case (``wall_time_s``, which includes the checkpoints'
writing), the time per checkpoint (median over the checkpoints written), its size, and the cost of
checkpointing at the default interval: one checkpoint per 60 s of wall time costs
(time per checkpoint) / 60 s of the run, under 5 % is the target. It also times a resume: loading
and verifying the last checkpoint of an interrupted run (``checkpoint.load``) and the setup of the
resumed run until its first step, against the setup of a fresh run.

Correctness: the resumed run's histories must be the uninterrupted run's bytes.

Usage
-----
    python benchmarks/bench_checkpoints.py                # full run, 3 repeats
    python benchmarks/bench_checkpoints.py --quick        # 0.3 s simulated, 1 repeat
    python benchmarks/bench_checkpoints.py --zenoh        # also over Zenoh (about a minute more)
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from common import add_common_arguments, environment, write_json

from railvbi.analysis import checkpoint
from railvbi.analysis.checkpoint import Options, Policy
from railvbi.analysis.results import format_csv
from railvbi.analysis.run import run_scenario
from railvbi.scenario.load import load_scenario

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "arch-bridge-8-cars.toml"


class Stop(Exception):
    """An interruption."""


def zenoh_costs(every: int, duration: float | None) -> dict:
    """The arch example over Zenoh (``railvbi run --transport zenoh``, a checkpoint every
    ``every`` steps): per checkpoint, the time from the Solution of its step to the next one (the
    step with the SAVE, every participant's part, the acknowledgements, the manifest and the
    COMPLETE) against the median step, from the publish times in run.mcap."""
    import subprocess

    from railvbi.distributed.messages import decode
    from railvbi.distributed.recording.reader import read_run

    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "railvbi.cli", "run", str(SCENARIO), "--out", tmp]
        cmd += ["--transport", "zenoh", "--set", f"run.checkpoint_every={every}"]
        if duration is not None:
            cmd += ["--set", f"run.duration={duration}"]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
        if done.returncode != 0:
            raise SystemExit(done.stderr[-2000:])
        log = read_run(Path(tmp) / "run.mcap")
    sol: dict[int, int] = {}
    saves: list[int] = []
    for m in log.messages:
        if m.topic.endswith("/interface/solution"):
            sol[decode(m.schema_name, m.payload).step] = m.publish_time_ns
        elif m.topic.endswith("/interface/checkpoint"):
            msg = decode(m.schema_name, m.payload)
            if int(msg.kind) == 0:  # SAVE
                saves.append(msg.step)
    steps = sorted(sol)
    dts = [(sol[s + 1] - sol[s]) / 1e9 for s in steps[:-1]]
    median = statistics.median(dts)
    extra = [(sol[s + 1] - sol[s]) / 1e9 - median for s in saves if s + 1 in sol]
    total = (sol[steps[-1]] - sol[steps[0]]) / 1e9
    return {
        "steps": len(steps),
        "median_step_s": median,
        "checkpoints": len(extra),
        "extra_per_checkpoint_s": extra,
        "time_loop_s": total,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_common_arguments(p, "0.3 s simulated, 1 repeat", repeats=3)
    p.add_argument("--every", type=int, default=500, help="steps between checkpoints (default 500)")
    p.add_argument(
        "--zenoh",
        action="store_true",
        help="also the arch example over Zenoh (ten processes; about a minute on 2 cores)",
    )
    args = p.parse_args(argv)
    over = ["run.duration=0.3"] if args.quick else []
    every = 100 if args.quick else args.every
    repeats = 1 if args.quick else max(1, args.repeats)
    sc = load_scenario(SCENARIO, over)
    walls: dict[str, list[float]] = {"plain": [], "default": [], "every": []}
    per_cp: list[float] = []
    size, size_step = 0, 0
    ref = None
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(repeats):
            order = ["plain", "default", "every"]
            order = order[r % 3 :] + order[: r % 3]
            for case in order:
                out = Path(tmp) / f"{case}-{r}"
                opts = None
                if case == "default":
                    opts = Options(out)
                elif case == "every":
                    opts = Options(out, policy=Policy(every=every, seconds=0))
                res = run_scenario(sc, checkpoints=opts)
                walls[case].append(res.summary["wall_time_s"])
                if case == "plain" and ref is None:
                    ref = res
                if case == "every" and opts is not None and opts.writer is not None:
                    w = opts.writer
                    per_cp.append(w.seconds / max(w.written, 1))
                    found = checkpoint.step_folders(out)
                    if found:
                        size_step = found[-1][0]
                        size = sum(f.stat().st_size for f in found[-1][1].iterdir())
                        size += sum(
                            f.stat().st_size for f in (out / "checkpoints" / "history").iterdir()
                        )
        # a resume: interrupted after the step 2 * every + 1, then continued
        n = sc.n_steps()
        at = min(2 * every + 1, n - 1)

        def progress(step, _n):
            if step == at:
                raise Stop

        out = Path(tmp) / "resume"
        try:
            run_scenario(
                sc, None, progress, checkpoints=Options(out, policy=Policy(every=every, seconds=0))
            )
        except Stop:
            pass
        ident = checkpoint.identity(sc, sc.solver, n)
        t0 = time.perf_counter()
        names = [f"vehicle{k}" for k in range(8)] + ["bridge", "interface"]
        checkpoint.load(out, ident, names)
        load_s = time.perf_counter() - t0
        opts = Options(out, resume=True)
        res = run_scenario(sc, checkpoints=opts)
    assert ref is not None
    same = format_csv(res.columns, res.data) == format_csv(ref.columns, ref.data)
    med = {k: statistics.median(v) for k, v in walls.items()}
    cp = statistics.median(per_cp) if per_cp else float("nan")
    default_cost = cp / checkpoint.DEFAULT_SECONDS
    print(f"arch example, {n} steps, {repeats} repeats (median time loop [s]):")
    print(
        f"  plain {med['plain']:.3f}  default policy {med['default']:.3f}  "
        f"every {every} steps {med['every']:.3f}"
    )
    print(f"  default/plain {med['default'] / med['plain']:.3f}")
    print(f"  checkpointed/plain (every {every} steps) {med['every'] / med['plain']:.3f}")
    print(f"  time per checkpoint {cp * 1e3:.1f} ms (fsync'ed), {size / 1e6:.2f} MB at step {size_step}")
    print(
        f"  at the default interval (one per {checkpoint.DEFAULT_SECONDS:g} s): "
        f"{100 * default_cost:.3f} % of the run time (target < 5 %)"
    )
    print(
        f"  resume: load + verify {load_s * 1e3:.1f} ms; setup of the resumed run "
        f"{res.summary['setup_time_s']:.2f} s vs fresh {ref.summary['setup_time_s']:.2f} s; "
        f"resumed from step {opts.resumed_from}; byte-identical histories: {same}"
    )
    zen = None
    if args.zenoh:
        zen = zenoh_costs(every, 0.3 if args.quick else None)
        ex = zen["extra_per_checkpoint_s"]
        print(
            f"  zenoh: {zen['checkpoints']} checkpoints in {zen['steps']} steps; median step "
            f"{zen['median_step_s'] * 1e3:.1f} ms; a checkpoint step takes "
            f"{statistics.median(ex) * 1e3:.0f} ms more (min {min(ex) * 1e3:.0f}, max "
            f"{max(ex) * 1e3:.0f}): {100 * sum(ex) / zen['time_loop_s']:.2f} % of the time loop "
            f"every {every} steps, {100 * statistics.median(ex) / checkpoint.DEFAULT_SECONDS:.3f} % "
            "at the default interval"
        )
    write_json(
        args.json,
        {
            "zenoh": zen,
            "environment": environment(),
            "steps": n,
            "every": every,
            "median_wall_s": med,
            "seconds_per_checkpoint": cp,
            "checkpoint_bytes": size,
            "default_interval_fraction": default_cost,
            "resume_load_s": load_s,
            "resume_setup_s": res.summary["setup_time_s"],
            "fresh_setup_s": ref.summary["setup_time_s"],
            "identical": same,
        },
    )
    if not same:
        print("FAILED: the resumed run's histories differ", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
