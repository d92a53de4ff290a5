"""Plots against speed and the self-contained HTML report of a sweep (``railvbi sweep``).

Over the whole deck (``plots/deck.png``, the deck-wide columns) and per monitor X
(``plots/monitor-<X>.png``): peak deck displacement (and the static companion as a
reference line per train), peak EN-filtered deck acceleration with the EN 1990 limit, and the
dynamic enhancement uz_max / uz_stat; resonance speeds v = f1 lambda / i of each train marked as
dotted vertical lines in its colour. For interaction models ``plots/vehicles.png``: peak car-body
acceleration against the EN 1990 comfort levels and the wheel-force ratios. ``report.html``
embeds the plots (base64 PNG), the verdict (:func:`verdict_lines`), the sweep definition, the
warnings and the table (a unit on every column); ``report.pdf`` holds the verdict and the plots
(the PNGs' compressed pixels as they are: :mod:`railvbi.sweeps.pdf`; matplotlib's PDF backend
where that cannot be used; each figure is drawn once).

matplotlib's object API on the Agg canvas (no pyplot); imported by the sweep only at the end.
"""

from __future__ import annotations

import base64
import html
import io
import itertools
import os
from collections.abc import Iterator
from pathlib import Path

import matplotlib
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

DPI = 110

# fixed margins (fractions of the figure) instead of tight_layout, which draws every text once
# more to measure it (1.1 s of the 610-analysis sweep's report on a loaded 2-core machine)
LAYOUT = {"left": 0.09, "right": 0.97, "bottom": 0.07, "top": 0.93, "hspace": 0.22}


# the titles at a fixed height above their axes (matplotlib otherwise places each anew at every
# draw, measuring the tick labels: a fifth of a plot's drawing)
TITLE_Y = 1.0

# PNG compression: zlib level 1 (the default 6 took a tenth of a plot's time for files about
# a third smaller)
PNG_OPTIONS = {"compress_level": 1}


def _colors(n: int) -> list:
    if n <= 10:
        return [matplotlib.colormaps["tab10"](i) for i in range(n)]
    return [matplotlib.colormaps["viridis"](x) for x in [i / max(1, n - 1) * 0.95 for i in range(n)]]


def _by_train(rows: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for r in rows:
        out.setdefault(r["train"], []).append(r)
    return out


def _mark_resonances(ax, meta: dict, color: dict, v_lo: float, v_hi: float) -> None:
    for train, res in meta.get("resonances", {}).items():
        v = [r["speed_kmh"] for r in res if v_lo <= r["speed_kmh"] <= v_hi]
        if v:  # (one collection per train: as many axvline calls took 10% of a plot's drawing)
            ax.vlines(
                v,
                0,
                1,
                transform=ax.get_xaxis_transform(),
                colors=[color[train]],
                linestyles=":",
                lw=0.9,
                alpha=0.8,
            )


def monitor_figure(rows: list[dict], meta: dict, label: str | None) -> Figure:
    """Peak displacement, filtered acceleration (with the limit) and enhancement at monitor
    ``label`` (None: the whole deck, the deck-wide columns) against speed, one line per train."""
    at = f"@{label}" if label is not None else ""
    where = f"at x = {label} m" if label is not None else "over the whole deck"
    groups = _by_train(rows)
    color = dict(zip(groups, _colors(len(groups)), strict=True))
    fig = Figure(figsize=(10, 10), dpi=DPI)
    FigureCanvasAgg(fig)
    ax_u, ax_a, ax_e = fig.subplots(3, 1, sharex=True)
    speeds = [r["speed_kmh"] for r in rows]
    lo, hi = min(speeds), max(speeds)
    for train, rs in groups.items():
        v = [r["speed_kmh"] for r in rs]
        ax_u.plot(v, [1e3 * r[f"uz_max{at}"] for r in rs], "-o", ms=2.5, color=color[train], label=train)
        ax_u.axhline(1e3 * rs[0][f"uz_stat{at}"], color=color[train], ls="--", lw=0.8)
        ax_a.plot(v, [r[f"az_filt_max{at}"] for r in rs], "-o", ms=2.5, color=color[train], label=train)
        ax_e.plot(
            v,
            [r[f"enhancement{at}"] or 0.0 for r in rs],
            "-o",
            ms=2.5,
            color=color[train],
            label=train,
        )
    limit = meta["deck_acceleration_limit"]
    ax_a.axhline(
        limit, color="red", lw=1.5, label=f"EN 1990 limit {limit:g} m/s² ({meta['track_form']})"
    )
    for ax in (ax_u, ax_a, ax_e):
        _mark_resonances(ax, meta, color, lo, hi)
        ax.grid(True, alpha=0.4)
    ax_u.set_ylabel("max |u$_z$| [mm]")
    ax_u.set_title(f"Peak deck displacement {where} (dashed: static companion)", y=TITLE_Y)
    ax_a.set_ylabel("max |a$_z$| filtered [m/s²]")
    ax_a.set_title(
        f"Peak deck acceleration, filtered at {meta['acceleration_cutoff_hz']:.4g} Hz", y=TITLE_Y
    )
    ax_e.set_ylabel("u$_{dyn}$ / u$_{stat}$ [-]")
    ax_e.set_title("Dynamic enhancement", y=TITLE_Y)
    ax_e.set_xlabel("speed [km/h]   (dotted: resonance speeds f1 λ / i)")
    ncol = max(1, -(-len(groups) // 6))
    ax_u.legend(fontsize="small", ncol=ncol)
    ax_a.legend(fontsize="small", ncol=ncol)
    fig.suptitle(f"{Path(meta['scenario']).name}: f1 = {meta['frequencies_hz'][0]:.4g} Hz")
    fig.subplots_adjust(**LAYOUT)
    return fig


def vehicles_figure(rows: list[dict], meta: dict) -> Figure | None:
    """Car-body acceleration (comfort levels) and wheel-force ratios against speed; None for
    moving forces."""
    if not any("carbody_az_max" in r or "wheel_force_ratio_min" in r for r in rows):
        return None
    groups = _by_train(rows)
    color = dict(zip(groups, _colors(len(groups)), strict=True))
    fig = Figure(figsize=(10, 7), dpi=DPI)
    FigureCanvasAgg(fig)
    ax_c, ax_w = fig.subplots(2, 1, sharex=True)
    for train, rs in groups.items():
        v = [r["speed_kmh"] for r in rs]
        if "carbody_az_max" in rs[0]:
            ax_c.plot(
                v, [r["carbody_az_max"] for r in rs], "-o", ms=2.5, color=color[train], label=train
            )
        if "wheel_force_ratio_min" in rs[0]:
            ax_w.plot(
                v,
                [r["wheel_force_ratio_min"] for r in rs],
                "-v",
                ms=2.5,
                color=color[train],
                label=f"{train} min",
            )
            ax_w.plot(
                v,
                [r["wheel_force_ratio_max"] for r in rs],
                "-^",
                ms=2.5,
                color=color[train],
                label=f"{train} max",
            )
    for name, value in meta["comfort_levels"].items():
        ax_c.axhline(value, ls="--", lw=0.9, color="0.4")
        ax_c.text(ax_c.get_xlim()[0], value, f" {name}", va="bottom", fontsize="small", color="0.3")
    ax_w.axhline(1.0, color="0.4", lw=0.8)
    ax_c.set_ylabel("max |car-body a$_z$| [m/s²]")
    ax_c.set_title("Car-body vertical acceleration (EN 1990 A2 comfort levels)", y=TITLE_Y)
    ax_w.set_ylabel("wheel force / static [-]")
    ax_w.set_title("Wheel-force ratios (1 - min = unloading)", y=TITLE_Y)
    ax_w.set_xlabel("speed [km/h]")
    for ax in (ax_c, ax_w):
        ax.grid(True, alpha=0.4)
        ax.legend(fontsize="small")
    fig.subplots_adjust(**LAYOUT)
    return fig


def _png(fig: Figure) -> bytes:
    """The figure drawn once on its Agg canvas, as PNG bytes: RGB where the figure is opaque, as
    these are (report.pdf then takes the PNG's compressed pixels as they are:
    :mod:`railvbi.sweeps.pdf`), RGBA otherwise; zlib level 1 (PNG_OPTIONS)."""
    import numpy as np
    from PIL import Image, PngImagePlugin

    fig.canvas.draw()
    px = np.asarray(fig.canvas.buffer_rgba())
    if (px[..., 3] == 255).all():
        px = np.ascontiguousarray(px[..., :3])
    info = PngImagePlugin.PngInfo()
    info.add_text("Software", f"railvbi {_version()} with matplotlib {matplotlib.__version__}")
    buf = io.BytesIO()
    Image.fromarray(px).save(buf, format="png", pnginfo=info, **PNG_OPTIONS)
    return buf.getvalue()


def _version() -> str:
    from railvbi._version import __version__

    return __version__


def _safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in ".-_" else "_" for c in label)


def figure_names(meta: dict) -> list[tuple[str, str | None]]:
    """The plots of a sweep's report, in order: (file name, what) with what the monitor label,
    None for the whole deck, or "vehicles" (drawn only for interaction models)."""
    names: list[tuple[str, str | None]] = [("deck.png", None)]
    names += [(f"monitor-{_safe(label)}.png", label) for label in meta["monitors"]]
    return names + [("vehicles.png", "vehicles")]


def drawn_figures(rows: list[dict], meta: dict) -> list[tuple[str, str | None]]:
    """:func:`figure_names` that have something to draw (the vehicles' plot only for
    interaction models)."""
    has_vehicles = any("carbody_az_max" in r or "wheel_force_ratio_min" in r for r in rows)
    return [(n, w) for n, w in figure_names(meta) if w != "vehicles" or has_vehicles]


def render(rows: list[dict], meta: dict, what: str | None) -> bytes | None:
    """One plot of :func:`figure_names` drawn: its PNG bytes, or None (no vehicles)."""
    if what == "vehicles":
        fig = vehicles_figure(rows, meta)
        return None if fig is None else _png(fig)
    return _png(monitor_figure(rows, meta, what))


PLOT_TIMEOUT = 600.0  # [s] the longest wait for a plot drawn by another process (about a second)


def _plot_from(result, name: str) -> bytes | None:
    """A plot drawn by a pool's worker, waited for at most PLOT_TIMEOUT (RunError past it)."""
    import multiprocessing

    from railvbi.errors import RunError

    try:
        return result.get(PLOT_TIMEOUT)
    except multiprocessing.TimeoutError:
        raise RunError(f"plots/{name}: not drawn within {PLOT_TIMEOUT:g} s") from None


def _pixels(png: bytes):
    """The pixels of a PNG (RGB or RGBA, as it holds them), for matplotlib's PDF."""
    import numpy as np
    from PIL import Image

    with Image.open(io.BytesIO(png)) as img:
        return np.ascontiguousarray(np.asarray(img.convert("RGBA" if "A" in img.mode else "RGB")))


def warm_up() -> None:
    """Import what drawing needs and draw once what the plots draw (fonts, text, mathtext,
    markers, a legend, PNG): a sweep's processes do it while analyses run."""
    fig = Figure(figsize=(2, 2), dpi=DPI)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1], "-o", ms=2.5, label="x")
    ax.vlines([0.5], 0, 1, transform=ax.get_xaxis_transform(), linestyles=":")
    ax.set_ylabel("max |u$_z$| [m/s²]")
    ax.set_title("x", y=TITLE_Y)
    ax.legend(fontsize="small")
    fig.suptitle("x")
    fig.savefig(io.BytesIO(), format="png", dpi=DPI, pil_kwargs=dict(PNG_OPTIONS))


def write_report(out: Path, rows: list[dict], meta: dict, pool=None) -> list[Path]:
    """plots/*.png, report.html and report.pdf in ``out`` (each figure drawn once, saved as PNG
    and put as it is into the PDF); returns the written paths. ``pool``: a multiprocessing pool
    whose workers draw all plots but the first (which this process draws meanwhile): the same
    figures, sent back as PNG bytes."""
    from railvbi.sweeps.pdf import PdfTextError, PngError, write_pdf

    out = Path(out)
    plots = out / "plots"
    plots.mkdir(exist_ok=True)
    names = drawn_figures(rows, meta)
    drawn: Iterator[bytes | None]
    if pool is not None:  # (the first drawn here while the workers draw the others)
        later = [pool.apply_async(render, (rows, meta, what)) for _, what in names[1:]]
        first = render(rows, meta, names[0][1])
        rest = (_plot_from(r, name) for r, (name, _) in zip(later, names[1:], strict=True))
        drawn = itertools.chain([first], rest)
    else:
        drawn = (render(rows, meta, what) for _, what in names)
    kept: list[tuple[str, bytes]] = []

    def pngs():  # (the PDF takes each plot as it comes)
        for (name, _), png in zip(names, drawn, strict=True):
            if png is not None:
                kept.append((name, png))
                yield png

    pages = statement_pages(rows, meta)
    title = f"railvbi sweep {Path(meta['scenario']).name}"
    each = pngs()
    try:
        pdf = write_pdf(title, pages, each, DPI, f"railvbi {_version()}")
    except (PdfTextError, PngError):  # (matplotlib's PDF backend: embedded font, any PNG)
        for _ in each:
            pass
        pdf = _matplotlib_pdf(meta, pages, (_pixels(png) for _, png in kept))
    written = [_atomic_bytes(plots / name, data) for name, data in kept]
    written.append(_atomic_bytes(out / "report.html", _html(rows, meta, kept).encode()))
    written.append(_atomic_bytes(out / "report.pdf", pdf))
    return written


UNITS = (  # column name prefix -> unit (every column of the table has one)
    ("uz_", "m"),
    ("az_limit", "m/s²"),
    ("az_margin", "m/s²"),
    ("az_check", "-"),
    ("az_filt_max_x", "m"),
    ("uz_max_x", "m"),
    ("az_", "m/s²"),
    ("enhancement", "-"),
    ("speed_kmh", "km/h"),
    ("speed_m_s", "m/s"),
    ("steps", "-"),
    ("dt", "s"),
    ("carbody_az_max", "m/s²"),
    ("comfort", "-"),
    ("wheel_", "-"),
    ("train", "-"),
    ("model", "-"),
)


def unit(column: str) -> str:
    """The unit of a table column (``-``: dimensionless or text)."""
    return next((u for prefix, u in UNITS if column.startswith(prefix)), "-")


def verdict_lines(rows: list[dict], meta: dict) -> list[str]:
    """The report's statement in lines of text: the governing case of each criterion, the
    inputs, damping, dt and its rule, engine, version, date, and the warnings."""
    lines = [f"Verdict: {meta.get('verdict', 'not assessed')}"]
    for c in meta.get("criteria", []):
        g = c["governing"]
        where = ", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}" for k, v in g.items())
        value = "not assessed" if c["value"] is None else f"{c['value']:.4g} {c['unit']}"
        limit = "" if c["limit"] is None else f" (limit {c['limit']:g} {c['unit']}, {c['check']})"
        lines.append(f"{c['title']}: {value}{limit}; governing: {where}; {c['clause']}; {c['reason']}")
    gov_e = max(rows, key=lambda r: r.get("enhancement") or 0.0)
    lines.append(
        f"largest dynamic enhancement uz_max / uz_stat (deck-wide): {gov_e.get('enhancement') or 0:.4g} "
        f"({gov_e['train']} at {gov_e['speed_kmh']:g} km/h, uz_max at x = {gov_e['uz_max_x']:g} m)"
    )
    inp = meta.get("inputs", {})
    lines.append("inputs: " + ", ".join(f"{k} = {v}" for k, v in inp.items()))
    lines.append(f"damping: {meta['damping']}")
    rule = meta.get("dt_rule", {})
    lines.append(
        f"dt = {meta.get('dt', 0):g} s ({rule.get('source', 'given')}); "
        f"rule: {rule.get('statement', '')}"
    )
    lines.append(f"deck envelope: {meta.get('deck_envelope', '')}")
    lines.append(
        f"engine: {meta['engine']}; railvbi {meta['railvbi_version']}; date (UTC): "
        f"{meta.get('date_utc', '')}; scenario sha256 {meta['scenario_sha256'][:16]}"
    )
    check = meta.get("verify_dt")
    if check is not None:
        lines.append(
            f"--verify-dt: {len(check['cases'])} governing analyses rerun at dt / 2; largest change "
            f"of a governing peak {100 * check['max_relative_change']:.3g}%; dt-sensitive verdicts: "
            + (", ".join(check["dt_sensitive"]) or "none")
        )
        for c in check["cases"]:
            lines.append(
                f"    {c['train']} at {c['speed_kmh']:g} km/h: {c['az_filt_max']:.4g} m/s^2 at dt = "
                f"{c['dt']:g} s, {c['az_filt_max_half_dt']:.4g} at dt / 2 "
                f"({100 * c['relative_change']:+.3g}%){' dt-sensitive' if c['dt_sensitive'] else ''}"
            )
    for w in meta.get("warnings", []):
        lines.append(f"warning: {w}")
    return lines


LINES_PER_PAGE = 60


def statement_pages(rows: list[dict], meta: dict) -> list[list[str]]:
    """report.pdf's first pages: the title, then :func:`verdict_lines` wrapped at 110 characters,
    LINES_PER_PAGE lines a page."""
    import textwrap

    lines: list[str] = [f"Dynamic analysis: {Path(meta['scenario']).name}", ""]
    for text in verdict_lines(rows, meta):
        lines += textwrap.wrap(text, 110, subsequent_indent="    ")
    return [lines[i : i + LINES_PER_PAGE] for i in range(0, len(lines), LINES_PER_PAGE)]


def _text_fonts(lines: list[str]) -> dict:
    """matplotlib's font for the statement pages: the PDF viewer's own Courier (one of the 14
    standard PDF fonts, nothing embedded) when every character is in its encoding (cp1252), else
    DejaVu Sans Mono embedded (matplotlib subsets it: 0.36 s against 0.04 s with Courier, on a
    loaded 2-core machine)."""
    try:
        "".join(lines).encode("cp1252")
    except UnicodeEncodeError:
        return {}
    return {"pdf.use14corefonts": True}


def _matplotlib_pdf(meta: dict, pages: list[list[str]], pixels) -> bytes:
    """report.pdf by matplotlib's PDF backend, where :func:`railvbi.sweeps.pdf.write_pdf` cannot
    write it (text outside cp1252, a plot with transparency): the statement ``pages``, then the
    plots, each the figure's pixels as drawn for its PNG (``pixels``: RGB(A) arrays at DPI, an
    iterable taken one by one after the statement's pages), one page each (drawing the plots
    again as vector graphics took longer than the analyses)."""
    from matplotlib.backends.backend_pdf import PdfPages

    buf = io.BytesIO()
    with PdfPages(buf, metadata={"Title": f"railvbi sweep {Path(meta['scenario']).name}"}) as pdf:
        with matplotlib.rc_context(_text_fonts([line for page in pages for line in page])):
            for page in pages:
                fig = Figure(figsize=(8.27, 11.69))
                fig.text(
                    0.06,
                    0.96,
                    "\n".join(page),
                    va="top",
                    family="monospace",
                    fontsize=7,
                    weight="medium",  # (Courier's weight: no fallback message)
                )
                pdf.savefig(fig)
        for px in pixels:
            h, w = px.shape[:2]
            fig = Figure(figsize=(w / DPI, h / DPI), dpi=DPI)
            ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
            ax.set_axis_off()
            # interpolation "none": the PDF takes the pixels as they are (figimage resampled
            # them first, a fifth of the report's time)
            ax.imshow(px, interpolation="none", aspect="auto")
            pdf.savefig(fig, dpi=DPI)
    return buf.getvalue()


def _html(rows: list[dict], meta: dict, images) -> str:
    esc = html.escape
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]

    def cell(v):
        if isinstance(v, float):
            return f"{v:.5g}"
        return "" if v is None else esc(str(v))

    fails = [r for r in rows if r.get("az_check") == "fail"]
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>railvbi sweep: {esc(Path(meta['scenario']).name)}</title>",
        "<style>body{font-family:sans-serif;margin:1.5em;max-width:1200px}"
        "table{border-collapse:collapse;font-size:12px}td,th{border:1px solid #ccc;padding:2px 5px;"
        "text-align:right}th{background:#eee}.fail{background:#fdd}.warn{color:#a40}</style></head><body>",
        f"<h1>Dynamic analysis: {esc(Path(meta['scenario']).name)}</h1>",
        "<ul>",
        f"<li>trains: {esc(', '.join(meta['trains']))}; "
        f"model: {esc(str(meta['model'] or 'preset default'))}</li>",
        f"<li>speeds: {meta['speeds_kmh'][0]:g} to {meta['speeds_kmh'][-1]:g} km/h "
        f"({len(meta['speeds_kmh'])} speeds); engine: {esc(meta['engine'])}</li>",
        "<li>bridge frequencies: " + ", ".join(f"{f:.4g} Hz" for f in meta["frequencies_hz"]) + "</li>",
        f"<li>damping: {esc(meta['damping'])}</li>",
        f"<li>acceleration filter: {esc(meta['filter'])}; "
        f"cut-off {meta['acceleration_cutoff_hz']:.4g} Hz</li>",
        f"<li>deck acceleration limit: {meta['deck_acceleration_limit']:g} m/s² "
        f"({esc(meta['track_form'])}; {esc(meta['deck_acceleration_limit_source'])})</li>",
        f"<li>static companion: {esc(meta['static_companion'])}</li>",
        f"<li>analyses failing the deck acceleration check: {len(fails)} of {len(rows)}</li>",
        "</ul>",
    ]
    parts.append("<h2>Verdict</h2><ul>")
    parts += [f"<li>{esc(line)}</li>" for line in verdict_lines(rows, meta)]
    parts.append("</ul>")
    if meta.get("warnings"):
        parts.append("<h2>Warnings</h2><ul>")
        parts += [f"<li class='warn'>{esc(w)}</li>" for w in meta["warnings"]]
        parts.append("</ul>")
    parts.append("<h2>Plots</h2>")
    for name, data in images:
        b64 = base64.b64encode(data).decode()
        parts.append(
            f"<p><img alt='{esc(name)}' src='data:image/png;base64,{b64}' style='max-width:100%'></p>"
        )
    parts.append(
        "<h2>Table</h2><table><tr>"
        + "".join(f"<th>{esc(c)} [{esc(unit(c))}]</th>" for c in cols)
        + "</tr>"
    )
    for r in rows:
        cls = " class='fail'" if r.get("az_check") == "fail" else ""
        parts.append(f"<tr{cls}>" + "".join(f"<td>{cell(r.get(c))}</td>" for c in cols) + "</tr>")
    parts.append("</table></body></html>\n")
    return "\n".join(parts)


def _atomic_bytes(path: Path, data: bytes) -> Path:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)
    return path
