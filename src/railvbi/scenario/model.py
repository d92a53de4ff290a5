"""The validated Scenario: its tables, and the models it builds (train, bridge, track, integrator)."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from railvbi.numerics.integrator import IntegratorParams, Scheme, make_params
from railvbi.scenario.damping import beam_damping
from railvbi.scenario.schema import BRIDGE_KINDS_3D, CONTACT_DEFAULT, MAX_STEPS, ScenarioError
from railvbi.track import irregularity as track
from railvbi.vehicle.car3d import Car3dParams, car3d, with_creep
from railvbi.vehicle.models import (
    Car2dParams,
    VehicleModel,
    car2d,
    external,
    moving_force,
    sprung_mass,
)
from railvbi.vehicle.train import Train, TrainVehicle

DECK_POINTS_PER_SPAN = 40  # deck-wide envelope: at least this many intervals per span
DECK_POINT_SPACING = 0.5  # [m]: and at most this far apart
MAX_DECK_POINTS = 4000  # in all (more spans: fewer per span)


def is_deck_label(label: str) -> bool:
    """Whether a monitor label is one of :attr:`Scenario.deck_points` (not a history monitor)."""
    return label.startswith("deck:")


@dataclass(frozen=True)
class Monitor:
    """A monitor position [m] and its label as written in the scenario (``bridge.uz@<label>``)."""

    x: float
    label: str


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. ``raw`` is the effective TOML content after ``--set`` overrides."""

    path: str
    raw: dict
    run: dict
    bridge: dict
    vehicles: tuple[dict, ...]
    irregularity: dict
    monitors: tuple[Monitor, ...]
    base_dir: Path
    overrides: tuple[str, ...] = ()  # the --set options that made ``raw`` from the file
    contact: dict = field(default_factory=lambda: dict(CONTACT_DEFAULT))  # [contact], validated

    @property
    def solver(self) -> str:
        """Interaction solver name."""
        return self.run["solver"]

    @property
    def integrator_params(self) -> IntegratorParams:
        """Integrator coefficients from ``run.integrator``, ``run.dt`` and ``run.rho_inf``."""
        return make_params(Scheme(self.run["integrator"]), self.run["dt"], self.run["rho_inf"])

    @property
    def bridge_length(self) -> float:
        """Total bridge length (of the track on it) [m]."""
        if self.bridge["kind"] == "frame3d":
            from railvbi.scenario.bridges import frame_length

            return frame_length(self.bridge)
        if self.is_3d:
            from railvbi.scenario.imported_bridges import imported_length

            return imported_length(self.bridge)
        return float(sum(self.bridge["spans"]))

    @property
    def is_3d(self) -> bool:
        """Whether the bridge is a 3D one (a frame, matrices, modes or an OpenSees model)."""
        return self.bridge["kind"] in BRIDGE_KINDS_3D

    @property
    def monitor_components(self) -> tuple[str, ...]:
        """Deck displacement components recorded at the monitors: z, and y on 3D bridges."""
        return ("z", "y") if self.is_3d else ("z",)

    @property
    def deck_points(self) -> tuple[Monitor, ...]:
        """The points of the deck-wide envelope (labels ``deck:<x>``): on each span (a 3D bridge
        without spans: over its length) every L / n, n = max(DECK_POINTS_PER_SPAN,
        ceil(L / DECK_POINT_SPACING)), supports left out, at most MAX_DECK_POINTS in all
        (docs/guide/en1991.md). Between two
        points the peak of the third mode sin(3 pi x / L) is missed by at most
        1 - cos(3 pi / (2 n)) = 0.7%; the points are read through the element shape functions,
        so they do not depend on the mesh (an element per span of 20 gives the modes up to the
        cut-off)."""
        spans = self.bridge.get("spans") if not self.is_3d else None
        spans = list(spans) if spans else [self.bridge_length]
        out: list[Monitor] = []
        start = 0.0
        budget = max(1, MAX_DECK_POINTS // len(spans))  # (100 000 spans, a 1e30 m span)
        for L in spans:
            fine = L / DECK_POINT_SPACING - 1e-9
            n = min(budget, max(DECK_POINTS_PER_SPAN, math.ceil(fine) if fine < budget else budget))
            for k in range(1, n):
                x = start + L * k / n
                out.append(Monitor(x, f"deck:{x:.6g}"))
            start += L
        return tuple(out)

    def with_deck(self) -> Scenario:
        """This scenario with the deck points after its monitors (for the envelopes)."""
        import dataclasses

        return dataclasses.replace(self, monitors=self.monitors + self.deck_points)

    def digest(self) -> str:
        """SHA-256 of the canonical JSON of the effective scenario (identifies a run's inputs)."""
        text = json.dumps(self.raw, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    @property
    def external_slots(self) -> tuple[int, ...]:
        """Train indexes of the ``kind = "external"`` vehicles (processes railvbi does not start)."""
        return tuple(k for k, v in enumerate(self.vehicles) if v["kind"] == "external")

    def build_train(self) -> Train:
        """The train: one :class:`TrainVehicle` per (expanded) vehicle entry."""
        return Train(tuple(TrainVehicle(build_vehicle(v), v["position"]) for v in self.vehicles))

    def build_bridge(self):
        """The assembled bridge model."""
        from railvbi.bridge.beam import build_beam

        b = self.bridge
        if b["kind"] == "frame3d":
            from railvbi.bridge.frame3d import FrameInputError
            from railvbi.scenario.bridges import BridgeSpecError, build_frame_bridge

            try:
                return build_frame_bridge(b)
            except FrameInputError as exc:
                raise ScenarioError(self.path, "bridge", str(exc)) from None
            except BridgeSpecError as exc:
                raise ScenarioError(self.path, exc.key, exc.problem) from None
        if self.is_3d:
            from railvbi.scenario.bridges import BridgeSpecError
            from railvbi.scenario.imported_bridges import build_imported_bridge

            try:
                return build_imported_bridge(b)
            except BridgeSpecError as exc:
                raise ScenarioError(self.path, exc.key, exc.problem) from None
        return build_beam(
            b["spans"],
            b["EI"],
            b["mass"],
            b["elements_per_span"],
            b["damping_ratio"],
            damping=beam_damping(b),
            modal_modes=b["modal_modes"],
        )

    def n_steps(self, train: Train | None = None) -> int:
        """Steps to run: ``run.duration`` or until the rearmost contact has left the bridge."""
        dt, v = self.run["dt"], self.run["speed"]
        if self.run["duration"] is not None:
            T = self.run["duration"]
        else:
            train = train or self.build_train()
            T = (self.bridge_length - train.rearmost_x0) / v
        steps = T / dt
        if not steps < MAX_STEPS:
            key = "run.duration" if self.run["duration"] is not None else "run.dt"
            raise ScenarioError(
                self.path, key, f"the run would take {steps:.3g} steps of {dt:g} s (T = {T:.4g} s)"
            )
        return max(1, math.ceil(steps - 1e-9))

    def build_profile(self):
        """The vertical rail irregularity r(x) [m] (approach and bridge alike)."""
        return _build_profile(self.irregularity, self.base_dir, self.path)

    def build_track(self) -> track.TrackIrregularity:
        """All rail irregularities of the track: vertical, and for ``psd`` the requested
        ``components`` (alignment, cross-level), each with its own independent phase set."""
        irr = self.irregularity
        if irr["kind"] != "psd":
            return track.TrackIrregularity(vertical=self.build_profile())
        comps = {c: _spectral(irr, c) for c in irr["components"]}
        return track.TrackIrregularity(
            vertical=comps.get("vertical", track.FlatProfile()),
            alignment=comps.get("alignment", track.FlatProfile()),
            crosslevel=comps.get("crosslevel", track.FlatProfile()),
        )


def build_vehicle(v: dict) -> VehicleModel:
    if v["kind"] == "moving_force":
        return moving_force(v["load"])
    if v["kind"] == "sprung_mass":
        return sprung_mass(v["mass"], v["stiffness"], v["damping"], v["wheel_mass"])
    if v["kind"] == "external":
        return external(v["n_dof"], v["contact_offsets"], v["static_loads"], v["dof_names"])
    if v["kind"] == "car3d":
        model = car3d(Car3dParams(**{k: v[k] for k in Car3dParams.__dataclass_fields__}))
        return with_creep(model, **v["creep"]) if v.get("creep") else model
    return car2d(Car2dParams(**{k: v[k] for k in Car2dParams.__dataclass_fields__}))


def _spectral(irr: dict, component: str):
    """A spectral profile of ``component`` with its own phases from the scenario seed."""
    spectrum = irr["spectrum"]
    if spectrum.startswith("german"):
        level = spectrum.split("-")[1]

        def psd(Omega):
            return track.german_psd(Omega, level=level, component=component)
    else:
        cls = int(spectrum.split("-")[1])

        def psd(Omega):
            return track.fra_psd(Omega, cls)

    return track.SpectralProfile.from_psd(
        psd,
        irr["wavelength_min"],
        irr["wavelength_max"],
        irr["n_bands"],
        track.phase_seed(irr["seed"], component),
    )


def _build_profile(irr: dict, base_dir: Path, file: str):
    kind = irr["kind"]
    if kind == "none":
        return track.FlatProfile()
    if kind == "sine":
        return track.SineProfile(irr["amplitude"], irr["wavelength"], irr["phase"])
    if kind == "file":
        return track.load_profile_csv(base_dir / irr["path"])
    return _spectral(irr, "vertical")
