"""``railvbi run SCENARIO --out DIR``: run a scenario and write its output folder."""

from __future__ import annotations

import sys
from pathlib import Path

from railvbi.cli.common import add_check_arguments, print_warning, timeout_seconds
from railvbi.errors import InputError

JOIN_TIMEOUT, STEP_TIMEOUT = 60.0, 10.0  # [s] defaults of --join-timeout, --step-timeout
SOLVERS = ("llm", "coupled", "iterative")  # railvbi.scenario.schema.SOLVERS (a test keeps them equal)


def add_parser(sub) -> None:
    """The ``run`` subcommand and its options."""
    r = sub.add_parser("run", help="run a scenario and write its output folder")
    r.add_argument("scenario", help="scenario file (TOML)")
    r.add_argument("--out", required=True, help="output folder")
    r.add_argument("--solver", choices=SOLVERS, help="interaction solver (default: run.solver)")
    r.add_argument(
        "--engine",
        choices=("step", "fast"),
        default="step",
        help="step (default): the solver step by step; fast: 2D beams, the llm step in one "
        "compiled loop, the same histories to round-off (needs pip install 'railvbi[fast]')",
    )
    r.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a scenario key, e.g. --set run.speed=80 (repeatable)",
    )
    add_check_arguments(r)
    r.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its last complete checkpoint (run.checkpoint_every, "
        "run.checkpoint_seconds); --force: also one of another version or numerical environment",
    )
    r.add_argument(
        "--transport",
        choices=("inproc", "zenoh"),
        default="inproc",
        help="inproc (default): everything in this process; zenoh: one process per "
        "vehicle, the bridge and the interface on loopback, plus DIR/run.mcap",
    )
    r.add_argument("--run-id", help="zenoh: run id (default: random)")
    r.add_argument(
        "--recover",
        type=int,
        default=0,
        metavar="N",
        help="zenoh: a run that loses a participant is started again from its last complete "
        "checkpoint, up to N times (default 0: it stops, resumable with --resume)",
    )
    r.add_argument(
        "--secure",
        metavar="DIR",
        help="zenoh: the folder of `railvbi certs` for this scenario: a router with access "
        "control and every process authenticated (default: open, on loopback)",
    )
    r.add_argument(
        "--join-timeout", type=timeout_seconds, default=JOIN_TIMEOUT, help="zenoh: [s] (default 60)"
    )
    r.add_argument(
        "--step-timeout", type=timeout_seconds, default=STEP_TIMEOUT, help="zenoh: [s] (default 10)"
    )
    r.set_defaults(func=run)


def run(args) -> int:
    """Run the scenario in this process (or over Zenoh) and write ``--out``."""
    from railvbi.analysis.checks import preflight
    from railvbi.analysis.progress import Progress
    from railvbi.analysis.results import check_output_dir, write_results
    from railvbi.analysis.run import run_scenario
    from railvbi.scenario.load import load_scenario

    sc = load_scenario(args.scenario, args.set or ())
    solver = args.solver or sc.solver
    if args.transport == "zenoh" and solver != "llm":
        raise InputError(
            f"--transport zenoh runs the llm solver only (got solver {solver!r}); "
            "the coupled and iterative baselines are in-process"
        )
    if args.engine == "fast":
        if args.transport != "inproc" or solver != "llm":
            raise InputError(
                "--engine fast runs the llm solver in this process only "
                f"(got --transport {args.transport}, solver {solver!r})"
            )
        from railvbi.analysis import fast_run
        from railvbi.fast import interaction

        interaction.check_applicable(sc)
        interaction.require_compiled()
    if args.resume and args.engine != "step":
        raise InputError(f"--resume continues a run of the step engine (got --engine {args.engine})")
    if args.transport == "zenoh":  # the launcher runs the same checks, before it starts anything
        from railvbi.distributed.launch import run_embedded

        resumed = None
        if args.resume:
            from railvbi.analysis.checkpoint import STEP_PREFIX, last_checkpoint_folder

            resumed = int(last_checkpoint_folder(args.out).name[len(STEP_PREFIX) :])

        status = run_embedded(
            args.scenario,
            args.set or (),
            args.out,
            args.run_id,
            args.join_timeout,
            args.step_timeout,
            secure=args.secure,
            force=args.force,
            strict=args.strict,
            warn=print_warning,
            resume=args.resume,
            recover=args.recover,
        )
        if status == 0:
            if resumed is not None:
                sys.stderr.write(f"railvbi: resumed from the checkpoint of step {resumed}\n")
            _finished(args.out, _read_summary(args.out))
        return status
    given = [
        o
        for o, v in (("--secure", args.secure), ("--run-id", args.run_id), ("--recover", args.recover))
        if v
    ]
    given += [
        o
        for o, v, d in (
            ("--join-timeout", args.join_timeout, JOIN_TIMEOUT),
            ("--step-timeout", args.step_timeout, STEP_TIMEOUT),
        )
        if v != d
    ]
    if given:  # (they were ignored in process: a run id the user then looked for in no log)
        verb = "applies" if len(given) == 1 else "apply"
        raise InputError(f"{', '.join(given)} {verb} only with --transport zenoh")
    check_output_dir(args.out)
    if args.resume:  # before the checks and the models: a folder with nothing to resume is named now
        from railvbi.analysis.checkpoint import last_checkpoint_folder

        last_checkpoint_folder(args.out)
    kept: list[str] = []

    def warn(text: str) -> None:  # printed, and kept in summary.json
        kept.append(text)
        print_warning(text)

    preflight(sc, force=args.force, strict=args.strict, warn=warn, out_dir=args.out)
    if args.engine == "fast":
        result = fast_run.run(sc)
        result.summary["warnings"] = kept
        write_results(args.out, result, scenario=sc)
        _finished(args.out, result.summary)
        return 0
    from railvbi.analysis.checkpoint import Options

    cps = Options(Path(args.out), resume=args.resume, force=args.force, on_interrupt=True)
    progress = Progress(f"{Path(args.scenario).name} ({solver})")
    try:
        result = run_scenario(sc, solver, progress, checkpoints=cps)
    except KeyboardInterrupt:
        if cps.writer is not None and cps.writer.last_step:
            sys.stderr.write(
                f"railvbi: checkpoint of step {cps.writer.last_step} in {cps.writer.root}; "
                "--resume continues the run\n"
            )
        raise
    result.summary["warnings"] = kept
    write_results(args.out, result, scenario=sc)
    cps.finish()
    if cps.resumed_from is not None:
        sys.stderr.write(f"railvbi: resumed from the checkpoint of step {cps.resumed_from}\n")
    _finished(args.out, result.summary)
    return 0


def _read_summary(out) -> dict:
    import json

    try:
        return json.loads((Path(out) / "summary.json").read_text())
    except (OSError, ValueError):
        return {}


def _finished(out, s: dict) -> None:
    """The one line a finished run prints on stderr (always, also when not on a terminal)."""
    if not s:
        sys.stderr.write(f"railvbi: run finished; results in {out}\n")
        return
    verdict = ""
    deck = next((c for c in s.get("criteria", []) if c["id"] == "deck_acceleration"), None)
    if deck is not None and deck.get("value") is not None:
        verdict = (
            f"; EN deck acceleration {deck['value']:.4g} m/s^2 (limit {deck['limit']:g}, at x = "
            f"{deck['governing']['x_m']:g} m): {deck['check']}"
        )
    sys.stderr.write(
        f"railvbi: {s['steps']} steps in {s['wall_time_s']:.2f} s "
        f"({s['time_per_step_us']:.0f} us/step){verdict}; results in {out}\n"
    )
