"""``railvbi en1991 check SCENARIO``: Figure 6.10 frequency limits, the Figure 6.9 flowchart and the
static deformation criteria under LM71 x Phi (docs/guide/en1991.md)."""

from __future__ import annotations

import json


def add_parser(sub) -> None:
    """The ``en1991`` subcommand and its ``check``."""
    e = sub.add_parser("en1991", help="EN 1991-2 checks of a scenario's bridge (frequencies, LM71)")
    esub = e.add_subparsers(dest="en1991_command", required=True, metavar="COMMAND")
    c = esub.add_parser(
        "check", help="Figure 6.10 limits, the Figure 6.9 flowchart and LM71 x Phi deformations"
    )
    c.add_argument("scenario", help="scenario file (TOML)")
    c.add_argument("--speed", type=float, help="line speed [km/h] (default: run.speed)")
    c.add_argument("--alpha", type=float, default=1.0, help="LM71 load classification factor")
    c.add_argument(
        "--maintenance",
        choices=("careful", "standard"),
        default="careful",
        help="track maintenance: careful (Phi_2, default) or standard (Phi_3)",
    )
    c.add_argument("--criteria", help="comma list of criteria to report (default: all)")
    c.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    c.add_argument("--json", action="store_true", help="print JSON")
    c.set_defaults(func=run)


def run(args) -> int:
    """Print the criteria and the flowchart's steps."""
    from railvbi.analysis.en1991_check import CRITERIA, check
    from railvbi.errors import InputError
    from railvbi.scenario.load import load_scenario
    from railvbi.standards.criteria import to_json

    sc = load_scenario(args.scenario, args.set or ())
    wanted = None
    if args.criteria:
        wanted = [c.strip() for c in args.criteria.split(",") if c.strip()]
        for c in wanted:
            if c not in CRITERIA:
                raise InputError(
                    f"--criteria: unknown criterion {c!r} (expected: {', '.join(CRITERIA)})"
                )
            if c == "twist_LM71" and not sc.is_3d:
                raise InputError(
                    f"--criteria: {c} does not apply to {sc.path}: a 2D beam has no deck twist "
                    "(it needs a 3D bridge)"
                )
    if not 0.5 <= args.alpha <= 2.0:
        raise InputError(f"--alpha: {args.alpha:g} is not a load classification factor (0.75-1.46)")
    if args.speed is not None and not args.speed > 0:
        raise InputError(f"--speed: must be > 0 km/h (got {args.speed:g})")
    criteria, steps, info = check(sc, args.speed, args.alpha, args.maintenance)
    if wanted is not None:
        criteria = [c for c in criteria if any(c.id.startswith(w) for w in wanted)]
        if "flowchart" not in wanted:
            steps = []
    if args.json:
        print(json.dumps({"criteria": to_json(criteria), "flowchart": steps, **info}, indent=2))
        return 0
    for step in steps:
        print(f"Figure 6.9: {step}")
    for c in criteria:
        value = "-" if c.value is None else f"{c.value:.4g}"
        limit = "-" if c.limit is None else f"{c.limit:.4g}"
        print(f"{c.id:24s} {value:>10s} {limit:>10s} {c.unit:6s} {c.check:13s} {c.clause}; {c.reason}")
    return 0
