"""Reading a scenario: the TOML file, ``--set`` overrides, and the validation into one Scenario."""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from railvbi.scenario import toml_text
from railvbi.scenario.damping import beam_dofs, validate_damping
from railvbi.scenario.model import Monitor, Scenario
from railvbi.scenario.schema import (
    BRIDGE,
    BRIDGE_KINDS_3D,
    CONTACT,
    IRREGULARITY,
    OUTPUT,
    RUN,
    TOP,
    VEHICLE,
    VEHICLE_COMMON,
    Field,
    ScenarioError,
    shown,
    validate_table,
)
from railvbi.scenario.trains import expand_train, resolve_car2d, resolve_preset
from railvbi.track import irregularity as track
from railvbi.vehicle.car3d import CAR3D_PRESETS, Car3dParams


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``KEY=VALUE`` into a dotted key path and a TOML value (bare words are strings)."""
    if "=" not in text:
        raise ValueError(f"--set {text!r}: expected KEY=VALUE")
    key, value = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ValueError(f"--set {shown(text)}: empty key")
    if "\n" in value or "\r" in value:
        raise ValueError(f"--set {shown(text)}: the value must be on one line")
    try:
        parsed = toml_text.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    parts = key.replace("[", ".").replace("]", "").split(".")
    if any(not p.strip() for p in parts):
        raise ValueError(f"--set {shown(text)}: empty part in key {shown(key)}")
    parts = [p.strip() for p in parts]
    for part in [*parts, *_strings(parsed)]:
        try:
            part.encode("utf-8")
        except UnicodeEncodeError:
            raise ValueError(f"--set {shown(text)}: not valid UTF-8") from None
    return parts, parsed


def _strings(value) -> list[str]:
    """Every string inside a parsed TOML value."""
    if isinstance(value, str):
        return [value]
    if isinstance(value, list):
        return [s for v in value for s in _strings(v)]
    if isinstance(value, dict):
        return [s for k, v in value.items() for s in (k, *_strings(v))]
    return []


def apply_overrides(raw: dict, overrides, file: str) -> dict:
    """Apply ``--set`` overrides (dotted keys; array items by index, e.g. ``vehicles.0.mass``)."""
    raw = copy.deepcopy(raw)
    for text in overrides:
        try:
            parts, value = parse_override(text)
        except ValueError as exc:
            raise ScenarioError(file, "", str(exc)) from None
        node = raw
        for i, part in enumerate(parts[:-1]):
            where = ".".join(parts[: i + 1])
            if isinstance(node, list):
                if not (part.isascii() and part.isdigit()) or int(part) >= len(node):
                    raise ScenarioError(file, where, f"--set: no item {part} in this array")
                node = node[int(part)]
            elif isinstance(node, dict):
                node = node.setdefault(part, {})
            else:
                raise ScenarioError(file, where, "--set: not a table")
        last = parts[-1]
        if isinstance(node, list):
            if not (last.isascii() and last.isdigit()) or int(last) >= len(node):
                raise ScenarioError(file, ".".join(parts), "--set: no such array item")
            node[int(last)] = value
        elif isinstance(node, dict):
            node[last] = value
        else:
            raise ScenarioError(file, ".".join(parts[:-1]), "--set: not a table")
    return raw


def load_scenario(path, overrides=()) -> Scenario:
    """Read, override and validate a scenario file; raises :class:`ScenarioError`."""
    path = Path(path)
    sc = validate(read_raw(path, overrides), str(path), path.parent)
    return dataclasses.replace(sc, overrides=tuple(overrides))


MAX_SCENARIO_BYTES = 64 << 20  # a scenario file (an explicit frame of 100,000 nodes is ~10 MiB)


def read_raw(path, overrides=()) -> dict:
    """The parsed TOML of a scenario file with ``--set`` overrides applied (not validated)."""
    from railvbi.errors import input_file_problem

    path = Path(path)
    file = str(path)
    problem = input_file_problem(path, MAX_SCENARIO_BYTES)
    if problem is not None:
        raise ScenarioError(file, "", problem)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(file, "", "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(file, "", f"cannot read: {exc}") from None
    try:
        raw = toml_text.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(file, "", f"not valid TOML: {exc}") from None
    return apply_overrides(raw, overrides, file)


def validate(
    raw: dict, file: str = "<scenario>", base_dir: Path | None = None, *, exact_step: bool = False
) -> Scenario:
    """Validate a scenario given as a dict (the parsed TOML); raises :class:`ScenarioError`.
    ``exact_step``: ``run.dt`` left out is chosen for the exact modal engine of moving forces
    (:func:`railvbi.scenario.timestep.time_step_rule` with ``exact``; a sweep's fast engine)
    when every vehicle is a moving force."""
    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
    for key in raw:
        if key not in TOP:
            raise ScenarioError(file, key, f"unknown section (expected one of: {', '.join(TOP)})")
    for key in ("run", "bridge"):
        if key not in raw:
            raise ScenarioError(file, key, "missing required section")
    if "vehicles" not in raw and "train" not in raw:
        raise ScenarioError(file, "vehicles", "missing required section (or a [train] preset)")
    run_raw = raw["run"]
    if isinstance(run_raw, dict) and run_raw.get("dt") == "auto":  # as left out: the rule's step
        run_raw = {k: v for k, v in run_raw.items() if k != "dt"}
    run = validate_table(run_raw, RUN, "run", file)
    b_kind = raw["bridge"].get("kind") if isinstance(raw["bridge"], dict) else None
    if b_kind in BRIDGE_KINDS_3D:
        from railvbi.scenario.bridges import BridgeSpecError, frame_length, validate_frame
        from railvbi.scenario.imported_bridges import imported_length, mode_count, validate_imported

        try:
            if b_kind == "frame3d":
                bridge = validate_frame(raw["bridge"], base_dir)
                length = frame_length(bridge)
            else:
                bridge = validate_imported(raw["bridge"], base_dir)
                length = imported_length(bridge)
        except BridgeSpecError as exc:
            raise ScenarioError(file, exc.key, exc.problem) from None
        except (TypeError, ValueError, IndexError) as exc:
            raise ScenarioError(file, "bridge", f"invalid bridge description: {exc}") from None
        span = bridge.get("span") or (max(bridge["spans"]) if "spans" in bridge else length)
        bridge["damping"] = validate_damping(
            raw["bridge"].get("damping"), raw["bridge"], bridge, file, span, mode_count(bridge)
        )
        d = bridge["damping"]
        if d is not None and d["kind"] == "modal" and not bridge["modal_modes"] and b_kind != "modes":
            raise ScenarioError(
                file,
                "bridge.damping.kind",
                "modal damping on a 3D frame needs its modal reduction (bridge.modal_modes > 0); "
                'or use kind = "rayleigh"',
            )
    else:
        b_raw = raw["bridge"]
        damping_raw = b_raw.get("damping") if isinstance(b_raw, dict) else None
        if isinstance(b_raw, dict):
            b_raw = {k: v for k, v in b_raw.items() if k != "damping"}
        bridge = validate_table(b_raw, BRIDGE, "bridge", file)
        length = float(sum(bridge["spans"]))
        bridge["damping"] = validate_damping(
            damping_raw, b_raw, bridge, file, max(bridge["spans"]), beam_dofs(bridge)
        )
        if bridge["modal_modes"] > beam_dofs(bridge):
            raise ScenarioError(
                file, "bridge.modal_modes", "more modes than the beam has DOFs (raise elements_per_span)"
            )

    if "train" in raw:
        vehicles_raw = expand_train(raw, bridge, length, file)
    else:
        vehicles_raw = raw["vehicles"]
    if not isinstance(vehicles_raw, list) or not vehicles_raw:
        raise ScenarioError(file, "vehicles", "at least one [[vehicles]] entry is required")
    vehicles = []
    for i, v in enumerate(vehicles_raw):
        prefix = f"vehicles[{i}]"
        if not isinstance(v, dict):
            raise ScenarioError(file, prefix, "must be a table")
        if "kind" not in v:
            raise ScenarioError(file, f"{prefix}.kind", "missing required key")
        kind = v["kind"]
        if not isinstance(kind, str) or kind not in VEHICLE:
            raise ScenarioError(
                file, f"{prefix}.kind", f"must be one of {', '.join(VEHICLE)} (got {shown(kind)})"
            )
        checked = _checked_vehicle(v, kind, prefix, file)
        if kind == "car3d":
            checked = resolve_preset(checked, Car3dParams, CAR3D_PRESETS, prefix, file)
            if bridge["kind"] not in BRIDGE_KINDS_3D:
                raise ScenarioError(
                    file, f"{prefix}.kind", 'car3d needs a 3D bridge (bridge.kind = "frame3d")'
                )
            if bridge["kind"] == "modes":
                lacking = [c for c, k in (("v", 1), ("rx", 3)) if not bridge["_present"][k]]
                if lacking:
                    raise ScenarioError(
                        file,
                        "bridge.shapes",
                        f"{bridge['_files']['shapes']}: missing column {lacking[0]!r}: car3d "
                        "needs the lateral (v) and torsional (rx) mode shapes",
                    )
            if checked["primary_stiffness_x"] <= 0:
                raise ScenarioError(
                    file,
                    f"{prefix}.primary_stiffness_x",
                    "must be > 0 (it is all that restrains the wheelset yaw)",
                )
        if kind == "external":
            _check_external(checked, prefix, file)
        if checked["repeat"] > 1 and checked["spacing"] is None:
            raise ScenarioError(file, f"{prefix}.spacing", "required when repeat > 1")
        for k in range(checked["repeat"]):
            entry = dict(checked)
            entry["position"] = checked["position"] - k * (checked["spacing"] or 0.0)
            vehicles.append(entry)

    irr_raw = raw.get("irregularity", {"kind": "none"})
    if not isinstance(irr_raw, dict):
        raise ScenarioError(file, "irregularity", "must be a table")
    ikind = irr_raw.get("kind", "none")
    if not isinstance(ikind, str) or ikind not in IRREGULARITY:
        raise ScenarioError(
            file,
            "irregularity.kind",
            f"must be one of {', '.join(IRREGULARITY)} (got {shown(ikind)})",
        )
    for key in irr_raw:
        owners = [k for k, spec in IRREGULARITY.items() if key in spec and k != ikind]
        if key != "kind" and key not in IRREGULARITY[ikind] and owners:
            raise ScenarioError(
                file,
                f"irregularity.{key}",
                f"not used with kind = {ikind!r} (it belongs to kind = {owners[0]!r})",
            )
    irr = validate_table(
        irr_raw, {"kind": Field("str", "none"), **IRREGULARITY[ikind]}, "irregularity", file
    )
    if ikind == "psd" and irr["wavelength_min"] >= irr["wavelength_max"]:
        raise ScenarioError(
            file, "irregularity.wavelength_max", "must be greater than irregularity.wavelength_min"
        )

    out = validate_table(raw.get("output", {}), OUTPUT, "output", file)
    if out["monitors"] is None:  # every span's midpoint (one span: the bridge's length)
        spans = bridge["spans"] if "spans" in bridge else [length]
        starts = np.concatenate([[0.0], np.cumsum(spans)[:-1]])
        mons = [Monitor(float(s + L / 2), f"{s + L / 2:g}") for s, L in zip(starts, spans, strict=True)]
    else:
        mons = []
        for i, (xv, rv) in enumerate(zip(out["monitors"], raw["output"]["monitors"], strict=True)):
            if not 0.0 <= xv <= length:
                raise ScenarioError(
                    file, f"output.monitors[{i}]", f"{rv!r} is off the bridge (0 to {length:g} m)"
                )
            mons.append(Monitor(xv, str(rv)))
        labels = [m.label for m in mons]
        if len(set(labels)) != len(labels):
            raise ScenarioError(file, "output.monitors", "duplicate monitor positions")

    contact = _validate_contact(raw.get("contact", {}), vehicles, run, file)
    sc = Scenario(file, raw, run, bridge, tuple(vehicles), irr, tuple(mons), base_dir, (), contact)
    return _with_step(sc, exact_step)


def _with_step(sc: Scenario, exact_step: bool) -> Scenario:
    """The end of :func:`validate`: ``run.dt`` chosen by the rule where it is left out, then the
    checks that need the built objects."""
    run = sc.run
    run["dt_rule"] = None
    if run["dt"] is None:  # chosen by the rule (scenario/timestep.py), stated in summary.json
        exact = exact_step and all(v["kind"] == "moving_force" for v in sc.vehicles)
        run["dt_rule"] = _chosen_dt(sc, exact)
        run["dt"] = run["dt_rule"]["dt"]
    _check_buildable(sc)
    return sc


def at_speed(sc: Scenario, speed: float, *, exact_step: bool = False) -> Scenario:
    """What :func:`validate` gives for ``sc.raw`` with ``run.speed = speed`` (``sc`` itself from
    :func:`validate` with this ``exact_step``), without checking again what does not depend on
    the speed: the run table is checked again, the step chosen again where the rule chooses it
    (the axle passing frequency is the speed's), and the checks that need the built objects run
    again; the bridge, vehicles, irregularity, monitors and contact are ``sc``'s (the same
    objects). A sweep's analyses of one train (1 ms of the fast engine's 9 ms an analysis was
    its validation, on a loaded 2-core machine). With creep contact, whose checks and vehicle
    settings involve the speed, the scenario is validated in full."""
    raw = {**sc.raw, "run": {**sc.raw["run"], "speed": speed}}
    if sc.contact["lateral"] == "creep":
        return validate(raw, sc.path, sc.base_dir, exact_step=exact_step)
    run_raw = raw["run"]
    if run_raw.get("dt") == "auto":  # as left out: the rule's step (validate)
        run_raw = {k: v for k, v in run_raw.items() if k != "dt"}
    run = validate_table(run_raw, RUN, "run", sc.path)
    return _with_step(dataclasses.replace(sc, raw=raw, run=run), exact_step)


_VEHICLES: dict[tuple, dict] = {}  # (kind, entry's items) -> the entry checked (this process)


def _checked_vehicle(v: dict, kind: str, prefix: str, file: str) -> dict:
    """A ``[[vehicles]]`` entry checked against its kind's keys (car2d: its preset resolved); an
    entry of scalars checked once per process (a sweep validates the same train's vehicles at
    every speed): a copy of the first result. ``prefix`` and ``file`` name the key of an error,
    which is raised each time (nothing is kept of an entry that fails)."""
    try:
        key: tuple | None = (kind, tuple(sorted(v.items())))
        hash(key)
    except TypeError:  # (a list or table among the values: checked each time)
        key = None
    if key is not None and key in _VEHICLES:
        return dict(_VEHICLES[key])
    spec = {**VEHICLE_COMMON, **VEHICLE[kind]}
    checked = validate_table(v, spec, prefix, file)
    if kind == "car2d":
        checked = resolve_car2d(checked, prefix, file)
    if key is not None and all(not isinstance(x, list | dict) for x in checked.values()):
        _VEHICLES[key] = dict(checked)
    return checked


def _check_external(v: dict, prefix: str, file: str) -> None:
    """The layout of a ``kind = "external"`` vehicle (docs/guide/distributed.md, External
    vehicles): as many static loads as contacts, ascending offsets, one name per DOF."""
    offsets, loads = v["contact_offsets"], v["static_loads"]
    if any(b < a for a, b in zip(offsets, offsets[1:], strict=False)) or offsets[0] != 0.0:
        raise ScenarioError(
            file, f"{prefix}.contact_offsets", "must start at 0 (the front contact) and ascend"
        )
    if len(loads) != len(offsets):
        raise ScenarioError(
            file,
            f"{prefix}.static_loads",
            f"{len(loads)} values for {len(offsets)} contacts (one per contact_offsets entry)",
        )
    if len(offsets) > v["n_dof"]:
        raise ScenarioError(
            file, f"{prefix}.n_dof", f"{v['n_dof']} DOFs cannot follow {len(offsets)} contacts"
        )
    names = v["dof_names"]
    if names is not None and len(names) != v["n_dof"]:
        raise ScenarioError(file, f"{prefix}.dof_names", f"{len(names)} names for n_dof = {v['n_dof']}")


def _chosen_dt(sc: Scenario, exact: bool = False) -> dict:
    """The time step rule of ``sc`` (``run.dt`` left out) as summary.json states it."""
    from railvbi.scenario.timestep import time_step_rule

    try:
        with np.errstate(all="raise"):
            rule = time_step_rule(sc, exact=exact)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        raise ScenarioError(
            sc.path,
            "run.dt",
            f"cannot be chosen: the bridge's frequencies cannot be computed ({exc}); give run.dt",
        ) from None
    return {**rule.to_json(), "source": "rule"}


def _validate_contact(table, vehicles: list[dict], run: dict, file: str) -> dict:
    """The ``[contact]`` table (docs/guide/contact.md): keys, ranges and what the
    vehicles and the solver support. With ``lateral = "creep"`` every (car3d) vehicle entry gets
    its creep settings under ``"creep"`` (the model is built from them: ``build_vehicle``)."""
    contact = validate_table(table, CONTACT, "contact", file)
    if any(v["kind"] == "external" for v in vehicles):
        if run["solver"] != "llm":
            raise ScenarioError(
                file, "run.solver", 'external vehicles run distributed: run.solver must be "llm"'
            )
        for key in ("vertical", "lateral"):
            if contact[key] != "rigid":
                raise ScenarioError(
                    file, f"contact.{key}", "external vehicles need rigid contact (the default)"
                )
    if contact["vertical"] != "rigid" and run["solver"] == "iterative":
        raise ScenarioError(
            file,
            "contact.vertical",
            f'{contact["vertical"]!r} is not available with run.solver = "iterative" '
            "(use llm or coupled)",
        )
    if contact["track_damping"] > 0.0 and (
        contact["vertical"] == "rigid" or contact["track_stiffness"] is None
    ):
        raise ScenarioError(
            file,
            "contact.track_damping",
            "a dashpot beside the series track spring needs contact.track_stiffness and a "
            'compliant contact.vertical ("hertz-linear" or "hertz")',
        )
    if contact["spin"] and contact["lateral"] != "creep":
        raise ScenarioError(file, "contact.spin", 'spin creep needs lateral = "creep" (car3d vehicles)')
    if contact["lateral"] == "creep":
        _apply_creep(contact, run, vehicles, file)
    return contact


def _apply_creep(contact: dict, run: dict, vehicles: list[dict], file: str) -> None:
    """Check ``lateral = "creep"`` against the vehicles and give each its creep settings."""
    for i, v in enumerate(vehicles):
        if v["kind"] != "car3d":
            raise ScenarioError(
                file,
                "contact.lateral",
                f'"creep" needs car3d vehicles (vehicle {i} is {v["kind"]}); or lateral = "rigid"',
            )
    from railvbi.vehicle import creep

    if run["speed"] < creep.MIN_SPEED:
        raise ScenarioError(
            file,
            "run.speed",
            f'{run["speed"]:g} m/s: lateral = "creep" needs at least {creep.MIN_SPEED:g} m/s (the '
            "linear creep law's damping 2 f22 / V grows without bound as V -> 0)",
        )
    if contact["polach_ks"] > contact["polach_ka"]:
        raise ScenarioError(
            file,
            "contact.polach_ks",
            f"{contact['polach_ks']:g} is above polach_ka = {contact['polach_ka']:g}: Polach's "
            "reduction factors need kS <= kA <= 1 (with it |T| <= mu N)",
        )
    if contact["spin"] and contact["saturation"] != "shen-hedrick-elkins":
        raise ScenarioError(
            file,
            "contact.spin",
            f'spin creep is implemented with saturation = "shen-hedrick-elkins" only (got '
            f"{contact['saturation']!r})",
        )
    coefficients = contact["creep_coefficients"]
    if contact["spin"] and coefficients is not None:
        raise ScenarioError(
            file,
            "contact.spin",
            "spin creep takes Kalker's f11, f22, f23 from Hertz's ellipse: leave out "
            "contact.creep_coefficients",
        )
    if coefficients is not None and len(coefficients) != 2:
        raise ScenarioError(
            file,
            "contact.creep_coefficients",
            f"must be [f11, f22] in N (got {len(coefficients)} values)",
        )
    if coefficients is None:  # from Hertz's ellipse and Kalker's table: the ellipse must be in it
        R = contact["rail_head_radius"]
        for i, v in enumerate(vehicles):
            g = creep.ellipse_ratio(v["rolling_radius"], R)
            if not 0.1 <= g <= 10.0:
                raise ScenarioError(
                    file,
                    "contact.rail_head_radius",
                    f"{R:g} m with the rolling radius {v['rolling_radius']:g} m of vehicle {i} "
                    f"gives a contact ellipse a/b = {g:.3g}, outside Kalker's table (0.1 to 10); "
                    "give contact.creep_coefficients = [f11, f22] [N], or the radii of a real "
                    "wheel and rail (a rail crown of about 0.3 m)",
                )
    for v in vehicles:
        v["creep"] = {
            "speed": run["speed"],
            "conicity": contact["conicity"],
            "friction": contact["friction"],
            "creep_coefficients": None if coefficients is None else tuple(coefficients),
            "saturation": contact["saturation"],
            "polach": (contact["polach_ka"], contact["polach_ks"]),
            "rail_head_radius": contact["rail_head_radius"],
            "flange": None
            if contact["saturation"] == "none"
            else (
                contact["flange_clearance"],
                contact["flange_stiffness"],
                math.radians(contact["flange_angle"]),
            ),
        }
        if contact["spin"]:
            v["creep"]["spin"] = True


def _check_buildable(sc: Scenario) -> None:
    """Checks that need the built objects: the irregularity file and its coverage."""
    if sc.irregularity["kind"] != "file":
        return
    try:
        profile = sc.build_profile()
    except track.IrregularityError as exc:
        raise ScenarioError(sc.path, "irregularity.path", str(exc)) from None
    train = sc.build_train()
    x0 = np.concatenate([v.contact_x0 for v in train.vehicles])
    travel = sc.run["speed"] * sc.n_steps(train) * sc.run["dt"]
    lo = float(x0.min() - sc.run["speed"] * sc.run["dt"])  # initial rates use r at t = -dt
    hi = float(x0.max() + travel)
    if lo < profile.x_min or hi > profile.x_max:
        raise ScenarioError(
            sc.path,
            "irregularity.path",
            f"the profile covers x = {profile.x_min:g} to {profile.x_max:g} m but the contacts "
            f"run from {lo:g} to {hi:g} m",
        )
