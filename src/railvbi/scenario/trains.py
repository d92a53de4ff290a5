"""The ``[train]`` table: a preset train expanded into vehicles, and vehicle presets resolved."""

from __future__ import annotations

from railvbi.scenario.schema import TRAIN, ScenarioError, validate_table
from railvbi.vehicle.models import (
    CAR2D_PRESETS,
    Car2dParams,
)


def expand_train(raw: dict, bridge: dict, length: float, file: str) -> list[dict]:
    """The ``[[vehicles]]`` entries of the ``[train]`` preset: each vehicle's front contact at
    ``train.position`` [m] minus its offset behind the first axle."""
    from railvbi.scenario.trainsets import TrainError, composition

    if "vehicles" in raw:
        raise ScenarioError(file, "train", "give either [train] or [[vehicles]], not both")
    t = validate_table(raw["train"], TRAIN, "train", file)
    span = t["span"]
    if t["preset"] == "HSLM-B" and span is None and t["axles"] is None:
        span = max(bridge["spans"]) if "spans" in bridge else length
    try:
        comp = composition(t["preset"], t["model"], span=span, axles=t["axles"], spacing=t["spacing"])
    except TrainError as exc:
        raise ScenarioError(file, exc.key, exc.problem) from None
    out = []
    for v in comp.vehicles:
        entry = {k: val for k, val in v.items() if k != "offset"}
        entry["position"] = t["position"] - v["offset"]
        out.append(entry)
    return out


def resolve_car2d(v: dict, prefix: str, file: str) -> dict:
    return resolve_preset(v, Car2dParams, CAR2D_PRESETS, prefix, file)


def resolve_preset(v: dict, params_cls, presets: dict, prefix: str, file: str) -> dict:
    """Fill the parameters not given from the preset; all are required without one."""
    import dataclasses

    fields = params_cls.__dataclass_fields__
    names = list(fields)
    base = presets[v["preset"]] if v["preset"] else None
    out = dict(v)
    for name in names:
        if out[name] is None:
            default = fields[name].default
            if base is None and default is not dataclasses.MISSING:  # an optional part (off)
                out[name] = float(default)
                continue
            if base is None:
                raise ScenarioError(
                    file,
                    f"{prefix}.{name}",
                    f"missing required key (or give a preset: {', '.join(presets)})",
                )
            out[name] = float(getattr(base, name))
    return out
