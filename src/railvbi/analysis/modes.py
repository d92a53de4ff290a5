"""Natural frequencies: the bridge, and each vehicle with its wheels held on a rigid rail."""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from railvbi.bridge.beam import natural_frequencies
from railvbi.scenario.model import Scenario
from railvbi.vehicle.models import VehicleModel


def vehicle_modes(model: VehicleModel) -> list[dict]:
    """Modes of ``model`` with every contact held (W^T u = 0), lowest first.

    The constrained motions are u = Z q with Z an orthonormal null-space basis of W^T; then
    Z^T K Z q = omega^2 Z^T M Z q. Each mode is labelled by the DOF with the largest share of
    kinetic energy (m_i phi_i^2).
    """
    if not model.is_constrained:
        return []
    K, M, W, names = model.K, model.M, model.W, model.dof_names
    massless = np.flatnonzero((np.diag(M) <= 0.0) & ~np.any(W != 0.0, axis=1))
    if massless.size:  # massless DOFs no contact holds (yaw-damper nodes): condensed statically
        keep = np.setdiff1d(np.arange(M.shape[0]), massless)
        Kmm = K[np.ix_(massless, massless)]
        K = K[np.ix_(keep, keep)] - K[np.ix_(keep, massless)] @ np.linalg.solve(
            Kmm, K[np.ix_(massless, keep)]
        )
        M, W = M[np.ix_(keep, keep)], W[keep]
        names = tuple(names[i] for i in keep)
    Z = sla.null_space(W.T)
    if Z.shape[1] == 0:
        return []
    Kr, Mr = Z.T @ K @ Z, Z.T @ M @ Z
    w2, Q = sla.eigh(Kr, Mr)
    out = []
    for lam, q in zip(w2, Q.T, strict=True):
        phi = Z @ q
        energy = np.diag(M) * phi**2
        out.append(
            {
                "frequency_hz": float(np.sqrt(max(lam, 0.0)) / (2 * np.pi)),
                "dominant_dof": names[int(np.argmax(energy))],
            }
        )
    return out


def _rigid_lateral(sc: Scenario, k: int, model: VehicleModel) -> VehicleModel:
    """``model`` without lateral creep (its modes: the suspension with the wheels held; the creep
    law is speed dependent and not symmetric, see ``hunting_report``)."""
    if getattr(model, "creep", None) is None:
        return model
    from railvbi.scenario.model import build_vehicle

    return build_vehicle({**sc.vehicles[k], "creep": None})


def hunting_report(sc: Scenario) -> list[dict]:
    """Linear critical (hunting) speed of every car3d of ``sc`` on rigid track, with the creep
    settings of ``[contact]`` (conicity, creep_coefficients; docs/formulation.md §14.4), whether or not
    the run itself uses creep. Vehicles with equal parameters are analysed once. Each entry also
    gives the scenario's speed and its margin to the critical speed: ``speed_m_s``,
    ``margin_m_s`` = critical - speed (negative: above it) and ``speed_fraction`` = speed /
    critical (None where no critical speed was found)."""
    from railvbi.scenario.schema import CONTACT, validate_table
    from railvbi.vehicle.car3d import Car3dParams
    from railvbi.vehicle.stability import critical_speed

    contact = validate_table(sc.raw.get("contact", {}), CONTACT, "contact", sc.path)
    coefficients = contact["creep_coefficients"]
    done: dict[Car3dParams, dict] = {}
    out = []
    for k, v in enumerate(sc.vehicles):
        if v["kind"] != "car3d":
            continue
        p = Car3dParams(**{f: v[f] for f in Car3dParams.__dataclass_fields__})
        if p not in done:
            res = critical_speed(
                p, contact["conicity"], None if coefficients is None else tuple(coefficients)
            )
            done[p] = {
                "critical_speed_m_s": res.critical_speed,
                "critical_speed_km_h": None if res.critical_speed is None else res.critical_speed * 3.6,
                "frequency_hz": None if res.frequency_hz is None else float(res.frequency_hz),
                "bracket_m_s": list(res.bracket),
                "conicity": contact["conicity"],
            }
        vc = done[p]["critical_speed_m_s"]
        speed = float(sc.run["speed"])
        out.append(
            {
                "index": k,
                **done[p],
                "speed_m_s": speed,
                "margin_m_s": None if vc is None else vc - speed,
                "speed_fraction": None if vc is None else speed / vc,
            }
        )
    return out


SHAPES_NOTE = (
    "mass-normalised mode shapes (phi^T M phi = 1) at the track nodes, per mode: u, v, w [m] and "
    "rx, ry, rz [rad] along and about the global axes (2D beams: w and ry = -dw/dx)"
)


def _track_report(full, shapes: np.ndarray) -> dict:
    """The track nodes and the mode shapes there (``--json``: ``bridge.track``)."""
    from railvbi.bridge.frame3d import DOF_NAMES

    nodes = np.asarray(full.track_nodes)
    ids = getattr(full, "node_ids", None)
    ids = nodes if ids is None else np.asarray(ids)[nodes]
    points = full.track_line.points
    return {
        "note": SHAPES_NOTE,
        "nodes": [int(i) for i in ids],
        "s_m": [float(v) for v in full.track_line.s_nodes],
        "coordinates_m": [[float(c) for c in p] for p in points],
        "shapes": [
            {name: [float(v) for v in mode[:, k]] for k, name in enumerate(DOF_NAMES)} for mode in shapes
        ],
    }


def _beam_track_report(beam, n: int) -> dict:
    """The 2D beam's nodes and its mode shapes there (w, ry = -dw/dx)."""
    from railvbi.bridge.beam import modes

    _, phi = modes(beam.M, beam.K, n)
    free = beam.dof_map >= 0
    out = []
    for j in range(phi.shape[1]):
        nodal = np.zeros(beam.dof_map.shape)
        nodal[free] = phi[beam.dof_map[free], j]
        out.append({"w": [float(v) for v in nodal[:, 0]], "ry": [float(-v) for v in nodal[:, 1]]})
    return {
        "note": SHAPES_NOTE,
        "nodes": list(range(beam.x_nodes.size)),
        "s_m": [float(v) for v in beam.x_nodes],
        "coordinates_m": [[float(x), 0.0, 0.0] for x in beam.x_nodes],
        "shapes": out,
    }


def scenario_modes(sc: Scenario, count: int = 6) -> dict:
    """Bridge frequencies (``count`` lowest) and vehicle modes of scenario ``sc``."""
    bridge = sc.build_bridge()
    train = sc.build_train()
    if sc.is_3d:
        from railvbi.bridge.frame3d import describe_and_shapes

        full = getattr(bridge, "full", bridge)
        modes, shapes = describe_and_shapes(bridge, count)
        freqs = [float(f) for f, _ in modes]
        kinds = [str(k) for _, k in modes]
        track = _track_report(full, shapes)
    else:
        freqs, kinds = natural_frequencies(bridge.M, bridge.K, count).tolist(), None
        track = _beam_track_report(getattr(bridge, "full", bridge), len(freqs))
    return {
        "bridge": {
            "frequencies_hz": freqs,
            **({"mode_types": kinds} if kinds else {}),
            "track": track,
        },
        "vehicles": [
            {
                "index": k,
                "kind": tv.model.kind,
                # an external vehicle's matrices are its own process's: no modes here
                "modes": []
                if tv.model.kind == "external"
                else vehicle_modes(_rigid_lateral(sc, k, tv.model)),
            }
            for k, tv in enumerate(train.vehicles)
        ],
    }
