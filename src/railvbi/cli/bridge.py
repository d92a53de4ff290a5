"""``railvbi bridge export SCENARIO --format toml|opensees|matrices OUT``: write a scenario's
built bridge out (docs/guide/bridges.md)."""

from __future__ import annotations

FORMATS = ("toml", "opensees", "matrices")  # railvbi.analysis.bridge_export.FORMATS


def add_parser(sub) -> None:
    """The ``bridge`` subcommand and its ``export`` action."""
    b = sub.add_parser(
        "bridge", help="write a scenario's bridge out (explicit table, OpenSees, matrices)"
    )
    actions = b.add_subparsers(dest="action", required=True, metavar="ACTION")
    e = actions.add_parser(
        "export",
        help="write the built bridge as an explicit frame table (a scenario), an OpenSeesPy script, "
        "or matrices with a DOF map",
    )
    e.add_argument("scenario")
    e.add_argument("out", help="the file to write (toml, opensees) or the folder (matrices)")
    e.add_argument("--format", choices=FORMATS, default="toml", help="what to write (default toml)")
    e.add_argument("--set", action="append", metavar="KEY=VALUE")
    e.set_defaults(func=run)


def run(args) -> int:
    """Export the bridge; print what was written and the warnings."""
    from railvbi.analysis.bridge_export import export_bridge
    from railvbi.cli.common import print_warning
    from railvbi.scenario.load import load_scenario

    sc = load_scenario(args.scenario, args.set or ())
    warnings = export_bridge(sc, args.format, args.out)
    for w in warnings:
        print_warning(f"{args.out}: {w}")
    print(args.out)
    return 0
