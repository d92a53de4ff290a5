"""What the benchmark scripts share: options, the environment record, run comparison, tables.

Every script in this folder runs as ``python benchmarks/<script>.py [--quick] [--json PATH]``
(the folder is then on ``sys.path``, so ``from common import ...`` needs no path juggling). Each has
a ``--quick`` mode of a few seconds that the test suite runs (tests/system/test_benchmarks.py), so a
benchmark that breaks is a failing test, not a surprise. Timings are never asserted: the machine is
shared and noisy, which is why every script measures ratios side by side in one run.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import statistics
from pathlib import Path

SOLVERS = ("llm", "coupled", "iterative")


def add_common_arguments(
    parser: argparse.ArgumentParser, quick: str, repeats: int | None = None
) -> None:
    """``--quick`` (help text ``quick`` says what it shrinks), ``--json PATH`` and, if ``repeats``
    is given, ``--repeats N`` with that default."""
    if repeats is not None:
        parser.add_argument(
            "--repeats",
            type=int,
            default=repeats,
            help=f"timed runs of each case, interleaved (default {repeats})",
        )
    parser.add_argument("--quick", action="store_true", help=f"smoke test: {quick}")
    parser.add_argument("--json", type=Path, metavar="PATH", help="also write the numbers here")


def write_json(path: Path | None, data: dict) -> None:
    """Write ``data`` as indented JSON to ``path`` (nothing if None) and say so."""
    if path is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")
    print(f"Wrote {path}")


def environment() -> dict:
    """What the numbers depend on besides the code."""
    import numpy as np
    import scipy

    from railvbi import __version__

    threads = {
        k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    }
    return {
        "railvbi": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "thread_env": {k: v for k, v in threads.items() if v is not None},
        "loadavg_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


def timed_run(sc, solver: str):
    """One in-process run (``railvbi.analysis.run.run_scenario``), the previous run's garbage
    collected."""
    from railvbi.analysis.run import run_scenario

    gc.collect()
    return run_scenario(sc, solver)


def column_rel_diff(a, b) -> list[tuple[float, str]]:
    """Per history column but t of two RunResults: max|a - b| / max|a| (max|a - b| if a is
    zero), largest first."""
    import numpy as np

    if a.columns != b.columns or a.data.shape != b.data.shape:
        raise ValueError("runs to compare have different columns or lengths")
    out = []
    for i, name in enumerate(a.columns):
        if name == "t":
            continue
        scale = float(np.max(np.abs(a.data[:, i])))
        diff = float(np.max(np.abs(a.data[:, i] - b.data[:, i])))
        out.append((diff / scale if scale > 0.0 else diff, name))
    out.sort(reverse=True)
    return out


def quantity(name: str) -> str:
    """Kind of a history column: displacement, acceleration or contact force."""
    if name.endswith(".force"):
        return "contact force"
    if name.endswith(".a") or name.startswith("bridge.az@"):
        return "acceleration"
    return "displacement"


def by_quantity(rel: list[tuple[float, str]], kind=quantity) -> dict[str, tuple[float, str]]:
    """The worst column of each kind (``kind(name)``); ``rel`` is sorted largest first."""
    out: dict[str, tuple[float, str]] = {}
    for value, name in rel:
        out.setdefault(kind(name), (value, name))
    return out


def ratios(per_step: dict, a, b) -> dict[str, float]:
    """Time of case ``a`` over case ``b`` (lists of per-repeat times, run interleaved): from the
    medians, the mins, and the median of the per-repeat ratios."""
    return {
        "median": statistics.median(per_step[a]) / statistics.median(per_step[b]),
        "min": min(per_step[a]) / min(per_step[b]),
        "paired_median": statistics.median(x / y for x, y in zip(per_step[a], per_step[b], strict=True)),
    }


def ratio_text(r: dict[str, float]) -> str:
    """A ratio of :func:`ratios` for a table."""
    return f"{r['median']:6.2f} (medians) {r['min']:6.2f} (mins) {r['paired_median']:6.2f} (paired)"


def table(headers: list[str], rows: list[list[str]]) -> str:
    """A plain text table: right-aligned columns, a header line, a rule."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(headers, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(lines)


def floor_run(sc) -> dict:
    """The minimal numerical work of an llm step on ``sc``'s own subsystems, timed over every step
    of the run (issue 11, target 3): straight-line kernel calls on the arrays of an initialized
    ``Simulation``, none of the solvers' object layers. Per step: the bridge's free response (one
    product with the stacked state and one back-substitution), d^B from the contact rows, F^B of
    the contacts on the deck (the bridge's own kernel), every vehicle group's free response and
    d^V (one stacked product each; with lateral creep on an alignment irregularity the rail
    heading's term too), the n_c x n_c Cholesky solve of FV + FB (LU where F^V is not
    symmetric: linear creep, as the solver does), the vehicles' and the
    bridge's back-substitutions and Newmark updates. The contact rows are part of the floor (issue
    11 lists them): the bridge's kernel tabulates them in blocks of steps inside the clock, as the
    solver does. Moving forces are not part of the floor.

    Also times the history recording an in-process run adds per step (``HistoryRecorder.record``
    and its block writes, ``flush``, on the run's columns, deck points included).
    Returns {"us_per_step", "cpu_us_per_step" (this thread's CPU time: steadier than the wall
    time on a loaded machine), "history_us_per_step"}.
    """
    import time

    import numpy as np
    import scipy.linalg as sla

    from railvbi.analysis.history import HistoryRecorder, history_columns
    from railvbi.analysis.run import build_simulation
    from railvbi.scenario.model import is_deck_label

    train = sc.build_train()
    n = sc.n_steps(train)
    # the run's monitors (run_scenario adds the deck points for the EN verdict): the floor does
    # not read them, the history recording timed below does
    added = not any(is_deck_label(m.label) for m in sc.monitors)
    run_sc = sc.with_deck() if added else sc
    groups = (len(sc.monitors), len(run_sc.monitors) - len(sc.monitors)) if added else None
    sim = build_simulation(run_sc, train, n, monitor_groups=groups)  # as run_scenario builds it
    sim.initialize()
    b = sim.bridge
    ib = b.integrator
    nB, n_c = b.model.n_dof, sim.n_c
    groups = [(g, c, g.count, g.n_dof) for g, _, c in sim.groups]
    S = [g.S.copy() for g, *_ in groups]
    terms = [g.free_response_terms for g, *_ in groups]
    heading = [g.heading_terms for g, *_ in groups]  # lateral creep on an alignment irregularity
    af = sim.params.alpha_f
    s = b.s.copy()
    FV, r = sim.FV, sim.r_table
    dposv = sla.lapack.dposv
    # F^V is not symmetric with linear creep (car3d): the solver factors it by LU, so does the floor
    solve = (lambda A, b: dposv(A, b)[1]) if sim.symmetric else (lambda A, b: dgesv(A, b)[2])
    dgesv = sla.lapack.dgesv
    mm = np.matmul
    b._rows_block = -1  # every block of contact rows tabulated inside the clock
    gc.collect()
    t0, c0 = time.perf_counter(), time.thread_time()
    for k in range(1, n + 1):
        dofs, vals = b.contact_rows(k)  # tabulated in blocks of steps, as the solver does
        du = ib.P @ s if ib.P is not None else ib.solve(ib.Kbar @ s)
        dB = (vals * (s[:nB] + du)[dofs]).sum(axis=1)
        FB = np.zeros((n_c, n_c))
        o = b.contacts_on(k)
        if o.size:
            FB[np.ix_(o, o)] = b._flexibility_on(dofs[o], vals[o])
        dV = np.empty(n_c)
        dus = []
        for j, (g, c, _, nv) in enumerate(groups):
            P_g, c_g, WT_g = terms[j]
            du_v = mm(P_g, S[j][:, :, None])[:, :, 0] + c_g
            if heading[j] is not None:
                GH, H = heading[j]
                h = (1 - af) * H[k + 1] + af * H[k] if af else H[k + 1]
                du_v += mm(GH, h[:, :, None])[:, :, 0]
            dV[c] = (mm(WT_g, (S[j][:, :nv] + du_v)[:, :, None])[:, :, 0] + g.rail_offset).ravel()
            dus.append(du_v)
        lam = solve(FV + FB, dB + r[k] - dV)
        for j, (g, c, N, _) in enumerate(groups):
            du_v = dus[j] + mm(g.G, lam[c].reshape(N, -1)[:, :, None])[:, :, 0]
            S[j] = g.integrator.update_stacked(S[j], du_v)
        load = np.bincount(dofs.ravel(), weights=(vals * lam[:, None]).ravel(), minlength=nB)
        s = ib.update_stacked(s, du - ib.solve(load))
    floor = (time.perf_counter() - t0) / n
    floor_cpu = (time.thread_time() - c0) / n
    # the history recording of the run: its columns (with the deck points) kept per step and
    # written in blocks (HistoryRecorder.flush); the floor above left sim's own state as it was
    data = np.empty((n + 1, len(history_columns(train, run_sc.monitors, sc.monitor_components))))
    rec = HistoryRecorder(sim, data)
    t0 = time.perf_counter()
    for k in range(n + 1):
        rec.record(k)
    rec.flush()
    hist = (time.perf_counter() - t0) / (n + 1)
    return {
        "us_per_step": floor * 1e6,
        "cpu_us_per_step": floor_cpu * 1e6,
        "history_us_per_step": hist * 1e6,
    }
