"""Plausibility: values that are legal but probably not what was meant (docs/guide/checks.md lists
every rule and its threshold)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from railvbi.analysis.work import run_seconds
from railvbi.errors import InputError
from railvbi.scenario.model import Scenario


class Implausible(InputError):
    """Strict mode: a plausibility warning taken as an error. Exit 2."""


@dataclass(frozen=True)
class Finding:
    """A plausibility warning: the rule, the scenario key it is about and what looks wrong."""

    rule: str
    key: str
    message: str

    def __str__(self) -> str:
        return f"{self.key}: {self.message}"


# usual ranges (docs/guide/checks.md): rule, low, high, unit, what a value below / above
# the range probably means
KMH_SPEED = 125.0  # [m/s] (450 km/h): above every operating line speed (350 km/h)


STEPS_PER_WAVELENGTH = 10  # fewer: the shortest irregularity wavelength is resolved poorly


STEPS_PER_AXLE_PERIOD = 10  # fewer: the axle-passage frequency v / d is resolved poorly


MIN_AXLE_GAP = 1.0  # [m]: less than a wheel diameter between two vehicles' contacts


STEPS_PER_CONTACT_PERIOD = 10  # fewer: the wheel-on-rail (Hertz) mode is integrated poorly


CRITICAL_SPEED_FRACTION = 0.9  # above: the hunting mode is barely damped (lateral creep)


PASSING_BAND = 1.2  # the wheel-track mode within [f_min / 1.2, 1.2 f_max] of v / wavelength


RANGES = {
    "mass-per-length": (1.0e3, 1.0e5, "kg/m", "t/m instead of kg/m?", ""),
    "bending-stiffness": (1.0e7, 1.0e13, "N m^2", "kN m^2 or MN m^2?", ""),
    "elastic-modulus": (1.0e9, 1.0e12, "Pa", "GPa or MPa instead of Pa?", ""),
    "span": (1.0, 1000.0, "m", "", "mm instead of m?"),
    "vehicle-mass": (100.0, 2.0e5, "kg", "t instead of kg?", ""),
    "axle-load": (1.0e3, 1.0e6, "N", "kN instead of N?", ""),
    "irregularity-amplitude": (0.0, 0.05, "m", "", "mm instead of m?"),
    # a vehicle's lowest natural frequency with its wheels held on a rigid rail (rigid-body
    # modes below 1 mHz left out): 0.4-2.7 Hz for every model and preset here; a stiffness in
    # kN/m gives 1/32 of it, one in N/mm (or masses in t) 32 times it
    "vehicle-frequency": (
        0.1,
        20.0,
        "Hz",
        "a stiffness in kN/m instead of N/m?",
        "a stiffness in N/mm, or masses in t?",
    ),
    "wheel-radius": (0.2, 0.7, "m", "", "mm instead of m?"),
    "rail-head-radius": (0.01, 2.0, "m", "", "mm instead of m?"),
    "hertz-constant": (1.0e9, 1.0e13, "N/m^1.5", "", ""),
    "track-stiffness": (1.0e6, 1.0e11, "N/m", "kN/m instead of N/m?", ""),
}


# the key most likely behind a lowest vehicle frequency out of range (the body's bounce)
FREQUENCY_KEY = {
    "sprung_mass": "stiffness",
    "car2d": "secondary_stiffness",
    "car3d": "secondary_stiffness_z",
}


RIGID_BODY_HZ = 1e-3  # [Hz] below: a rigid-body motion of a vehicle (car3d's free x), not a mode


def _range(rule: str, key: str, value: float, label: str = "") -> list[Finding]:
    lo, hi, unit, below, above = RANGES[rule]
    if lo <= value <= hi:
        return []
    hint = below if value < lo else above
    what = label or rule.replace("-", " ")
    return [
        Finding(
            rule,
            key,
            f"{value:g} {unit} is far outside the usual range of a {what} ({lo:g} to {hi:g} {unit})"
            + (f": {hint}" if hint else ""),
        )
    ]


def _track_element_length(sc: Scenario) -> float:
    """Shortest element along the track [m]."""
    b = sc.bridge
    if b["kind"] == "beam" or b.get("generator") == "box_girder":
        return min(b["spans"]) / b["elements_per_span"]
    if b["generator"] == "arch":
        tied = b["arch_kind"] == "tied"
        n_p = int(b.get("n_panels", 30 if tied else 16))
        return float(b["span"]) / (n_p * (4 if tied else 6))
    if "_points" in b:  # imported bridges: the track nodes' coordinates
        points = np.asarray(b["_points"], dtype=float)
    else:
        points = np.asarray([b["nodes"][i] for i in b["track"]], dtype=float)
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).min())


def _track_sections(sc: Scenario) -> list[tuple[str, dict]]:
    """(key, section table) of the sections that carry the track, where the scenario gives them."""
    b = sc.bridge
    if b["kind"] != "frame3d":
        return []
    if b["generator"] == "box_girder":
        return [("bridge.section", b["section"])] if "section" in b else []
    if b["generator"] != "explicit":
        return []
    track = [int(i) for i in b["track"]]
    pairs = {frozenset(p) for p in zip(track[:-1], track[1:], strict=True)}
    used = sorted({int(e[2]) if len(e) > 2 else 0 for e in b["elements"] if frozenset(e[:2]) in pairs})
    return [(f"bridge.sections[{i}]", b["sections"][i]) for i in used]


def _vehicle_masses(v: dict) -> list[tuple[str, float]]:
    if v["kind"] == "sprung_mass":
        return [("mass", v["mass"])]
    if v["kind"] in ("car2d", "car3d"):
        return [("body_mass", v["body_mass"])]
    return []


def plausibility(sc: Scenario, exact_step: bool = False) -> list[Finding]:
    """Findings for values that are legal but probably not what was meant (module docstring).
    ``exact_step``: the run's engine is the exact modal engine of moving forces (its time step
    rule: :func:`railvbi.scenario.timestep.time_step_rule` with ``exact``)."""
    out: list[Finding] = []
    run, b = sc.run, sc.bridge
    v, dt = run["speed"], run["dt"]
    travel = max(v * dt, 1e-300)  # [m] per step (> 0: speed and dt are; the product can underflow)
    if v > KMH_SPEED:
        out.append(
            Finding(
                "speed-kmh",
                "run.speed",
                f"{v:g} m/s is {v * 3.6:g} km/h, beyond any operating line speed: km/h instead of "
                f"m/s? ({v:g} km/h = {v / 3.6:.4g} m/s)",
            )
        )
    out += _dt_rule(sc, exact_step)
    d = b.get("damping") or {}
    if "delta_zeta" in d.get("statement", "") and any(v["kind"] != "moving_force" for v in sc.vehicles):
        out.append(
            Finding(
                "delta-zeta-interaction",
                "bridge.damping.delta_zeta",
                "the additional damping of EN 1991-2 eq. 6.13 stands in for the vehicle-bridge "
                "interaction of moving-force models; with vehicles that have DOFs it counts that "
                "damping twice: delta_zeta = false",
            )
        )
    el = _track_element_length(sc)
    if travel > el:
        out.append(
            Finding(
                "step-element",
                "run.dt",
                f"the train moves {travel:.3g} m per step, more than an element of the bridge "
                f"({el:.3g} m): use dt <= {el / v:.2g} s",
            )
        )
    irr = sc.irregularity
    lam_min = {"psd": irr.get("wavelength_min"), "sine": irr.get("wavelength")}.get(irr["kind"])
    if lam_min is not None and lam_min < STEPS_PER_WAVELENGTH * travel:
        key = "irregularity.wavelength_min" if irr["kind"] == "psd" else "irregularity.wavelength"
        alias = " (aliased: above the Nyquist frequency)" if lam_min < 2 * travel else ""
        out.append(
            Finding(
                "step-wavelength",
                key,
                f"the shortest wavelength {lam_min:g} m is sampled {lam_min / travel:.3g} times per "
                f"wavelength at {v:g} m/s and dt = {dt:g} s{alias}; {STEPS_PER_WAVELENGTH} or more "
                f"need dt <= {lam_min / (STEPS_PER_WAVELENGTH * v):.2g} s",
            )
        )
    train = sc.build_train()
    T = run_seconds(sc, train.rearmost_x0)
    L = sc.bridge_length
    front = max(float(tv.contact_x0.max()) for tv in train.vehicles)
    if front + v * T < 0.0:
        out.append(
            Finding(
                "never-on-bridge",
                "run.duration" if run["duration"] is not None else _vehicle_key(sc, 0, "position"),
                f"no vehicle reaches the bridge: the front contact is at x = {front + v * T:.4g} m "
                f"when the run ends (t = {T:.4g} s)",
            )
        )
    gaps = []
    for k, tv in enumerate(train.vehicles):
        x = np.unique(tv.contact_x0)
        where = _vehicle_key(sc, k, "position")
        if x.size > 1:
            gaps.append(float(np.diff(x).min()))
        if x.min() >= L:
            out.append(
                Finding(
                    "never-on-bridge",
                    where,
                    f"vehicle {k} starts past the end of the bridge (x = {x.min():g} m >= {L:g} m)",
                )
            )
        elif np.any((x > 1e-9 * L) & (x < L)):
            out.append(
                Finding(
                    "starts-on-bridge",
                    where,
                    f"vehicle {k} starts on the bridge (a contact at x = {x[x > 0].min():g} m): the "
                    "bridge starts at rest without its weight, so the run begins with a start-up "
                    "impulse; start it at x <= 0",
                )
            )
        if k:
            ahead = np.unique(train.vehicles[k - 1].contact_x0)
            gap = float(ahead.min() - x.max())
            if gap < MIN_AXLE_GAP:
                out.append(
                    Finding(
                        "overlap",
                        where,
                        f"vehicles {k - 1} and {k} overlap: {gap:.3g} m from the last contact of "
                        f"one to the first of the other (less than {MIN_AXLE_GAP:g} m, a wheel "
                        "diameter); check position and spacing",
                    )
                )
    if gaps:
        d = min(gaps)
        if d / travel < STEPS_PER_AXLE_PERIOD:
            out.append(
                Finding(
                    "step-speed",
                    "run.dt",
                    f"at {v:g} m/s the axles pass every {d / v:.3g} s ({d:g} m apart), only "
                    f"{d / travel:.3g} steps: the loading frequency {v / d:.3g} Hz needs dt <= "
                    f"{d / (STEPS_PER_AXLE_PERIOD * v):.2g} s",
                )
            )
    # values far outside the usual range of their quantity
    if b["kind"] == "beam":
        out += _range("mass-per-length", "bridge.mass", b["mass"], "bridge mass per length")
        out += _range("bending-stiffness", "bridge.EI", b["EI"], "bridge bending stiffness")
    for key, sec in _track_sections(sc):
        mpl = sec.get("mass_per_length", sec["rho"] * sec["A"])
        sub = "mass_per_length" if "mass_per_length" in sec else "rho"
        out += _range("mass-per-length", f"{key}.{sub}", mpl, "deck mass per length")
        out += _range("elastic-modulus", f"{key}.E", sec["E"], "Young's modulus")
    spans = b.get("spans") or ([b["span"]] if "span" in b else [])
    for i, s in enumerate(spans):
        key = f"bridge.spans[{i}]" if "spans" in b else "bridge.span"
        out += _range("span", key, s, "bridge span")
    seen = set()
    for k, veh in enumerate(sc.vehicles):
        for name, m in _vehicle_masses(veh):
            key = _vehicle_key(sc, k, name)
            if key not in seen:
                seen.add(key)
                out += _range("vehicle-mass", key, m, "vehicle mass")
        if veh["kind"] == "moving_force":
            key = _vehicle_key(sc, k, "load")
            if key not in seen:
                seen.add(key)
                out += _range("axle-load", key, veh["load"], "wheel or axle load")
    out += _vehicle_frequencies(sc, train)
    c = sc.contact
    if c["vertical"] != "rigid":
        for name, key in (
            ("wheel_radius", "wheel-radius"),
            ("rail_head_radius", "rail-head-radius"),
            ("hertz_constant", "hertz-constant"),
            ("track_stiffness", "track-stiffness"),
        ):
            if c.get(name) is not None:
                out += _range(key, f"contact.{name}", c[name], name.replace("_", " "))
    out += _contact_modes(sc, train)
    out += _critical_speeds(sc, train)
    if irr["kind"] == "sine":
        out += _range("irregularity-amplitude", "irregularity.amplitude", irr["amplitude"])
    if irr["kind"] == "file":
        prof = sc.build_profile()
        peak = float(np.max(np.abs(prof.r)))
        found = _range("irregularity-amplitude", "irregularity.path", peak, "rail irregularity")
        out += [Finding(f.rule, f.key, f"the profile reaches {f.message}") for f in found]
        spacing = float(np.median(np.diff(prof.x)))
        if travel > spacing:
            out.append(
                Finding(
                    "step-wavelength",
                    "irregularity.path",
                    f"the train moves {travel:.3g} m per step, more than the profile's sample "
                    f"spacing ({spacing:.3g} m): its shortest wavelengths are aliased",
                )
            )
    return one_per_cause(out)


def one_per_cause(findings: list[Finding]) -> list[Finding]:
    """One finding per rule and key: the first one's message and how many more there are (50
    vehicles of a train starting on the bridge are one warning, not 50)."""
    groups: dict[tuple[str, str], list[Finding]] = {}
    for f in findings:
        groups.setdefault((f.rule, f.key), []).append(f)
    out = []
    for (rule, key), fs in groups.items():
        more = f" (and {len(fs) - 1} more of the same cause)" if len(fs) > 1 else ""
        out.append(Finding(rule, key, fs[0].message + more))
    return out


def _dt_rule(sc: Scenario, exact: bool = False) -> list[Finding]:
    """The ``dt-rule`` rule: a given ``run.dt`` coarser than the time step rule
    (:mod:`railvbi.scenario.timestep`) is kept and warned of."""
    if sc.run.get("dt_rule") is not None:  # chosen by the rule
        return []
    from railvbi.analysis.work import bridge_size
    from railvbi.scenario.timestep import MAX_RULE_DOFS, time_step_rule

    if bridge_size(sc)[0] > MAX_RULE_DOFS:  # the work guard speaks first; no eigen-solve here
        return []
    try:
        with np.errstate(all="raise"):
            rule = time_step_rule(sc, exact=exact)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError):
        return []  # the model checks report what cannot be computed
    dt = sc.run["dt"]
    if dt <= rule.dt * (1.0 + 1e-9):
        return []
    return [
        Finding(
            "dt-rule",
            "run.dt",
            f"{dt:g} s is coarser than the time step rule's {rule.dt:.3g} s ({rule.governing} "
            f"frequency {rule.governing_hz:.4g} Hz): the peak deck accelerations may be off by "
            "more than 0.5% (1 ms gave 1.3% on a 15 m span); leave run.dt out to have it chosen",
        )
    ]


def _vehicle_frequencies(sc: Scenario, train) -> list[Finding]:
    """The ``vehicle-frequency`` rule, once per distinct vehicle model of the train."""
    from railvbi.analysis.modes import vehicle_modes

    out: list[Finding] = []
    seen: set = set()
    for k, tv in enumerate(train.vehicles):
        m = tv.model
        if not m.is_constrained:
            continue
        ident = (m.kind, m.M.tobytes(), m.K.tobytes(), m.W.tobytes())
        if ident in seen:
            continue
        seen.add(ident)
        try:  # extreme values: no modes to judge, and the model checks report them
            with np.errstate(all="ignore"):
                freqs = [f["frequency_hz"] for f in vehicle_modes(m)]
        except (np.linalg.LinAlgError, ValueError, ArithmeticError):
            continue
        elastic = [f for f in freqs if f >= RIGID_BODY_HZ and math.isfinite(f)]
        if elastic:
            key = _vehicle_key(sc, k, FREQUENCY_KEY.get(m.kind, "stiffness"))
            out += _range(
                "vehicle-frequency", key, min(elastic), f"vehicle's lowest frequency (vehicle {k})"
            )
    return out


def contact_mode_frequency(sc: Scenario, model) -> float | None:
    """The wheel-on-rail mode [Hz] of ``model`` under compliant vertical contact: the mass a
    wheel's contact moves, m = 1 / (w^T M^-1 w) (w its column of W; for a car3d wheel the
    wheelset's mass and roll inertia, 1 / (1/m_w + b0^2 / I_x)), on the Hertz spring linearized at
    the static wheel load, k_H = 1.5 C_H^{2/3} P0^{1/3}, in series with the track spring k_t:
    f = sqrt(k / m) / 2 pi. None for rigid contact or a massless wheel."""
    modes = _contact_mode_springs(sc, model)
    return max((f for f, *_ in modes), default=None)


def _contact_mode_springs(sc: Scenario, model) -> list[tuple[float, float, float, float]]:
    """Per vertical contact of ``model`` with a mass: (f [Hz] of ``contact_mode_frequency``, the
    mass m [kg], the contact's Hertz spring n_w k_H [N/m], n_w) (empty for rigid contact)."""
    from railvbi.interface.contact import hertz_constant, linear_stiffness

    c = sc.contact
    if c["vertical"] == "rigid" or not model.is_constrained:
        return []
    d = np.diag(model.M)
    n_w = 1.0 if model.kind == "car3d" else 2.0
    radius = c["wheel_radius"] or getattr(model, "r0", None) or 0.46
    C_H = c["hertz_constant"] or hertz_constant(radius, c["rail_head_radius"])
    P0 = model.static_contact_forces
    out = []
    for j, kind in enumerate(model.kinds):
        w = model.W[:, j]
        on = w != 0.0
        if kind != "z" or np.any(d[on] <= 0.0):
            continue
        m = 1.0 / float(np.sum(w[on] ** 2 / d[on]))  # M is diagonal for every model here
        k_H = n_w * linear_stiffness(C_H, P0[j] / n_w)
        k = k_H
        if c["track_stiffness"]:
            k = 1.0 / (1.0 / k + 1.0 / (n_w * c["track_stiffness"]))
        out.append((math.sqrt(k / m) / (2 * math.pi), m, k_H, n_w))
    return out


def contact_mode_damping(sc: Scenario, model) -> float | None:
    """The damping ratio [-] of the lowest wheel-track mode of ``model`` with rail-pad damping
    (``track_damping`` c beside k_t, docs/formulation.md §13.6): the mass m on the Hertz spring k_H
    in series with the Kelvin element (n_w k_t, n_w c), whose characteristic polynomial is
    m c' s^3 + m (k_H + k_t') s^2 + k_H c' s + k_H k_t' = 0 (primes: n_w times a wheel's); zeta =
    -Re(s) / |s| of its complex pair. None without damping or without such a mode."""
    c = sc.contact
    c_d, k_t = c.get("track_damping") or 0.0, c.get("track_stiffness")
    modes = _contact_mode_springs(sc, model)
    if not (c_d > 0.0 and k_t and modes):
        return None
    _, m, k_H, n_w = min(modes)
    kt, cd = n_w * k_t, n_w * c_d
    roots = np.roots([m * cd, m * (k_H + kt), k_H * cd, k_H * kt])
    pair = roots[np.abs(roots.imag) > 0.0]
    if pair.size == 0:  # overdamped
        return 1.0
    s = pair[0]
    return float(-s.real / abs(s))


def _contact_modes(sc: Scenario, train) -> list[Finding]:
    """``contact-steps``: the wheel-on-rail mode has fewer than 10 steps per period;
    ``contact-resonance``: it falls on the irregularity's passing frequencies v / wavelength."""
    out: list[Finding] = []
    if sc.contact["vertical"] == "rigid":
        return out
    dt, v = sc.run["dt"], sc.run["speed"]
    freqs = [f for tv in train.vehicles if (f := contact_mode_frequency(sc, tv.model)) is not None]
    if not freqs:
        return out
    f = max(freqs)
    if 1.0 / (f * dt) < STEPS_PER_CONTACT_PERIOD:
        out.append(
            Finding(
                "contact-steps",
                "run.dt",
                f"the wheel-on-rail (Hertz) mode at {f:.3g} Hz has {1 / (f * dt):.2g} steps per "
                f"period at dt = {dt:g} s (its period comes out long, its response damped); "
                f"{STEPS_PER_CONTACT_PERIOD} or more need "
                f"dt <= {1 / (STEPS_PER_CONTACT_PERIOD * f):.2g} s",
            )
        )
    irr = sc.irregularity
    if irr["kind"] == "psd":
        lo, hi = v / irr["wavelength_max"], v / irr["wavelength_min"]
        f_low = min(freqs)
        if lo / PASSING_BAND <= f_low <= hi * PASSING_BAND:
            zetas = [z for tv in train.vehicles if (z := contact_mode_damping(sc, tv.model))]
            damped = ""
            if zetas:  # the pads damp it: say how much (the lightest damped vehicle)
                damped = (
                    f" (with track_damping = {sc.contact['track_damping']:g} N s/m its damping "
                    f"ratio is {min(zetas):.2g})"
                )
            key = "contact.track_stiffness" if sc.contact["track_stiffness"] else "contact.vertical"
            out.append(
                Finding(
                    "contact-resonance",
                    key,
                    f"the wheel-track mode at {f_low:.3g} Hz falls on the irregularity's passing "
                    f"frequencies v / wavelength ({lo:.3g} to {hi:.3g} Hz at {v:g} m/s): expect "
                    "large wheel-load swings and lift-off" + damped,
                )
            )
    return out


def _critical_speeds(sc: Scenario, train) -> list[Finding]:
    """``critical-speed``: with lateral creep, a car3d runs above 90 % of its linear critical
    (hunting) speed (``railvbi.vehicle.stability.critical_speed``, once per distinct preset)."""
    out: list[Finding] = []
    c = sc.contact
    if c["lateral"] != "creep":
        return out
    from railvbi.vehicle import stability

    v = sc.run["speed"]
    seen: dict[bytes, float | None] = {}
    coefficients = tuple(c["creep_coefficients"]) if c["creep_coefficients"] else None
    for k, tv in enumerate(train.vehicles):
        p = getattr(tv.model, "params", None)
        if tv.model.kind != "car3d" or p is None:
            continue
        ident = repr(p).encode()
        if ident not in seen:
            try:
                with np.errstate(all="ignore"):
                    r = stability.critical_speed(
                        p, c["conicity"], coefficients, bracket=(1.0, max(300.0, 2 * v))
                    )
                seen[ident] = r.critical_speed
            except (ValueError, np.linalg.LinAlgError, ArithmeticError):
                seen[ident] = None
            vc = seen[ident]
            if vc is not None and v > CRITICAL_SPEED_FRACTION * vc:
                out.append(
                    Finding(
                        "critical-speed",
                        "run.speed",
                        f"{v:g} m/s is {100 * v / vc:.0f} % of vehicle {k}'s linear critical "
                        f"(hunting) speed {vc:.4g} m/s at conicity {c['conicity']:g}: its hunting "
                        "mode is barely damped and dominates the lateral response (yaw dampers, a "
                        "lower conicity or a lower speed)",
                    )
                )
    return out


def _entry(sc: Scenario, k: int) -> int:
    """The [[vehicles]] entry of expanded vehicle ``k`` (``repeat`` expands an entry)."""
    first = 0
    for i, v in enumerate(sc.raw.get("vehicles", [])):
        first += int(v.get("repeat", 1))
        if k < first:
            return i
    return k


def _vehicle_key(sc: Scenario, k: int, name: str) -> str:
    """The scenario key of ``name`` of expanded vehicle ``k``: in its [[vehicles]] entry, or
    the [train] table that made it (``position``; the preset for everything else)."""
    if "train" in sc.raw:
        return f"train.{name if name == 'position' else 'preset'}"
    return f"vehicles[{_entry(sc, k)}].{name}"
