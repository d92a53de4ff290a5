"""PNG plots of a run's output folder (``railvbi plot DIR``).

Reads ``DIR/histories.csv`` (and ``DIR/summary.json`` for the title -- scenario, solver, speed --
and the EN data, if present) and writes:

- ``deck.png``: deck deflection [mm] and deck acceleration [m/s^2] at each monitor against t, the
  acceleration raw and EN-filtered (railvbi.standards.en1991: cut-off max(30 Hz, 1.5 f1, f3) from
  summary.json, 30 Hz without it) with the EN 1990 deck limit; on 3D bridges the lateral
  deflection and acceleration in panels of their own;
- ``contact_forces.png``: one panel per vehicle with DOFs (at most MAX_PANELS, evenly chosen),
  vertical wheel forces [kN] with each wheel's static load (its value at t = 0, where every
  vehicle is in static equilibrium) dashed, and for car3d the lateral wheelset forces H in a
  panel of their own; moving forces alone: their constant loads in one panel;
- ``carbody.png``: car-body vertical acceleration per vehicle with the EN 1990 comfort levels (and
  pitch acceleration, if present); not written when no vehicle has a ``body`` DOF;
- ``wheels.png`` (car3d only): derailment coefficient Q/P and wheel unloading dP/P per vehicle
  (max over its wheels) against their limits 0.8 and 0.6 (docs/parameters.md §6, unconfirmed);
- ``contact.png`` (compliant contact only: histories with ``contact<j>.state`` columns): per
  vehicle (at most MAX_PANELS) the vertical wheel forces P [kN] and the contact state of each
  wheel against t (dark: in contact; white: lifted), with the vehicle's lift-off count.

Uses matplotlib's object API with the Agg canvas (no pyplot, no global figure state). Each PNG is
written to a temporary name in ``DIR`` and moved into place, so a file is never seen half-written.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import warnings
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from railvbi.analysis.history import read_histories

DPI = 120
WIDTH = 10.0  # figure width [in]
MAX_LEGEND_LINES = 8
MAX_PANELS = 12  # vehicle panels in contact_forces.png

_UY = re.compile(r"^bridge\.uy@(.+)$")
_WHEEL = re.compile(r"^vehicle(\d+)\.wheelset(\d+)\.(P_L|P_R|H|QP_L|QP_R|dPP_L|dPP_R|Q_L|Q_R)$")

_UZ = re.compile(r"^bridge\.uz@(.+)$")
_CONTACT = re.compile(r"^vehicle(\d+)\.contact(\d+)\.force$")
_STATE = re.compile(r"^vehicle(\d+)\.contact(\d+)\.state$")
_BODY = re.compile(r"^vehicle(\d+)\.body\.(z|pitch)\.a$")


def plot_results(out_dir) -> list[Path]:
    """Write deck.png, contact_forces.png, carbody.png (if a vehicle has a body DOF),
    wheels.png (car3d) and contact.png (compliant contact); return them.

    Raises ValueError if ``out_dir/histories.csv`` has no ``t`` column or no rows.
    """
    out = Path(out_dir)
    columns, data = _load(out / "histories.csv")
    return [_save(fig, out / name) for name, fig in figures(columns, data, _summary(out)).items()]


def figures(columns, data: np.ndarray, summary: dict | None = None) -> dict[str, Figure]:
    """The plots of a run as matplotlib Figures, by file name (``deck.png``, ``contact_forces.png``,
    and ``carbody.png``, ``wheels.png``, ``contact.png`` where they apply): the histories
    ``columns``/``data`` of a run and its summary (for the title, the EN data and the static
    loads; defaults without it)."""
    summary = summary if isinstance(summary, dict) else {}
    title = _suptitle(summary)
    col = {name: data[:, i] for i, name in enumerate(columns)}
    out: dict[str, Figure] = {}
    # Long runs: let Agg split long paths instead of failing with "exceeded cell block limit".
    with matplotlib.rc_context({"agg.path.chunksize": 10000}):
        out["deck.png"] = _deck_figure(columns, col, title, _en_data(summary))
        out["contact_forces.png"] = _contact_figure(columns, col, title, _static_loads(summary))
        for name, make in (
            ("carbody.png", _carbody_figure),
            ("wheels.png", lambda c, d, t: _wheels_figure(c, d, t, summary)),
            ("contact.png", _contact_state_figure),
        ):
            fig = make(columns, col, title)
            if fig is not None:
                out[name] = fig
    return out


# ---------------------------------------------------------------------------------------------
# input


def _load(path: Path) -> tuple[list[str], np.ndarray]:
    """(columns, data) of histories.csv, checked for a ``t`` column and at least one row."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # numpy: "input contained no data"
        columns, data = read_histories(path)
    if "t" not in columns:
        raise ValueError(f"{path}: no 't' column in the header")
    if data.shape[0] == 0 or data.size == 0:
        raise ValueError(f"{path}: no data rows (header only)")
    if data.shape[1] != len(columns):
        raise ValueError(f"{path}: {data.shape[1]} values per row but {len(columns)} columns")
    return columns, data


def _read_summary(path: Path) -> str:
    """summary.json's text; OSError for anything but a regular file of at most 64 MiB (a FIFO
    there blocked `railvbi plot` forever)."""
    from railvbi.errors import input_file_problem

    problem = input_file_problem(path, 64 << 20)
    if problem is not None:
        raise OSError(problem)
    return path.read_text(encoding="utf-8")


def _summary(out: Path) -> dict:
    """summary.json of an output folder as a dict ({} if missing or unreadable)."""
    try:
        summary = json.loads(_read_summary(out / "summary.json"))
    except (OSError, ValueError):
        return {}
    return summary if isinstance(summary, dict) else {}


def _suptitle(summary: dict) -> str | None:
    """``<scenario file> - solver <solver>`` from a run's summary; None without them."""
    parts = []
    if summary.get("scenario"):
        parts.append(Path(str(summary["scenario"])).name)
    if summary.get("solver"):
        parts.append(f"solver: {summary['solver']}")
    speed = summary.get("speed")
    if isinstance(speed, int | float) and not isinstance(speed, bool):
        parts.append(f"v = {3.6 * speed:.4g} km/h")
    return " \u2014 ".join(parts) or None


def _static_loads(summary: dict) -> dict[str, list[float]]:
    """The summary's ``static_contact_forces`` (empty without it)."""
    out = summary.get("static_contact_forces")
    return out if isinstance(out, dict) else {}


def _en_data(summary: dict) -> dict:
    """The summary's ``en1991`` (cut-off and deck limit); defaults (30 Hz, 3.5 m/s^2) without it."""
    try:
        en = summary["en1991"]
        return {
            "cutoff": float(en["acceleration_cutoff_hz"]),
            "limit": float(en["deck_acceleration_limit"]),
            "form": str(en["track_form"]),
            "dt": float(summary["dt"]),
        }
    except (ValueError, KeyError, TypeError):
        return {"cutoff": 30.0, "limit": 3.5, "form": "ballasted (assumed)", "dt": None}


# ---------------------------------------------------------------------------------------------
# figures


def _new_figure(nrows: int, height: float, title: str | None, t: np.ndarray):
    """A Figure on an Agg canvas with ``nrows`` stacked axes sharing t (gridded, t labelled)."""
    fig = Figure(figsize=(WIDTH, height), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = list(fig.subplots(nrows, 1, sharex=True, squeeze=False)[:, 0])
    if title:
        fig.suptitle(title)
    for ax in axes:
        ax.grid(True, alpha=0.4)
    axes[-1].set_xlabel("t [s]")
    if t.size > 1 and t[-1] > t[0]:
        axes[-1].set_xlim(float(t[0]), float(t[-1]))
    return fig, axes


def _no_data(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.4")


def _legend(ax, n_entries: int) -> None:
    ax.legend(loc="best", fontsize="small", ncol=max(1, -(-n_entries // 8)))


def _vehicle_colors(n: int) -> list:
    """One distinct colour per vehicle (tab10 up to 10 vehicles, a continuous map beyond)."""
    if n <= 10:
        return [matplotlib.colormaps["tab10"](i) for i in range(n)]
    return [matplotlib.colormaps["viridis"](x) for x in np.linspace(0.0, 0.95, n)]


def _deck_figure(columns, col, title, en: dict | None = None) -> Figure:
    """Deck deflection [mm] and acceleration (raw and EN-filtered, with the limit) [m/s^2] at each
    monitor; lateral ones (3D bridges) in their own panels."""
    from railvbi.standards.en1991 import filter_acceleration

    en = en or {"cutoff": 30.0, "limit": 3.5, "form": "ballasted (assumed)", "dt": None}
    t = col["t"]
    labels = [m.group(1) for c in columns if (m := _UZ.match(c))]
    lateral = [m.group(1) for c in columns if (m := _UY.match(c))]
    nrows = 2 + (2 if lateral else 0)
    fig, axes = _new_figure(nrows, 3.5 * nrows, title, t)
    ax_u, ax_a = axes[0], axes[1]
    dt = en["dt"] or (float(t[1] - t[0]) if t.size > 1 else 1.0)
    colors = _vehicle_colors(max(1, len(labels)))
    for i, label in enumerate(labels):
        ax_u.plot(t, col[f"bridge.uz@{label}"] * 1e3, lw=1.0, color=colors[i], label=f"x = {label} m")
        az = col.get(f"bridge.az@{label}")
        if az is not None:
            ax_a.plot(t, az, lw=0.5, color=colors[i], alpha=0.35)
            if t.size > 1:
                af = filter_acceleration(az, dt, en["cutoff"])
                ax_a.plot(t, af, lw=1.0, color=colors[i], label=f"x = {label} m, filtered")
    for sign in (1, -1):
        ax_a.axhline(
            sign * en["limit"],
            color="red",
            lw=1.2,
            ls="--",
            label=f"EN 1990 limit {en['limit']:g} m/s² ({en['form']})" if sign > 0 else None,
        )
    ax_u.set_title("Deck vertical deflection at the monitors")
    ax_u.set_ylabel("deflection u$_z$ [mm] (up +)")
    ax_a.set_title(
        f"Deck vertical acceleration: raw (light) and filtered at {en['cutoff']:.4g} Hz "
        "(zero-phase Butterworth, EN 1991-2 cut-off)"
    )
    ax_a.set_ylabel("acceleration a$_z$ [m/s²] (up +)")
    if labels:
        _legend(ax_u, len(labels))
        _legend(ax_a, len(labels) + 1)
        amax = max(
            float(np.abs(col[f"bridge.az@{lb}"]).max()) for lb in labels if f"bridge.az@{lb}" in col
        )
        if amax < 0.3 * en["limit"]:  # keep the response readable; the limit is stated in the legend
            ax_a.set_ylim(-1.2 * max(amax, 1e-12), 1.2 * max(amax, 1e-12))
    else:
        _no_data(ax_u, "no bridge monitors in histories.csv")
        _no_data(ax_a, "no bridge monitors in histories.csv")
    if lateral:
        ax_uy, ax_ay = axes[2], axes[3]
        for i, label in enumerate(lateral):
            c = colors[i % len(colors)]
            ax_uy.plot(t, col[f"bridge.uy@{label}"] * 1e3, lw=1.0, color=c, label=f"x = {label} m")
            ay = col.get(f"bridge.ay@{label}")
            if ay is not None:
                ax_ay.plot(t, ay, lw=0.8, color=c, label=f"x = {label} m")
        ax_uy.set_title("Deck lateral deflection at the monitors")
        ax_uy.set_ylabel("deflection u$_y$ [mm] (left +)")
        ax_ay.set_title("Deck lateral acceleration at the monitors (raw)")
        ax_ay.set_ylabel("acceleration a$_y$ [m/s²] (left +)")
        _legend(ax_uy, len(lateral))
        _legend(ax_ay, len(lateral))
    fig.tight_layout()
    return fig


def _vehicle_forces(columns) -> dict[int, dict[str, list[tuple[str, str, int]]]]:
    """Per vehicle: {"vertical": [(label, column, contact j)], "lateral": [...]} of its wheel
    forces (car3d: the wheelset P_L, P_R and H columns; others: contact<j>)."""
    out: dict[int, dict[str, list[tuple[str, str, int]]]] = {}
    car3d = set()
    for c in columns:
        if m := _WHEEL.match(c):
            k, i, name = int(m.group(1)), int(m.group(2)), m.group(3)
            car3d.add(k)
            d = out.setdefault(k, {"vertical": [], "lateral": []})
            if name in ("P_L", "P_R"):
                j = 3 * (i - 1) + (0 if name == "P_L" else 1)
                d["vertical"].append((f"ws{i} {'left' if name == 'P_L' else 'right'}", c, j))
            elif name == "H":
                d["lateral"].append((f"ws{i} H", c, 3 * (i - 1) + 2))
    for c in columns:
        if (m := _CONTACT.match(c)) and int(m.group(1)) not in car3d:
            k, j = int(m.group(1)), int(m.group(2))
            out.setdefault(k, {"vertical": [], "lateral": []})["vertical"].append(
                (f"wheel {j + 1}", c, j)
            )
    return out


def _has_dofs(columns, k: int) -> bool:
    prefix = f"vehicle{k}."
    return any(c.startswith(prefix) and (c.endswith(".u") or c.endswith(".a")) for c in columns)


def _contact_figure(columns, col, title, static: dict | None = None) -> Figure:
    """Wheel-rail forces [kN]: one panel per vehicle with DOFs (vertical; lateral apart), the
    static load dashed (summary.json ``static_contact_forces``; without it the value at t = 0);
    moving forces alone: their loads in one panel."""
    static = static or {}
    t = col["t"]
    forces = _vehicle_forces(columns)
    vehicles = [k for k in sorted(forces) if _has_dofs(columns, k)]
    if not vehicles:
        fig, (ax,) = _new_figure(1, 4.0, title, t)
        loads = [(k, c) for k in sorted(forces) for _, c, _ in forces[k]["vertical"]]
        ax.set_title(f"Moving forces: {len(loads)} constant loads")
        ax.set_ylabel("load [kN] (downward)")
        for _, c in loads[:MAX_LEGEND_LINES]:
            ax.plot(t, col[c] / 1e3, lw=1.0)
        if not loads:
            _no_data(ax, "no contacts in histories.csv")
        fig.tight_layout()
        return fig
    shown = vehicles
    if len(vehicles) > MAX_PANELS:
        idx = np.unique(np.linspace(0, len(vehicles) - 1, MAX_PANELS).round().astype(int))
        shown = [vehicles[i] for i in idx]
    lateral = any(forces[k]["lateral"] for k in shown)
    ncols = 2 if lateral else 1
    fig = Figure(figsize=(WIDTH, 1.0 + 2.2 * len(shown)), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(shown), ncols, sharex=True, squeeze=False)
    note = "" if len(shown) == len(vehicles) else f" ({len(shown)} of {len(vehicles)} vehicles)"
    fig.suptitle((title + " \u2014 " if title else "") + "wheel-rail forces" + note)
    for row, k in enumerate(shown):
        ax = axes[row, 0]
        colors = _vehicle_colors(max(1, len(forces[k]["vertical"])))
        known = static.get(f"vehicle{k}")
        for (label, c, j), color in zip(forces[k]["vertical"], colors, strict=True):
            ax.plot(t, col[c] / 1e3, lw=0.8, color=color, label=label)
            ref = known[j] if known is not None and j < len(known) else col[c][0]
            ax.axhline(ref / 1e3, color=color, lw=0.8, ls="--", alpha=0.7)
        ax.set_ylabel(f"vehicle {k}\n[kN]")
        ax.grid(True, alpha=0.4)
        if row == 0:
            ax.set_title("vertical wheel forces (compression +; dashed: static load)", fontsize="medium")
            _legend(ax, len(forces[k]["vertical"]))
        if lateral:
            axl = axes[row, 1]
            for label, c, _ in forces[k]["lateral"]:
                axl.plot(t, col[c] / 1e3, lw=0.8, label=label)
            axl.grid(True, alpha=0.4)
            if row == 0:
                axl.set_title("lateral wheelset forces H (+y on the wheelset)", fontsize="medium")
                _legend(axl, len(forces[k]["lateral"]))
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.tight_layout(rect=(0, 0, 1, 0.98))
    return fig


def _carbody_figure(columns, col, title) -> Figure | None:
    """Car-body vertical (and pitch) acceleration per vehicle; None if no vehicle has a body."""
    t = col["t"]
    z: list[tuple[int, str]] = []
    pitch: list[tuple[int, str]] = []
    for c in columns:
        if m := _BODY.match(c):
            (z if m.group(2) == "z" else pitch).append((int(m.group(1)), c))
    if not z and not pitch:
        return None
    series = [
        (cols, name, unit)
        for cols, name, unit in (
            (z, "vertical", "body a$_z$ [m/s²] (up +)"),
            (pitch, "pitch", "body pitch acc. [rad/s²]"),
        )
        if cols
    ]
    fig, axes = _new_figure(len(series), 3.5 + 3.0 * len(series), title, t)
    vehicles = sorted({k for k, _ in z + pitch})
    color = dict(zip(vehicles, _vehicle_colors(len(vehicles)), strict=True))
    lw = 1.0 if len(vehicles) <= MAX_LEGEND_LINES else 0.7
    from railvbi.standards.en1991 import COMFORT_LEVELS

    for ax, (cols, name, unit) in zip(axes, series, strict=True):
        for k, c in cols:
            ax.plot(t, col[c], lw=lw, color=color[k], label=f"vehicle {k}")
        ax.set_title(f"Car-body {name} acceleration")
        ax.set_ylabel(unit)
        if name == "vertical":
            peak = max(float(np.abs(col[c]).max()) for _, c in cols)
            for level, value in COMFORT_LEVELS:
                if value <= 2.5 * max(peak, 0.2):
                    ax.axhline(value, color="0.4", lw=0.8, ls="--")
                    ax.text(
                        t[0], value, f" EN 1990 {level} {value:g} m/s²", va="bottom", fontsize="x-small"
                    )
        _legend(ax, len(cols))
    fig.tight_layout()
    return fig


def _processed(columns, col, summary: dict, k: int):
    """The EN 14363-processed series of car3d vehicle k (``railvbi.standards.en14363``): (t, Y/Q
    max over its wheels, dQ/Q0 max over its wheels, |sum Y| max over its wheelsets [kN], the
    largest Prud'homme limit of its wheelsets [kN]), or None without the summary's speed and static
    loads."""
    from railvbi.standards import en14363

    try:
        speed = float(summary["speed"])
        static = np.asarray(summary["static_contact_forces"][f"vehicle{k}"], float)
    except (KeyError, TypeError, ValueError):
        return None
    t = col["t"]
    if t.size < 2 or static.size != 12:
        return None
    dt = float(t[1] - t[0])
    n = en14363.window_samples(speed, dt)
    Q, Y, S, Q0, limits = [], [], [], [], []
    for i in range(1, 5):
        base = f"vehicle{k}.wheelset{i}"
        for side, j in (("L", 3 * (i - 1)), ("R", 3 * (i - 1) + 1)):
            Q.append(col[f"{base}.P_{side}"])
            Y.append(col[f"{base}.Q_{side}"])
            Q0.append(static[j])
        S.append(col[f"{base}.H"])
        limits.append(10.0 + (static[3 * (i - 1)] + static[3 * (i - 1) + 1]) / 3e3)
    Qf, Yf = en14363.low_pass(np.column_stack(Q), dt), en14363.low_pass(np.column_stack(Y), dt)
    Sf = en14363.low_pass(np.column_stack(S), dt)
    Q0a = np.array(Q0)
    yq = en14363.sliding_mean(np.abs(Yf) / np.maximum(Qf, en14363.QP_FLOOR * Q0a), n).max(axis=1)
    dq = en14363.sliding_mean((Q0a - Qf) / Q0a, n).max(axis=1)
    sy = np.abs(en14363.sliding_mean(Sf, n)).max(axis=1) / 1e3
    half = n // 2 if t.size >= n else 0
    return t[half : half + yq.size], yq, dq, sy, max(limits)


def _wheels_figure(columns, col, title, summary: dict | None = None) -> Figure | None:
    """car3d: Q/P and dP/P per vehicle (max over its wheels, raw per sample) against 0.8 and 0.6,
    with the EN 14363-processed Y/Q and dQ/Q0 (20 Hz low-pass, 2 m sliding mean) dashed where the
    summary gives the speed and the static loads, and a third panel with the processed sum Y per
    vehicle (max over its wheelsets) against Prud'homme's limit; else None."""
    t = col["t"]
    qp: dict[int, list[str]] = {}
    dpp: dict[int, list[str]] = {}
    for c in columns:
        if m := _WHEEL.match(c):
            k, name = int(m.group(1)), m.group(3)
            if name.startswith("QP"):
                qp.setdefault(k, []).append(c)
            elif name.startswith("dPP"):
                dpp.setdefault(k, []).append(c)
    if not qp:
        return None
    vehicles = sorted(qp)
    processed = {k: _processed(columns, col, summary or {}, k) for k in vehicles}
    has_processed = all(p is not None for p in processed.values())
    fig, axes = _new_figure(3 if has_processed else 2, 10.5 if has_processed else 7.0, title, t)
    ax_q, ax_d = axes[0], axes[1]
    color = dict(zip(vehicles, _vehicle_colors(len(vehicles)), strict=True))
    for k in vehicles:
        ax_q.plot(
            t, np.max([col[c] for c in qp[k]], axis=0), lw=0.7, color=color[k], label=f"vehicle {k}"
        )
        ax_d.plot(
            t, np.max([col[c] for c in dpp[k]], axis=0), lw=0.7, color=color[k], label=f"vehicle {k}"
        )
    if has_processed:
        ax_s = axes[2]
        limit = 0.0
        for k in vehicles:
            tp, yq, dq, sy, lim = processed[k]
            ax_q.plot(tp, yq, lw=1.2, ls="--", color=color[k])
            ax_d.plot(tp, dq, lw=1.2, ls="--", color=color[k])
            ax_s.plot(tp, sy, lw=0.9, color=color[k], label=f"vehicle {k}")
            limit = max(limit, lim)
        ax_s.axhline(limit, color="red", ls="--", lw=1.0, label=f"Prud'homme {limit:.1f} kN")
        ax_s.set_title("Track shift force ΣY, EN 14363-processed (max over the wheelsets)")
        ax_s.set_ylabel("ΣY [kN]")
        _legend(ax_s, len(vehicles) + 1)
        ax_q.plot([], [], color="gray", ls="--", lw=1.2, label="processed (20 Hz, 2 m mean)")
        ax_d.plot([], [], color="gray", ls="--", lw=1.2, label="processed (20 Hz, 2 m mean)")
    ax_q.axhline(0.8, color="red", ls="--", lw=1.0, label="limit 0.8 (EN 14363, processed)")
    ax_d.axhline(0.6, color="red", ls="--", lw=1.0, label="limit 0.6 (twist test, applied dynamically)")
    ax_q.set_title("Derailment coefficient Q/P (max over the vehicle's wheels)")
    ax_q.set_ylabel("Q/P [-]")
    ax_d.set_title("Wheel unloading \u0394P/P (max over the vehicle's wheels)")
    ax_d.set_ylabel("\u0394P/P [-]")
    _legend(ax_q, len(vehicles) + 2)
    _legend(ax_d, len(vehicles) + 2)
    fig.tight_layout()
    return fig


def _contact_state_figure(columns, col, title) -> Figure | None:
    """Per vehicle: vertical wheel forces P [kN] and the contact state of each vertical contact
    (a raster: dark in contact, white lifted); None without ``.state`` columns (rigid contact)."""
    states: dict[int, list[int]] = {}
    for c in columns:
        if m := _STATE.match(c):
            states.setdefault(int(m.group(1)), []).append(int(m.group(2)))
    if not states:
        return None
    t = col["t"]
    vehicles = sorted(states)
    shown = vehicles
    if len(vehicles) > MAX_PANELS:
        idx = np.unique(np.linspace(0, len(vehicles) - 1, MAX_PANELS).round().astype(int))
        shown = [vehicles[i] for i in idx]
    fig = Figure(figsize=(WIDTH, 1.0 + 2.0 * len(shown)), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(shown), 2, sharex=True, squeeze=False)
    note = "" if len(shown) == len(vehicles) else f" ({len(shown)} of {len(vehicles)} vehicles)"
    fig.suptitle((title + " \u2014 " if title else "") + "wheel-rail contact" + note)
    extent = (float(t[0]), float(t[-1]) if t[-1] > t[0] else float(t[0]) + 1.0)
    for row, k in enumerate(shown):
        js = states[k]
        ax, axs = axes[row]
        colors = _vehicle_colors(max(1, len(js)))
        for j, color in zip(js, colors, strict=True):
            ax.plot(t, col[f"vehicle{k}.contact{j}.force"] / 1e3, lw=0.7, color=color)
        ax.set_ylabel(f"vehicle {k}\nP [kN]")
        ax.grid(True, alpha=0.4)
        raster = np.array([col[f"vehicle{k}.contact{j}.state"] for j in js])
        lifts = int(np.sum((raster[:, 1:] == 0.0) & (raster[:, :-1] == 1.0)))
        axs.imshow(
            raster,
            aspect="auto",
            interpolation="nearest",
            cmap="Greys",
            vmin=0.0,
            vmax=1.5,
            extent=(*extent, len(js) - 0.5, -0.5),
        )
        axs.set_yticks(range(len(js)), [f"c{j}" for j in js], fontsize="x-small")
        axs.text(1.0, 1.0, f"{lifts} lift-offs ", transform=axs.transAxes, ha="right", va="top")
        if row == 0:
            ax.set_title("vertical wheel forces P (compression +)", fontsize="medium")
            axs.set_title("contact state (dark: in contact, white: lifted)", fontsize="medium")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.tight_layout(rect=(0, 0, 1, 0.98))
    return fig


# ---------------------------------------------------------------------------------------------
# output


def _save(fig: Figure, path: Path) -> Path:
    """Render ``fig`` to ``path`` atomically (temporary file in the same folder, then replace)."""
    # A fresh name opened with "xb" (not mkstemp) so the PNG gets the usual umask permissions.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with open(tmp, "xb") as fh:
            fig.savefig(fh, format="png", dpi=DPI)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
