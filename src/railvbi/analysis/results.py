"""The results contract of a run: RunResult, and the output folder (histories.csv, summary.json,
scenario.toml) written atomically."""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from railvbi.errors import InputError, RunError
from railvbi.scenario.model import Scenario


@dataclass
class RunResult:
    """Histories (one row per step, t = 0 first) and the summary of a finished run.

    ``result[name]`` (or ``result.column(name)``) is one history column as a numpy array;
    ``columns`` their names (docs/guide/results.md); ``summary`` the content of summary.json;
    ``warnings`` the warnings of the checks before the run; ``scenario`` the scenario it ran.
    """

    columns: list[str]
    data: np.ndarray
    summary: dict
    extra: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    scenario: Any = None

    def column(self, name: str) -> np.ndarray:
        """One history column by name."""
        try:
            return self.data[:, self.columns.index(name)]
        except ValueError:
            raise KeyError(f"no history column {name!r} (columns: {_shown(self.columns)})") from None

    def __getitem__(self, name: str) -> np.ndarray:
        return self.column(name)

    def __contains__(self, name: object) -> bool:
        return name in self.columns

    @property
    def t(self) -> np.ndarray:
        """The time of each row [s]."""
        return self.column("t")

    def figures(self) -> dict:
        """The plots of ``railvbi plot`` as matplotlib Figures, by file name (deck.png, ...)."""
        from railvbi.analysis.plotting import figures

        return figures(self.columns, self.data, self.summary)

    def write(self, out_dir) -> Path:
        """Write the output folder (histories.csv, summary.json, scenario.toml) as ``railvbi run``
        does: atomically, an earlier run's results replaced only when this succeeds."""
        check_output_dir(out_dir, "out")
        write_results(out_dir, self, scenario=self.scenario)
        return Path(out_dir)


def _shown(names: list[str], n: int = 6) -> str:
    more = f", ... ({len(names)} in all)" if len(names) > n else ""
    return ", ".join(names[:n]) + more


CSV_CHUNK = 2048  # rows formatted at a time when histories.csv is written


def format_csv(columns, data) -> str:
    """histories.csv text: header, then rows with 17 significant digits (exact round trip)."""
    return "".join(_csv_pieces(columns, data))


def _csv_pieces(columns, data):
    """histories.csv text in pieces of CSV_CHUNK rows (bounded memory for long runs)."""
    yield ",".join(columns) + "\n"
    fmt = ",".join(["%.17g"] * len(columns)) + "\n"
    for first in range(0, data.shape[0], CSV_CHUNK):
        yield "".join(fmt % tuple(row) for row in data[first : first + CSV_CHUNK].tolist())


# Files railvbi writes into an output folder. A run that succeeds replaces them all: those it
# does not write (the plots of an earlier run, a run.mcap of an earlier distributed run) are
# removed, so every file in the folder belongs to the last run.
RESULT_FILES = ("histories.csv", "summary.json", "scenario.toml", "run.mcap")


PLOT_FILES = (  # railvbi.analysis.plotting
    "deck.png",
    "contact_forces.png",
    "carbody.png",
    "wheels.png",
    "contact.png",
)


def check_output_dir(out_dir, option: str = "--out") -> Path:
    """Refuse (InputError) an output folder that names a file or cannot be created or written,
    before any work is done; nothing is left behind by the check. ``option``: how the message
    names it."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{option} {out}: is a file, not a folder")
    probe = out
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise InputError(f"{option} {out}: cannot create a folder there ({probe} is a file)")
    try:  # the one reliable test (permissions, read-only file systems, root): try it
        os.rmdir(tempfile.mkdtemp(prefix=".railvbi-probe-", dir=probe))
    except OSError as exc:
        raise InputError(
            f"{option} {out}: cannot write in {probe} ({exc.strerror or type(exc).__name__})"
        ) from None
    return out


def check_finite_result(result: RunResult) -> None:
    """RunError if the histories or the summary hold a NaN or an infinity (never written)."""
    bad = ~np.isfinite(result.data)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise RunError(
            f"{result.columns[col]} is {result.data[row, col]} at step {row}: "
            "non-finite results are not written"
        )
    path = _nonfinite_path(result.summary)
    if path:
        raise RunError(f"summary.json: {path} is not finite: non-finite results are not written")


def _nonfinite_path(obj, prefix="") -> str:
    if isinstance(obj, dict):
        for k, v in obj.items():
            found = _nonfinite_path(v, f"{prefix}.{k}" if prefix else str(k))
            if found:
                return found
    elif isinstance(obj, list | tuple):
        for i, v in enumerate(obj):
            found = _nonfinite_path(v, f"{prefix}[{i}]")
            if found:
                return found
    elif isinstance(obj, float) and not math.isfinite(obj):
        return prefix or "value"
    return ""


def scenario_toml(sc: Scenario) -> str:
    """The effective scenario of a run (after ``--set``) as TOML: it loads back to the same
    data, hence the same ``scenario_sha256``. File paths in it (an irregularity file, an
    explicit bridge file) are relative to the original scenario's folder, named in the header."""
    from railvbi.scenario.toml_text import dumps

    head = [
        "# The effective scenario of this run (railvbi writes it beside the results).",
        f"# source: {sc.path}",
        *(f"# --set {o}" for o in sc.overrides),
        f"# relative file paths below are relative to {sc.base_dir}",
        f"# scenario_sha256 = {sc.digest()}",
        "",
    ]
    return "\n".join(line.replace("\n", " ") for line in head) + dumps(sc.raw)


def write_results(
    out_dir,
    result: RunResult,
    extra_files: dict[str, Path] | None = None,
    scenario: Scenario | None = None,
    keep: tuple[str, ...] = (),
) -> None:
    """Write histories.csv, summary.json and (given ``scenario``) scenario.toml into ``out_dir``
    atomically, and remove the files of an earlier run that this one does not replace
    (RESULT_FILES and PLOT_FILES, except ``keep``: e.g. the run.mcap a distributed run is
    writing).

    Files are written into a temporary folder inside ``out_dir`` and moved into place only when
    complete: the old summary.json goes first, the new one last, so an interrupted write never
    leaves a folder that looks finished. Non-finite results are refused (RunError).
    """
    check_finite_result(result)
    out = Path(out_dir)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".partial-", dir=out))
    try:
        _write_into(out, tmp, result, extra_files, scenario, keep)
    except OSError as exc:  # a full disk, a quota, a read-only file system: one line, exit 1
        shutil.rmtree(tmp, ignore_errors=True)
        if created:
            with contextlib.suppress(OSError):
                out.rmdir()  # (only if empty: nothing of an earlier run is lost)
        raise RunError(f"cannot write the results in {out}: {exc.strerror or exc}") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _write_into(out: Path, tmp: Path, result: RunResult, extra_files, scenario, keep) -> None:
    with (tmp / "histories.csv").open("w") as fh:
        fh.writelines(_csv_pieces(result.columns, result.data))
    (tmp / "summary.json").write_text(json.dumps(result.summary, indent=2) + "\n")
    written = [*(extra_files or {}), "histories.csv"]
    for name, src in (extra_files or {}).items():
        shutil.copyfile(src, tmp / name)
    if scenario is not None:
        (tmp / "scenario.toml").write_text(scenario_toml(scenario), encoding="utf-8")
        written.append("scenario.toml")
    (out / "summary.json").unlink(missing_ok=True)
    for name in (*RESULT_FILES, *PLOT_FILES):
        if name not in written and name not in keep and name != "summary.json":
            (out / name).unlink(missing_ok=True)
    for name in [*written, "summary.json"]:
        os.replace(tmp / name, out / name)


def without_deck(result: RunResult) -> RunResult:
    """``result`` without the columns of the deck points (``bridge.*@deck:<x>``: the deck-wide
    envelope's, not histories)."""
    keep = [i for i, c in enumerate(result.columns) if "@deck:" not in c]
    if len(keep) == len(result.columns):
        return result
    import dataclasses

    return dataclasses.replace(
        result, columns=[result.columns[i] for i in keep], data=result.data[:, keep]
    )
