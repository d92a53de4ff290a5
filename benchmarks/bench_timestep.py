"""The time step rule against the exact engine: filtered peak deck accelerations of the step
engine (FE beam, average acceleration) and the exact modal engine (``--engine fast``) at the
step the rule chooses (80 steps per cut-off period) and at 40 and 20 steps, on 10, 15 and 40 m
spans, each HSLM-A train at its governing speed (found by the fast engine at 0.5 ms, 120 to 420
km/h every 10 km/h). Prints the relative difference step/fast - 1 per case and the worst per
span and step. ``--quick``: one train per span, the rule's step only.
"""

from __future__ import annotations

import argparse

import numpy as np
from common import add_common_arguments, environment, write_json

from railvbi.scenario.load import validate
from railvbi.scenario.timestep import SAMPLES_PER_CUTOFF_PERIOD, time_step_rule
from railvbi.standards import en1991
from railvbi.sweeps.engines import fast_engine, step_engine

SPANS = {  # span [m]: mass [kg/m], EI [N m^2], EN 1991-2 Table 6.6 bridge type
    10: (1.2e4, 4.86e9, "reinforced_concrete"),
    15: (1.0e4, 6.0e9, "steel_composite"),
    40: (2.0e4, 1.867e11, "prestressed_concrete"),
}


def scenario(L: int, speed_kmh: float, train: str, dt: float | None):
    m, EI, kind = SPANS[L]
    run: dict = {"speed": speed_kmh / 3.6, "integrator": "newmark"}
    if dt is not None:
        run["dt"] = dt
    bridge = {"kind": "beam", "spans": [float(L)], "EI": EI, "mass": m, "elements_per_span": 20}
    bridge["damping"] = {"kind": "en1991", "bridge_type": kind, "delta_zeta": True}
    return validate({"run": run, "bridge": bridge, "train": {"preset": train, "model": "moving_force"}})


def peak(sc, engine) -> float:
    fc = time_step_rule(sc).cutoff_hz
    return float(np.abs(en1991.filter_acceleration(engine(sc).a, sc.run["dt"], fc)).max())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    add_common_arguments(p, "one train per span at the rule's step")
    args = p.parse_args()
    trains = ["HSLM-A3"] if args.quick else [f"HSLM-A{i}" for i in range(1, 11)]
    factors = [1] if args.quick else [1, 2, 4]  # the rule's step, x2 (40 per period), x4 (20)
    out: dict = {"environment": environment(), "spans": {}}
    print(
        f"{'span':>5} {'train':>9} {'km/h':>5} {'steps/period':>12} {'dt [ms]':>8} "
        f"{'fast':>8} {'step':>8} {'step/fast - 1':>13}"
    )
    for L in SPANS:
        rule = time_step_rule(scenario(L, 200, "HSLM-A1", None))
        cases = []
        for t in trains:
            speeds = [200.0] if args.quick else list(range(120, 421, 10))
            best = max((peak(scenario(L, v, t, 0.0005), fast_engine), v) for v in speeds)
            cases.append((t, best[1]))
        worst = {}
        for k in factors:
            dt = rule.dt * k
            rels = []
            for t, v in cases:
                sc = scenario(L, v, t, dt)
                pf, ps = peak(sc, fast_engine), peak(sc, step_engine)
                rels.append(ps / pf - 1.0)
                n = SAMPLES_PER_CUTOFF_PERIOD / k
                print(
                    f"{L:>5} {t:>9} {v:>5g} {n:>12g} {1e3 * dt:>8.3g} {pf:>8.4f} {ps:>8.4f} "
                    f"{rels[-1]:>+13.3%}"
                )
            worst[f"{SAMPLES_PER_CUTOFF_PERIOD / k:g}"] = max(abs(r) for r in rels)
        out["spans"][str(L)] = {"cutoff_hz": rule.cutoff_hz, "dt_rule": rule.dt, "worst": worst}
    print()
    for L, d in out["spans"].items():
        text = ", ".join(f"{n} steps/period: {w:.3%}" for n, w in d["worst"].items())
        print(f"{L} m span (cut-off {d['cutoff_hz']:.4g} Hz): worst |step/fast - 1| {text}")
    write_json(args.json, out)


if __name__ == "__main__":
    main()
