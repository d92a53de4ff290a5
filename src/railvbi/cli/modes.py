"""``railvbi modes SCENARIO``: natural frequencies of the bridge and of each vehicle."""

from __future__ import annotations

import argparse
import json

MAX_COUNT = 1000
MAX_DOFS = 200_000  # bridge DOFs above which `modes` needs --force (a sparse eigensolve of minutes)


def mode_count(text: str) -> int:
    """``--count``: an integer from 1 to MAX_COUNT (argparse reports anything else, exit 2)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer (got {text!r})") from None
    if not 1 <= n <= MAX_COUNT:
        raise argparse.ArgumentTypeError(f"must be from 1 to {MAX_COUNT} (got {n})")
    return n


def add_parser(sub) -> None:
    """The ``modes`` subcommand and its options."""
    m = sub.add_parser("modes", help="natural frequencies of the bridge and the vehicles")
    m.add_argument("scenario")
    m.add_argument("--json", action="store_true", help="print JSON")
    m.add_argument(
        "--count", type=mode_count, default=6, help=f"bridge modes to list, 1 to {MAX_COUNT} (default 6)"
    )
    m.add_argument("--set", action="append", metavar="KEY=VALUE")
    m.add_argument(
        "--hunting",
        action="store_true",
        help="also the linear critical (hunting) speed of each car3d on rigid track, with the "
        "[contact] conicity and creep coefficients",
    )
    m.add_argument(
        "--force",
        action="store_true",
        help=f"compute the modes of a bridge above {MAX_DOFS:,} DOFs (refused otherwise)",
    )
    m.set_defaults(func=run)


def run(args) -> int:
    """Print the modes (text or ``--json``)."""
    from railvbi.analysis.modes import scenario_modes
    from railvbi.analysis.state_guard import ModelError, numerics, value_hint
    from railvbi.analysis.work import WorkRefused, bridge_size
    from railvbi.scenario.load import load_scenario

    sc = load_scenario(args.scenario, args.set or ())
    n_dof = bridge_size(sc)[0]
    if n_dof > MAX_DOFS and not args.force:
        raise WorkRefused(
            f"{sc.path}: modes refused: the bridge has about {n_dof:,} DOFs, more than "
            f"{MAX_DOFS:,} (--force computes them anyway)"
        )

    def error(problem: str) -> Exception:
        return ModelError(
            f"{sc.path}: the modes cannot be computed from these values: {problem}; {value_hint(sc)}"
        )

    with numerics(error):
        report = scenario_modes(sc, args.count)
        if args.hunting:
            from railvbi.analysis.modes import hunting_report

            report["hunting"] = hunting_report(sc)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    spans = f", spans {sc.bridge['spans']}" if "spans" in sc.bridge else ""
    print(f"bridge: {sc.bridge_length:g} m{spans}")
    types = report["bridge"].get("mode_types") or [""] * len(report["bridge"]["frequencies_hz"])
    for i, (f, kind) in enumerate(zip(report["bridge"]["frequencies_hz"], types, strict=True), 1):
        print(f"  mode {i:2d}  {f:10.4f} Hz  {kind}".rstrip())
    for names, v in _groups(report["vehicles"]):
        if not v["modes"]:
            if v["kind"] == "external":
                print(f"{names} (external): its own process's model: not known here")
            else:
                print(f"{names} ({v['kind']}): no DOFs")
            continue
        print(f"{names} ({v['kind']}), wheels held on a rigid rail:")
        for m in v["modes"]:
            print(f"  {m['frequency_hz']:10.4f} Hz  {m['dominant_dof']}")
    for h in report.get("hunting", []):
        lo, hi = h["bracket_m_s"]
        where = f"vehicle{h['index']} (car3d, conicity {h['conicity']:g}), rigid track"
        if h["critical_speed_m_s"] is None:
            print(f"{where}: no hunting between {lo:g} and {hi:g} m/s")
        else:
            print(
                f"{where}: linear critical speed {h['critical_speed_m_s']:.2f} m/s "
                f"({h['critical_speed_km_h']:.1f} km/h), hunting at {h['frequency_hz']:.2f} Hz; "
                f"the scenario's {h['speed_m_s']:g} m/s is {100 * h['speed_fraction']:.0f} % of it "
                f"(margin {h['margin_m_s']:.2f} m/s)"
            )
    return 0


def _groups(vehicles: list[dict]) -> list[tuple[str, dict]]:
    """Identical vehicles (same kind and modes) as one entry: ("vehicle0-49 (50 vehicles)", v)."""
    groups: dict[str, list[dict]] = {}
    for v in vehicles:
        key = json.dumps([v["kind"], v["modes"]], sort_keys=True)
        groups.setdefault(key, []).append(v)
    out = []
    for vs in groups.values():
        idx = [v["index"] for v in vs]
        if len(idx) == 1:
            names = f"vehicle{idx[0]}"
        elif idx == list(range(idx[0], idx[-1] + 1)):
            names = f"vehicle{idx[0]}-{idx[-1]} ({len(idx)} identical vehicles)"
        else:
            names = f"vehicles {', '.join(map(str, idx))} ({len(idx)} identical)"
        out.append((names, vs[0]))
    return out
