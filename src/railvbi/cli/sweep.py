"""``railvbi sweep SCENARIO --trains ... --speeds ... --out DIR``: trains x speeds, EN envelopes.

The sweep logic is :mod:`railvbi.sweeps`; this module parses options and prints warnings.
"""

from __future__ import annotations

import sys

from railvbi.cli.common import add_check_arguments, print_warning, timeout_seconds
from railvbi.errors import InputError


def add_parser(sub) -> None:
    """The ``sweep`` subcommand and its options."""
    s = sub.add_parser(
        "sweep",
        help="run trains x speeds on one scenario: envelopes, EN checks, plots and an HTML report",
    )
    s.add_argument("scenario", help="scenario file (TOML) without [[vehicles]]")
    s.add_argument("--out", required=True, help="output folder (resumed if it holds this sweep)")
    s.add_argument(
        "--trains",
        required=True,
        help="comma list of train presets, e.g. HSLM-A1,HSLM-A2 or HSLM-A (all ten), ICE3,ICE2, "
        "or real (every real train: ICE3, AVE-S103, ICE2, TALGO-AV)",
    )
    s.add_argument(
        "--speeds",
        required=True,
        help="km/h: START:STOP:STEP (ends included), a comma list, or both (120:300:10,320)",
    )
    s.add_argument("--model", help="train model for every train (default: the preset's default)")
    s.add_argument("--jobs", type=int, default=1, help="local worker processes (default 1)")
    s.add_argument(
        "--dask",
        metavar="ADDRESS",
        help="run on a Dask distributed scheduler (tcp://host:port) or 'local' (a LocalCluster of "
        "--jobs worker processes); needs pip install 'railvbi[dask]'",
    )
    s.add_argument(
        "--engine",
        default="step",
        help="analysis engine: step (default, the step-by-step reference) or fast (2D beams: "
        "moving forces by exact modal superposition, about 100x faster; interaction models by "
        "the llm step in a compiled loop, the same numbers, needs pip install 'railvbi[fast]')",
    )
    s.add_argument("--histories", action="store_true", help="also write histories.csv per analysis")
    s.add_argument(
        "--verify-dt",
        action="store_true",
        help="rerun the governing analyses at dt/2 and report the change of each governing peak "
        "(dt-sensitive verdicts flagged; envelopes.json sweep.verify_dt and the report)",
    )
    s.add_argument("--restart", action="store_true", help="discard the folder's finished analyses first")
    s.add_argument(
        "--analysis-timeout",
        type=timeout_seconds,
        default=3600.0,
        help="[s] give up when no analysis finishes for this long (default 3600)",
    )
    s.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    add_check_arguments(s)
    s.set_defaults(func=run)


def run(args) -> int:
    """Run (or resume) the sweep; print the output folder and any warnings."""
    import shutil
    import signal
    from pathlib import Path

    from railvbi.sweeps.threads import apply_thread_environment, keep_freed_memory

    if args.dask is None:  # before numpy is imported (railvbi.sweeps.threads)
        apply_thread_environment(args.engine, args.jobs)
        keep_freed_memory()

    from railvbi.analysis.progress import Progress
    from railvbi.sweeps.execute import run_sweep
    from railvbi.sweeps.grid import expand_trains, parse_speeds

    speeds = parse_speeds(args.speeds)
    trains = expand_trains(args.trains)
    if args.jobs < 1:
        raise InputError(f"--jobs: must be >= 1 (got {args.jobs})")
    if args.analysis_timeout <= 0:
        raise InputError("--analysis-timeout: must be > 0")
    out = Path(args.out)
    if args.restart:
        for name in ("analyses.jsonl", "sweep.json"):
            (out / name).unlink(missing_ok=True)
        shutil.rmtree(out / "histories", ignore_errors=True)

    def _term(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, _term)
    printed: set[str] = set()

    def warn(text: str) -> None:
        printed.add(text)
        print_warning(text)

    try:
        result = run_sweep(
            args.scenario,
            out,
            trains,
            speeds,
            overrides=args.set or (),
            model=args.model,
            jobs=args.jobs,
            engine=args.engine,
            histories=args.histories,
            dask=args.dask,
            progress=Progress(f"sweep {Path(args.scenario).name}", unit="analysis"),
            analysis_timeout=args.analysis_timeout,
            force=args.force,
            strict=args.strict,
            warn=warn,
            verify_dt=args.verify_dt,
        )
    finally:
        signal.signal(signal.SIGTERM, old)
    for w in result.meta["warnings"]:
        if w not in printed:  # (the checks' warnings were printed as they came)
            print(f"railvbi: warning: {w}", file=sys.stderr)
    check = result.meta.get("verify_dt")
    if check is not None:
        sens = check["dt_sensitive"]
        sys.stderr.write(
            f"railvbi: --verify-dt: {len(check['cases'])} governing analyses at dt/2: largest "
            f"change of a peak {100 * check['max_relative_change']:.3g}%; "
            + (f"dt-sensitive: {', '.join(sens)}\n" if sens else "no verdict is dt-sensitive\n")
        )
    fails = sum(r["az_check"] == "fail" for r in result.rows)
    if sys.stderr.isatty():
        sys.stderr.write(
            f"{len(result.rows)} analyses ({result.ran} run now), {fails} over the deck "
            f"acceleration limit; {out / 'report.html'}\n"
        )
    return 0
