"""The work guard: steps, memory and wall time of a run estimated from the scenario alone (nothing
is built), and what a run may ask for without ``--force``."""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from railvbi.errors import InputError
from railvbi.scenario.model import Scenario


class WorkRefused(InputError):
    """The run would not fit (memory or time); the message carries the estimate. Exit 2."""


@dataclass(frozen=True)
class Limits:
    """What a run may ask for without ``--force``.

    memory_fraction : of the memory available now (MemAvailable, or the cgroup limit if lower)
    max_seconds : longest estimated wall time accepted [s]
    warn_seconds : estimated wall time above which a run is announced as long [s]
    """

    memory_fraction: float = 0.8
    max_seconds: float = 2 * 3600.0
    warn_seconds: float = 300.0


DEFAULT_LIMITS = Limits()


# Cost model of one run, fitted to runs of the examples on a 2-core x86-64 machine with OpenBLAS
# and set on the high side (benchmarks/bench_checks.py prints estimate / measured: time 1.2-1.9
# and memory 1.1-1.9 on an idle machine; a loaded machine runs slower). Per step: a fixed cost, a
# cost per vehicle, the bridge's banded back-substitutions (two per step) and the interface
# system; set-up: the interpreter and imports, the irregularity table (one spectral sum per
# contact and component) and the bridge flexibility (one solve per track DOF).
STEP_BASE_S = 6e-4


STEP_VEHICLE_S = 1.2e-4


FLOP_S = 3e-9  # [s] per multiply-add in banded solves


SETUP_BASE_S = 1.5


PSD_TERM_S = 6e-9  # [s] per band, grid point and contact


PROCESS_BYTES = 150e6  # interpreter, numpy, scipy and the small models


@dataclass(frozen=True)
class WorkEstimate:
    """The size of a run, estimated from its scenario before anything is built.

    steps : time steps (a float: it can be astronomically large, or inf)
    columns : history columns
    contacts : constrained contacts of the train
    bridge_dofs : free DOFs of the bridge model as built (the full FE model before any modal
        reduction), track_dofs : the DOFs contacts can load (the flexibility G is track x track)
    memory_bytes : peak memory of the process [B]
    seconds : wall time, set-up and time loop [s]
    output_bytes : size of histories.csv [B]
    """

    steps: float
    columns: int
    contacts: int
    bridge_dofs: int
    track_dofs: int
    memory_bytes: float
    seconds: float
    output_bytes: float

    def describe(self) -> str:
        """One line: steps, bridge size, memory and time."""
        if not math.isfinite(self.steps):
            return "the duration is not a finite number of time steps (run.dt is too small)"
        return (
            f"{_count(self.steps)} steps x {self.columns} columns, bridge {_count(self.bridge_dofs)} "
            f"DOFs: about {_bytes(self.memory_bytes)} of memory and {_duration(self.seconds)}"
        )


def _count(n: float) -> str:
    if not math.isfinite(n):
        return "infinitely many"
    return f"{n:.3g}" if n >= 1e6 else f"{int(n)}"


def _bytes(b: float) -> str:
    if not math.isfinite(b):
        return "unbounded"
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if b >= size:
            return f"{b / size:.3g} {unit}"
    return f"{b / 1e3:.3g} kB"


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "forever"
    if s >= 86400 * 365:
        return f"{s / (86400 * 365):.3g} years"
    if s >= 86400:
        return f"{s / 86400:.3g} days"
    if s >= 3600:
        return f"{s / 3600:.3g} h"
    if s >= 60:
        return f"{s / 60:.3g} min"
    return f"{s:.2g} s"


def run_seconds(sc: Scenario, rearmost_x0: float) -> float:
    """Simulated duration [s]: ``run.duration`` or until the rearmost contact has left the bridge
    (as :meth:`Scenario.n_steps`, in floating point so that nothing overflows)."""
    if sc.run["duration"] is not None:
        return float(sc.run["duration"])
    return (sc.bridge_length - rearmost_x0) / sc.run["speed"]


def bridge_size(sc: Scenario) -> tuple[int, int, int]:
    """(free DOFs, track DOFs, half-bandwidth) of the bridge model as it will be built, estimated
    from the scenario's bridge table without building it (upper estimates)."""
    b = sc.bridge
    if b["kind"] in ("matrices", "modes", "opensees"):
        return _imported_size(b)
    if b["kind"] != "frame3d":
        n_el = len(b["spans"]) * b["elements_per_span"]
        n = 2 * (n_el + 1) - (len(b["spans"]) + 1)
        return n, n, 3
    gen = b["generator"]
    if gen == "box_girder":
        nodes = len(b["spans"]) * b["elements_per_span"] + 1
        n, track, band = 6 * nodes, 6 * nodes, 12
    elif gen == "arch":
        tied = b["arch_kind"] == "tied"
        n_p = int(b.get("n_panels", 30 if tied else 16))
        per = 4 if tied else 6
        deck = per * n_p + 1
        nodes = deck + 2 * (per * n_p + 1) + 2 * (n_p + 1)
        if not tied:  # columns in elements of at most 5 m
            nodes += 2 * (n_p - 1) * math.ceil((float(b["rise"]) + 3.5) / 5.0)
        n, track, band = 6 * nodes, 6 * deck, 150
    else:
        n, track, band = 6 * len(b["nodes"]), 6 * len(b["track"]), 150
    return n, track, min(band, n)


def _imported_size(b: dict) -> tuple[int, int, int]:
    """(DOFs, track DOFs, half-bandwidth) of an imported bridge: the matrices' size (their header
    is read when the scenario is), the number of modes, or the OpenSees model's nodes (6 DOFs
    each; equations of method "matrices")."""
    track = 6 * len(b["track"])
    if b["kind"] == "modes":
        n = int(b["_frequencies"].size)
        return n, n, n
    if b["kind"] == "matrices":
        n = int(b["_dof_map"].max()) + 1
        return n, min(track, n), min(n, 300)
    data = b["_opensees"]
    n = int(data["n"]) if "n" in data else 6 * len(data["nodes"])
    return n, min(track, n), min(n, 300)


def _memory_available() -> float:
    """Memory this process may still use [B]: MemAvailable, or the cgroup limit if lower."""
    avail = math.inf
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                avail = float(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if limit.isdigit():
            avail = min(avail, float(limit))
    except OSError:
        pass
    if not math.isfinite(avail):
        try:
            avail = float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES"))
        except (ValueError, OSError):
            avail = 8e9
    return avail


def estimate_work(sc: Scenario) -> WorkEstimate:
    """Steps, memory and wall time of running ``sc`` (see :class:`WorkEstimate`)."""
    from dataclasses import fields

    from railvbi.vehicle.car3d import WheelIndicators  # one history column per field and wheelset

    train = sc.build_train()
    steps = run_seconds(sc, train.rearmost_x0) / sc.run["dt"]
    steps = max(1.0, math.ceil(steps - 1e-9)) if math.isfinite(steps) and steps < 1e18 else math.inf
    n_comp = len(sc.monitor_components)
    columns = 1 + 2 * n_comp * len(sc.monitors)
    for v in train.vehicles:
        m = v.model
        columns += 2 * m.n_dof + (m.n_contacts if m.is_constrained else len(m.loads))
        columns += 4 * len(fields(WheelIndicators)) if m.kind == "car3d" else 0
    n_c = train.n_constraints
    n_veh = sum(1 for v in train.vehicles if v.model.is_constrained)
    n_dof, n_t, band = bridge_size(sc)
    modal = sc.bridge.get("modal_modes", 0) or 0
    n_g = min(int(modal), n_dof) if modal else n_t  # the flexibility G is n_g x n_g
    irr = sc.irregularity
    n_bands = irr.get("n_bands", 0) if irr["kind"] == "psd" else 0
    rows = steps + 1
    memory = (
        PROCESS_BYTES
        + 8.0 * rows * columns  # histories
        + 8.0 * 2 * (rows + 1) * n_c  # rail under the contacts
        + 8.0 * 3 * n_bands * (rows / 256 + 256)  # spectral sums, one contact at a time
        + 8.0 * (2 * n_dof * n_t + n_g * n_g)  # unit loads, their solve and G
        + 8.0 * n_dof * (band + 1 + 60)  # banded factor and sparse matrices
    )
    step_s = STEP_BASE_S + STEP_VEHICLE_S * n_veh + FLOP_S * (4 * n_dof * band + 2 * n_c * n_c)
    setup_s = SETUP_BASE_S + PSD_TERM_S * n_bands * rows * n_c + FLOP_S * 2 * n_dof * band * n_t
    return WorkEstimate(
        steps=steps,
        columns=columns,
        contacts=n_c,
        bridge_dofs=n_dof,
        track_dofs=n_t,
        memory_bytes=memory,
        seconds=setup_s + steps * step_s,
        output_bytes=24.0 * rows * columns,
    )


def check_work(
    sc: Scenario, est: WorkEstimate, limits: Limits = DEFAULT_LIMITS, out_dir=None
) -> list[str]:
    """Why ``est`` does not fit (empty if it does): memory, time and the output's disk space."""
    problems = []
    avail = _memory_available()
    if est.memory_bytes > limits.memory_fraction * avail:
        problems.append(f"it needs more memory than is available ({_bytes(avail)})")
    if est.seconds > limits.max_seconds:
        problems.append(f"it would run longer than {_duration(limits.max_seconds)}")
    if out_dir is not None:
        probe = Path(out_dir)
        while not probe.exists() and probe != probe.parent:
            probe = probe.parent
        try:
            free = float(shutil.disk_usage(probe).free)
        except OSError:
            free = math.inf
        if est.output_bytes > free:
            problems.append(
                f"histories.csv ({_bytes(est.output_bytes)}) would not fit on the disk "
                f"({_bytes(free)} free)"
            )
    return problems
