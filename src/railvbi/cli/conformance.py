"""``railvbi conformance vehicle|bridge -- COMMAND ...``: run a participant process through the
protocol's cases (railvbi.distributed.conformance) and print a pass/fail table."""

from __future__ import annotations

import argparse

from railvbi.cli.common import timeout_seconds


def add_parser(sub) -> None:
    """The ``conformance`` subcommand and its options."""
    p = sub.add_parser(
        "conformance",
        help="check that a participant process follows the protocol (docs/protocol.md)",
        description="Start the reference interface and the other participants on loopback, run "
        "COMMAND once per case as vehicle SLOT and print a pass/fail table naming the first "
        "violated rule. In COMMAND, {endpoint}, {run_id}, {slot}, {scenario}, {step_timeout} and "
        "{join_timeout} are replaced (also as RAILVBI_ENDPOINT, ... in its environment).",
    )
    p.add_argument("role", choices=("vehicle", "bridge"), help="what the candidate is")
    _options(p)
    p.add_argument(
        "command", nargs=argparse.REMAINDER, help="[OPTIONS] -- COMMAND ARGS... (the candidate)"
    )
    p.set_defaults(func=run)


def _options(p) -> None:
    p.add_argument(
        "--scenario",
        help="the scenario (its vehicle SLOT is the candidate's: kind external for a model of "
        "one's own); default: the kit's, one ICE3 car2d coach on a 30 m beam, 0.2 s",
    )
    p.add_argument("--slot", type=int, default=0, help="the candidate's vehicle slot (default 0)")
    p.add_argument(
        "--logs",
        metavar="DIR",
        help="folder for the candidate's output per case (default: a new temporary one)",
    )
    p.add_argument(
        "--cases",
        default=None,
        help="comma-separated subset of join,run,malformed,abort,timeout,lost (default all)",
    )
    p.add_argument(
        "--join-timeout",
        type=timeout_seconds,
        default=30.0,
        help="[s] for the candidate to start and join (default 30)",
    )
    p.add_argument(
        "--step-timeout",
        type=timeout_seconds,
        default=3.0,
        help="[s] the candidate's own step timeout ({step_timeout}; the timeout case waits it "
        "plus 10 s; default 3)",
    )


def run(args) -> int:
    """Run the cases; 0 if every one passed, 1 otherwise, 2 for bad options."""
    from pathlib import Path

    from railvbi.distributed.conformance import (
        CASES,
        KIT_SCENARIO,
        Candidate,
        ConformanceError,
        run_kit,
        table,
    )
    from railvbi.scenario.load import load_scenario

    # reference participants of the fault cases may still be in a Zenoh call when the cases are
    # done: end without the interpreter's shutdown (railvbi.distributed.launch.exit_now)
    args.exit_now = True
    command = list(args.command)
    if "--" in command:  # options after the role come before the --
        i = command.index("--")
        extra = argparse.ArgumentParser(prog="railvbi conformance vehicle", add_help=False)
        _options(extra)
        extra.parse_args(command[:i], namespace=args)
        command = command[i + 1 :]
    if not command:
        raise ConformanceError("give the candidate's command after --")
    cases = CASES if args.cases is None else tuple(c.strip() for c in args.cases.split(",") if c.strip())
    unknown = [c for c in cases if c not in CASES]
    if unknown or not cases:
        raise ConformanceError(
            f"--cases: {', '.join(unknown) or 'none'}: the cases are {', '.join(CASES)}"
        )
    logs: dict[str, Path] = {}
    if args.logs:
        logs["workdir"] = Path(args.logs)
        try:
            logs["workdir"].mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConformanceError(f"--logs {args.logs}: {exc}") from None
    cand = Candidate(command, args.step_timeout, args.join_timeout, **logs)
    path = args.scenario
    if path is None:
        path = str(cand.workdir / "kit.toml")
        Path(path).write_text(KIT_SCENARIO, encoding="utf-8")
    sc = load_scenario(path)
    outcomes = run_kit(sc, str(Path(path).resolve()), args.slot, cand, cases, args.role)
    print(table(outcomes), flush=True)
    print(f"candidate output: {cand.workdir}/<case>.log")
    return 0 if all(o.passed for o in outcomes) else 1
