"""The grid of a sweep: speeds, trains, one analysis per (train, speed), and the sweep's definition."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from railvbi._version import __version__
from railvbi.errors import InputError
from railvbi.scenario.load import apply_overrides, at_speed, validate
from railvbi.scenario.model import Scenario
from railvbi.scenario.schema import ScenarioError

KMH = 1.0 / 3.6  # [m/s] per km/h


class SweepError(InputError):
    """A sweep definition or output folder that cannot be used (exit status 2)."""


def parse_speeds(text: str) -> tuple[float, ...]:
    """Speeds [km/h] from ``START:STOP:STEP`` (both ends included when on the grid), a comma list,
    or both mixed (``120:200:10,250``); sorted, duplicates removed. Raises :class:`SweepError`."""
    out: list[float] = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            raise SweepError(f"--speeds {text!r}: empty item")
        try:
            if ":" in part:
                fields = [float(x) for x in part.split(":")]
                if len(fields) != 3:
                    raise ValueError
                start, stop, step = fields
                if step <= 0 or stop < start:
                    raise SweepError(f"--speeds {part!r}: need START <= STOP and STEP > 0 (km/h)")
                n = int(math.floor((stop - start) / step + 1e-9))
                if n > 100000:
                    raise SweepError(f"--speeds {part!r}: more than 100000 speeds")
                out += [round(start + k * step, 9) for k in range(n + 1)]
            else:
                out.append(float(part))
        except ValueError:
            raise SweepError(f"--speeds {part!r}: expected START:STOP:STEP or numbers in km/h") from None
    if any(not math.isfinite(v) or v <= 0 for v in out):
        raise SweepError(f"--speeds {text!r}: speeds must be > 0 km/h")
    return tuple(sorted(set(out)))


def speed_label(v_kmh: float) -> str:
    """A speed as written in keys and folder names (``210``, ``212.5``)."""
    return f"{v_kmh:g}"


@dataclass(frozen=True)
class Analysis:
    """One (train, speed [km/h]) of a sweep; ``index`` is its row in the table."""

    index: int
    train: str
    speed_kmh: float

    @property
    def key(self) -> str:
        """``<train>@<speed>`` (the resume log's key)."""
        return f"{self.train}@{speed_label(self.speed_kmh)}"


@dataclass(frozen=True)
class Context:
    """What every analysis of a sweep shares (picklable: it travels to worker processes).

    raw, file, base_dir: the scenario (after ``--set``); model: train.model for every train (None:
    the preset's default); frequencies: the bridge's lowest vertical frequencies [Hz]; cutoff: the
    EN filter cut-off [Hz]; limit: deck acceleration limit [m/s^2]; static: per train, the static
    companion uz_stat per monitor [m]; engine: engine name; histories: folder for per-analysis
    histories, or None; checkpoints: folder of the step engine's per-analysis checkpoints
    (docs/guide/checkpoints.md), or None."""

    raw: dict
    file: str
    base_dir: str
    model: str | None
    frequencies: tuple[float, ...]
    cutoff: float
    limit: float
    static: dict
    engine: str = "step"
    histories: str | None = None
    checkpoints: str | None = None


_BY_TRAIN: list = [None, {}]  # [the context last seen, {train: its first analysis' scenario}]


def analysis_scenario(ctx: Context, analysis: Analysis) -> Scenario:
    """The scenario of one analysis: train.preset, train.model and run.speed set, run.duration
    removed (computed per speed). Validated in full for the first analysis of each train with
    a context (a worker gets one with each chunk), then the same at another speed
    (:func:`railvbi.scenario.load.at_speed`: what validating it in full gives)."""
    exact = ctx.engine == "fast"
    speed = analysis.speed_kmh * KMH
    if _BY_TRAIN[0] is not ctx:
        _BY_TRAIN[:] = [ctx, {}]
    first = _BY_TRAIN[1].get(analysis.train)
    if first is not None:
        return at_speed(first, speed, exact_step=exact)
    sc = _validated(ctx, analysis.train, speed, exact)
    _BY_TRAIN[1][analysis.train] = sc
    return sc


def _validated(ctx: Context, train: str, speed: float, exact: bool) -> Scenario:
    """:func:`analysis_scenario` validated in full."""
    raw = apply_overrides(ctx.raw, [], ctx.file)
    raw.setdefault("train", {})
    if not isinstance(raw["train"], dict):
        raise ScenarioError(ctx.file, "train", "must be a table")
    raw["train"]["preset"] = train
    if ctx.model is not None:
        raw["train"]["model"] = ctx.model
    raw["run"]["speed"] = speed
    raw["run"].pop("duration", None)
    return validate(raw, ctx.file, Path(ctx.base_dir), exact_step=exact)


def resolved_model(train: str, model: str | None) -> str:
    from railvbi.scenario.trainsets import resolve_model

    return resolve_model(train, model)


def definition(sc: Scenario, overrides, trains, model, speeds, engine) -> dict:
    """sweep.json: what identifies a sweep (a resumed sweep must match it)."""
    return {
        "railvbi_version": __version__,
        "scenario": sc.path,
        "scenario_sha256": sc.digest(),
        "overrides": list(overrides),
        "trains": list(trains),
        "model": model,
        "speeds_kmh": list(speeds),
        "engine": engine,
    }


def expand_trains(text: str) -> list[str]:
    """Train names of ``--trains`` (comma-separated; "HSLM-A" or "HSLM" stands for A1 ... A10,
    "real" for every real train: ICE3, AVE-S103, ICE2, TALGO-AV)."""
    from railvbi.scenario import trainsets

    out: list[str] = []
    for name in text.split(","):
        name = name.strip()
        if name in ("HSLM-A", "HSLM"):
            out += list(trainsets.HSLM_A)
        elif name == trainsets.REAL_SET:
            out += list(trainsets.REAL_TRAINS)
        elif name:
            out.append(name)
    return out
