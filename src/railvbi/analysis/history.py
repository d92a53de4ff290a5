"""The history of a run: its columns, one row per step, and the recorder that fills them."""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

import numpy as np

from railvbi.bridge.solver import dense_block_monitors
from railvbi.errors import RunError
from railvbi.interface.coordinator import Simulation
from railvbi.vehicle.train import Train

WHEEL_COLUMNS = ("P_L", "P_R", "H", "QP_L", "QP_R", "dPP_L", "dPP_R", "Q_L", "Q_R")


def history_columns(train: Train, monitors, components=("z",)) -> list[str]:
    """Column names of histories.csv for ``train`` and ``monitors`` (scenario order).

    Per monitor: ``bridge.u<c>@X`` and ``bridge.a<c>@X`` for each component c (z; and y on 3D
    bridges). Per car3d wheelset i (1 = front): ``vehicle<k>.wheelset<i>.`` + P_L, P_R (wheel
    loads), H (lateral force), QP_L, QP_R (derailment coefficients), dPP_L, dPP_R (unloading),
    Q_L, Q_R (lateral force per wheel).
    """
    cols = ["t"]
    for m in monitors:
        for c in components:
            cols += [f"bridge.u{c}@{m.label}", f"bridge.a{c}@{m.label}"]
    for k, v in enumerate(train.vehicles):
        for dof in v.model.dof_names:
            cols += [f"vehicle{k}.{dof}.u", f"vehicle{k}.{dof}.a"]
        cols += [f"vehicle{k}.contact{j}.force" for j in range(v.model.n_contacts)]
        if v.model.kind == "car3d":
            for i in range(1, 5):
                cols += [f"vehicle{k}.wheelset{i}.{name}" for name in WHEEL_COLUMNS]
    return cols


def history_row(sim: Simulation, step: int) -> np.ndarray:
    """One row of histories for the current state of ``sim`` (order of ``history_columns``)."""
    uz, az = sim.bridge.monitors()
    per_vehicle = [
        None if v is None else (v.u, v.state.a, sim.lam[s])
        for v, s in zip(sim.vehicles, sim.slices, strict=True)
    ]
    return assemble_row(
        step * sim.params.dt, uz, az, sim.train, per_vehicle, len(sim.bridge.model.monitor_components)
    )


def assemble_row(
    t: float, uz, az, train: Train, per_vehicle, n_comp: int = 1, out: np.ndarray | None = None
) -> np.ndarray:
    """A histories row from the bridge monitors and, per vehicle, (u, a, contact forces) or None
    for a moving force (whose contact forces are its loads).

    ``uz``, ``az``: the monitor displacements and accelerations as the bridge gives them, one
    block of all monitors per component (``n_comp`` blocks: z, then y on 3D bridges).
    ``out``: the row to write into (e.g. a row of the histories array), else a new one. The
    values are copied into their columns (no arithmetic), so either way the same bits.
    """
    uz, az = np.asarray(uz, dtype=float), np.asarray(az, dtype=float)
    m = uz.size
    if out is None:
        width = 1 + 2 * m
        for tv, pv in zip(train.vehicles, per_vehicle, strict=True):
            if pv is None:
                width += len(tv.model.loads)
            else:
                width += 2 * len(pv[0]) + len(pv[2])
                if tv.model.kind == "car3d":
                    width += 4 * len(WHEEL_COLUMNS)
        out = np.empty(width)
    out[0] = t
    p = 1 + 2 * m
    block = out[1:p].reshape(m // n_comp if n_comp else 0, n_comp, 2)  # per monitor, component, (u, a)
    block[:, :, 0] = uz.reshape(n_comp, -1).T
    block[:, :, 1] = az.reshape(n_comp, -1).T
    for tv, pv in zip(train.vehicles, per_vehicle, strict=True):
        if pv is None:
            loads = tv.model.loads
            out[p : p + len(loads)] = loads
            p += len(loads)
        else:
            u, a, lam = pv
            n = len(u)
            out[p : p + 2 * n : 2] = u
            out[p + 1 : p + 2 * n : 2] = a
            p += 2 * n
            out[p : p + len(lam)] = lam
            p += len(lam)
            if tv.model.kind == "car3d":  # filled in after the run: fill_wheel_columns
                out[p : p + 4 * len(WHEEL_COLUMNS)] = 0.0
                p += 4 * len(WHEEL_COLUMNS)
    if p != out.size:
        raise ValueError(f"a histories row of {out.size} values for {p} columns")
    return out


class HistoryRecorder:
    """Writes the history rows of an in-process run into ``data`` (n_steps + 1, columns), the same
    numbers in the same places as :func:`assemble_row` (which the distributed interface and the
    replay use), bit for bit.

    Rows are written in blocks of steps: :meth:`record` keeps what a row is made of (the bridge
    state at the monitors' DOFs, every vehicle group's stacked state, the contact forces) in
    preallocated buffers, a few array copies per step, and :meth:`flush` evaluates the monitors and
    writes the rows of every step kept, for all of them at once. A row of ``data`` is therefore
    only there after :meth:`flush`: call it before reading rows (the state guard, a checkpoint, the
    end of the run); :meth:`record` flushes by itself when its buffers are full (``block`` steps)
    or when a step is not the one after the last kept. The moving forces' constant loads are
    written once, at construction."""

    BLOCK = 64  # steps kept before a flush (the state guard checks blocks of the same size)

    def __init__(self, sim: Simulation, data: np.ndarray, block: int = BLOCK):
        self.sim, self.data = sim, data
        n_comp = len(sim.bridge.model.monitor_components)
        self.n_comp = n_comp
        n_mon = len(sim.bridge.monitor_rows[0][0]) if sim.bridge.monitor_rows else 0
        p = 1 + 2 * n_mon * n_comp
        first: list[int] = []  # first history column of each vehicle
        for tv in sim.train.vehicles:
            first.append(p)
            m = tv.model
            if not m.is_constrained:
                data[:, p : p + m.n_contacts] = m.loads
                p += m.n_contacts
            else:
                p += 2 * m.n_dof + m.n_contacts + (4 * len(WHEEL_COLUMNS) if m.kind == "car3d" else 0)
                if m.kind == "car3d":
                    data[:, p - 4 * len(WHEEL_COLUMNS) : p] = 0.0
        if p != data.shape[1]:  # pragma: no cover - history_columns and this layout disagree
            raise AssertionError("history layout")
        # monitors: uz, az come as n_comp blocks of all monitors; column of (monitor i, comp c)
        order = np.arange(n_mon * n_comp).reshape(n_comp, n_mon).T.ravel()  # row position -> uz index
        self.mon_u = np.empty(n_mon * n_comp, dtype=int)
        self.mon_u[order] = 1 + 2 * np.arange(n_mon * n_comp)
        self.mon_a = self.mon_u + 1
        self.blocks = []  # groups of consecutive vehicles: strided views of the rows
        self.groups = []  # other groups: indexed writes
        lam_cols: list[int] = []
        lam_src: list[int] = []
        for j, (group, ks, c) in enumerate(sim.groups):
            n, nc = group.n_dof, group.model.n_contacts
            if np.array_equal(ks, np.arange(ks[0], ks[0] + ks.size)) and np.array_equal(
                c, np.arange(c[0], c[0] + c.size)
            ):
                stride = (first[ks[1]] - first[ks[0]]) if ks.size > 1 else 2 * n + nc
                self.blocks.append((j, group, first[ks[0]], stride, n, nc, int(c[0])))
                continue
            base = np.array([first[k] for k in ks])[:, None]
            self.groups.append((j, group, base + 2 * np.arange(n), base + 2 * np.arange(n) + 1))
            for k in ks:
                s = sim.slices[k]
                start = first[k] + 2 * tv_dof(sim, k)
                lam_cols += range(start, start + s.stop - s.start)
                lam_src += range(s.start, s.stop)
        self.lam_cols, self.lam_src = np.array(lam_cols, dtype=int), np.array(lam_src, dtype=int)
        # the buffers of the steps kept (rows first .. first + count - 1)
        self.block = max(int(block), 1)
        self.first, self.count = 0, 0
        self.monitor_block = MonitorBlock(sim.bridge, self.block, self.mon_u, self.mon_a)
        self._lam = np.empty((self.block, sim.n_c))
        self._S = [np.empty((self.block, *group.S.shape)) for group, _, _ in sim.groups]

    def record(self, step: int) -> None:
        """Keep row ``step`` from the current state of the simulation (written by :meth:`flush`)."""
        if self.count and (self.count == self.block or step != self.first + self.count):
            self.flush()
        if not self.count:
            self.first = step
        i = self.count
        self.monitor_block.keep(i)
        self._lam[i] = self.sim.lam
        for buf, (group, _, _) in zip(self._S, self.sim.groups, strict=True):
            buf[i] = group.S
        self.count = i + 1

    def flush(self) -> None:
        """Write the rows of the steps kept since the last flush into ``data``."""
        k = self.count
        if not k:
            return
        r0 = self.first
        rows = self.data[r0 : r0 + k]
        rows[:, 0] = np.arange(r0, r0 + k) * self.sim.params.dt  # step * dt, as history_row
        self.monitor_block.write(k, rows)
        lam = self._lam[:k]
        for j, group, start, stride, n, nc, c0 in self.blocks:
            N, S = group.count, self._S[j][:k]  # S: (k, N, 3 n)
            block = rows[:, start : start + N * stride].view()
            block.shape = (k, N, stride)  # a view (raises rather than copy)
            block[:, :, 0 : 2 * n : 2] = group.u_static + S[:, :, :n]  # VehicleGroup.u
            block[:, :, 1 : 2 * n : 2] = S[:, :, 2 * n :]  # VehicleGroup.a
            block[:, :, 2 * n : 2 * n + nc] = lam[:, c0 : c0 + N * nc].reshape(k, N, nc)
        for j, group, cu, ca in self.groups:
            n, S = group.n_dof, self._S[j][:k]
            rows[:, cu] = group.u_static + S[:, :, :n]
            rows[:, ca] = S[:, :, 2 * n :]
        if self.lam_cols.size:
            rows[:, self.lam_cols] = lam[:, self.lam_src]
        self.count = 0


class MonitorBlock:
    """The bridge's monitor output (``BridgeSolver.monitors``) for a block of steps, bit for bit:
    :meth:`keep` copies, per step, what the monitors read of the bridge state (displacements and
    accelerations: all of it where the monitors read most DOFs, else the DOFs they read),
    :meth:`write` multiplies the monitor matrix (``BridgeSolver.monitor_matrix``, CSR) with the
    whole block at once and writes the history columns of the monitors.

    ``BridgeSolver.monitors`` is the same sparse product with one step's state: scipy's CSR
    kernels add each row's products in the row's order for one vector and for each column of a
    matrix alike (``railvbi.bridge.solver.monitor_matrix``), so the numbers are the same. That is
    probed at construction on random values with zeros of both signs among them (any other order
    of the additions, or of a zero's sign, gives other bits); where it does not hold, and for a
    bridge whose ``monitors`` is not ``BridgeSolver``'s, each step is asked on its own.

    Modal models (``BridgeSolver.monitor_groups``: rows dense over the modes) keep u and a whole
    and multiply the block, per monitor group, with the dense matrix in BLAS products
    (``railvbi.bridge.solver.dense_block_monitors``), which ``BridgeSolver.monitors`` makes with
    two rows per step, or with the group's CSR rows where the bridge found the dense blocks
    inexact: probed at construction for every block length 1 .. ``block``
    (:func:`dense_block_is_exact`), else step by step."""

    def __init__(self, bridge, block: int, mon_u: np.ndarray, mon_a: np.ndarray):
        import scipy.sparse as sp

        from railvbi.bridge.solver import BridgeSolver

        self.bridge, self.mon_u, self.mon_a = bridge, mon_u, mon_a
        self.own = type(bridge).monitors is not BridgeSolver.monitors
        rows = list(bridge.monitor_rows)
        n = bridge.model.n_dof
        self.n = n
        self.width = sum(len(d) for d, _ in rows)  # monitors x components
        self.whole = False
        self.n_u = 0
        self.gather = np.zeros(0, dtype=int)
        self.matrix = None
        self.dense: list[tuple[np.ndarray | None, Any, np.ndarray, np.ndarray]] | None = None
        if self.own or not self.width:
            self.buf = np.empty((block, 2 * self.width))
            return
        groups = getattr(bridge, "monitor_groups", None)
        if groups is not None:  # modal: rows dense over the modes, a product per group and block
            self.whole, self.n_u = True, n
            if dense_block_is_exact(bridge, groups, block):
                self.dense = [(D, M_g, mon_u[pos], mon_a[pos]) for D, pos, M_g in groups]
                self.buf = np.empty((block, 2 * n))
            else:  # pragma: no cover - BLAS adds in another order for other row counts
                self.buf = np.empty((block, 2 * self.width))
            return
        M = bridge.monitor_matrix
        dofs = np.unique(M.indices)
        self.whole = 2 * dofs.size >= n  # most DOFs: copy u and a whole (two contiguous copies)
        if self.whole:
            self.n_u = n
            G = M
        else:
            self.n_u = dofs.size
            self.gather = np.concatenate([dofs, 2 * n + dofs]).astype(int)  # u then a, in s
            pos = np.searchsorted(dofs, M.indices).astype(M.indices.dtype)  # in the gather
            G = sp.csr_matrix((M.data, pos, M.indptr), shape=(M.shape[0], dofs.size))
        if block_product_is_exact(M, G, dofs, self.whole, block):
            self.matrix = G
            self.buf = np.empty((block, 2 * self.n_u))
        else:  # pragma: no cover - scipy's kernels add in another order: ask step by step
            self.buf = np.empty((block, 2 * self.width))

    @property
    def blocked(self) -> bool:
        """Whether the monitors of a block are one product (sparse or dense), not asked step by
        step."""
        return self.matrix is not None or self.dense is not None

    def keep(self, i: int) -> None:
        """Keep the current state as step ``i`` of the block."""
        if self.own or (self.matrix is None and self.dense is None):  # step by step
            uz, az = self.bridge.monitors()
            w = self.width
            self.buf[i, :w], self.buf[i, w:] = uz, az
        elif self.whole:
            n, s, row = self.n, self.bridge.s, self.buf[i]
            row[:n], row[n:] = s[:n], s[2 * n :]
        elif self.width:
            self.buf[i] = self.bridge.s[self.gather]

    def write(self, k: int, rows: np.ndarray) -> None:
        """Write the monitor columns of ``rows`` (the history rows of the first ``k`` steps kept)."""
        if not self.width:
            return
        B = self.buf[:k]
        if self.dense is not None:
            for D, M_g, cu, ca in self.dense:  # per monitor group (BridgeSolver.monitor_groups)
                if D is not None:
                    rows[:, cu], rows[:, ca] = dense_block_monitors(D, B)
                else:
                    rows[:, cu], rows[:, ca] = block_product(M_g, B, self.n)
            return
        if self.own or self.matrix is None:
            uz, az = B[:, : self.width], B[:, self.width :]
        else:
            uz, az = block_product(self.matrix, B, self.n_u)
        rows[:, self.mon_u] = uz
        rows[:, self.mon_a] = az


def block_product(M, B: np.ndarray, n_u: int) -> tuple[np.ndarray, np.ndarray]:
    """The monitor matrix ``M`` applied to every kept step of ``B`` (k, 2 n_u: displacements,
    then accelerations, on M's columns): (uz, az), each (k, rows of M), in one sparse product."""
    k = B.shape[0]
    X = B.reshape(2 * k, n_u).T  # column 2i: step i's u, 2i + 1: its a
    out = (M @ X).reshape(M.shape[0], k, 2)
    return out[:, :, 0].T, out[:, :, 1].T


def block_product_is_exact(M, G, dofs: np.ndarray, whole: bool, block: int) -> bool:
    """Whether :func:`block_product` with ``G`` (``M`` on the kept DOFs) gives ``M @ x`` step by
    step bit for bit, probed on random states of 1, 2 and ``block`` steps with zeros of both
    signs among them (and among the matrix's values)."""
    rng = np.random.default_rng(12345)
    P, Q = M.copy(), G.copy()
    vals = rng.standard_normal(M.data.size) * (rng.random(M.data.size) < 0.7)
    P.data, Q.data = vals.copy(), vals.copy()
    n = M.shape[1]
    for steps in sorted({1, 2, max(block, 1)}):
        S = rng.standard_normal((steps, 2 * n))
        S[rng.random(S.shape) < 0.3] = 0.0
        S[rng.random(S.shape) < 0.5] *= -1.0  # -0.0 among the zeros
        want = [(P @ s[:n], P @ s[n:]) for s in S]
        B = S if whole else np.concatenate([S[:, dofs], S[:, n + dofs]], axis=1)
        uz, az = block_product(Q, B, n if whole else dofs.size)
        got = np.array([np.concatenate([u, a]) for u, a in zip(uz, az, strict=True)])
        if got.tobytes() != np.array([np.concatenate(w) for w in want]).tobytes():
            return False
    return True


def dense_block_is_exact(bridge, groups, block: int) -> bool:
    """Whether the block products of the monitor groups (``BridgeSolver.monitor_groups``: (D or
    None, positions of its rows, CSR rows); :func:`~railvbi.bridge.solver.dense_block_monitors`
    with D, else :func:`block_product` with the CSR rows) give ``bridge.monitors_of`` (the
    per-step call) step by step bit for bit, for every block of 1 .. ``block`` steps, probed on
    random states with zeros of both signs among them (the kernels BLAS picks depend on the
    number of rows, so each count is probed)."""
    rng = np.random.default_rng(12345)
    n = bridge.model.n_dof
    w = sum(pos.size for _, pos, _ in groups)
    S = rng.standard_normal((max(block, 1), 3 * n))
    S[rng.random(S.shape) < 0.3] = 0.0
    S[rng.random(S.shape) < 0.5] *= -1.0  # -0.0 among the zeros
    want = np.array([np.concatenate(bridge.monitors_of(s)) for s in S])
    B = np.ascontiguousarray(np.concatenate([S[:, :n], S[:, 2 * n :]], axis=1))
    for k in range(1, S.shape[0] + 1):
        got = np.empty((k, 2 * w))
        for D, pos, M_g in groups:
            block_k = dense_block_monitors(D, B[:k]) if D is not None else block_product(M_g, B[:k], n)
            got[:, pos], got[:, w + pos] = block_k
        if got.tobytes() != want[:k].tobytes():
            return False
    return True


def tv_dof(sim: Simulation, k: int) -> int:
    """DOFs of vehicle k of the simulation's train."""
    return sim.train.vehicles[k].model.n_dof


def fill_wheel_columns(columns, data: np.ndarray, train: Train) -> np.ndarray:
    """Compute the car3d wheel indicator columns (WHEEL_COLUMNS) of ``data`` from its contact
    force columns, for all rows at once (in place; returns ``data``)."""
    from railvbi.vehicle.car3d import Car3dModel, wheel_indicators

    index = {c: i for i, c in enumerate(columns)}
    for k, tv in enumerate(train.vehicles):
        if tv.model.kind != "car3d":
            continue
        m = tv.model
        lam = data[:, [index[f"vehicle{k}.contact{j}.force"] for j in range(m.n_contacts)]]
        u = None
        if getattr(m, "creep", None) is not None:  # Q per wheel needs the lateral offsets
            u = data[:, [index[f"vehicle{k}.{dof}.u"] for dof in m.dof_names]]
        w = wheel_indicators(lam, cast(Car3dModel, m), m.static_contact_forces, u)
        values = (
            w.P_left,
            w.P_right,
            w.H,
            w.Q_over_P_left,
            w.Q_over_P_right,
            w.unloading_left,
            w.unloading_right,
            w.Q_left,
            w.Q_right,
        )
        for i in range(4):
            for name, v in zip(WHEEL_COLUMNS, values, strict=True):
                data[:, index[f"vehicle{k}.wheelset{i + 1}.{name}"]] = v[:, i]
    return data


WHEEL_CREEP_COLUMNS = ("N", "Tx", "Ty", "Fflange", "xi_x", "xi_y", "state")


def add_wheel_creep_columns(columns, data: np.ndarray, train: Train, creep, TX: np.ndarray):
    """With saturating creep (docs/formulation.md §14.5), per wheel the columns
    ``vehicle<k>.wheelset<i>.<L|R>.<q>``, q in N (normal load [N], the wheel's vertical contact
    force, 0 when lifted), Tx, Ty (longitudinal and lateral creep force on the wheel [N]), xi_x,
    xi_y (creepages [-]), Fflange (the lateral flange force on the wheel's flange [N], >= 0; 0
    without flange contact), state (2 tread and flange contact, 1 tread, 0 lifted), and with spin
    creep xi_sp (the spin creepage [1/m], docs/formulation.md §14.7), appended
    after the other columns; with flange contact the ``Q_L``/``Q_R`` (and ``QP_L``/``QP_R``)
    columns are rewritten as each wheel's own lateral force (``wheel_lateral_forces``).
    ``creep``: the run's ``CreepInterface`` (None: unchanged); ``TX`` (rows, 2 n_T): the creep
    forces then the creepages of every recorded step (global creep order)."""
    if creep is None:
        return columns, data
    index = {c: i for i, c in enumerate(columns)}
    n_T = creep.n_unknowns
    T, xi = TX[:, :n_T], TX[:, n_T:]
    new_cols, new = [], []
    for k, (tv, t) in enumerate(zip(train.vehicles, creep.slices, strict=True)):
        if t is None:
            continue
        m = cast(Any, tv.model)  # a Car3dModel with saturating creep
        n_w = 2 * len(m.creep.f11)  # the wheels; flange pairs (if any) follow them
        n_sp = n_w // 2 if m.creep.spin else 0  # then the spin pairs (spin creep)
        has_flange = m.creep.flange_clearance is not None and len(m.creep_wheel_contact) > n_w + n_sp
        for w, j in enumerate(m.creep_wheel_contact[:n_w]):
            i, side = w // 2 + 1, "LR"[w % 2]
            name = f"vehicle{k}.wheelset{i}.{side}"
            N = np.maximum(data[:, index[f"vehicle{k}.contact{j}.force"]], 0.0)
            c = t.start + 2 * w
            F = T[:, t.start + 2 * n_w + w] if has_flange else np.zeros(N.size)
            state = (N > 0.0).astype(float) + ((N > 0.0) & (F > 0.0))
            new_cols += [f"{name}.{q}" for q in WHEEL_CREEP_COLUMNS]
            new += [N, T[:, c], T[:, c + 1], F, xi[:, c], xi[:, c + 1], state]
            if n_sp:  # the wheel's spin creepage [1/m], component w % 2 of spin pair w // 2
                n_fl = len(m.creep_wheel_contact) - n_w - n_sp
                new_cols.append(f"{name}.xi_sp")
                new.append(xi[:, t.start + 2 * (n_w + n_fl + w // 2) + w % 2])
            if has_flange:
                Y = wheel_lateral_force(m, side, N, T[:, c + 1], F, data, index, k, i)
                data[:, index[f"vehicle{k}.wheelset{i}.Q_{side}"]] = Y
                P_bar = m.static_contact_forces[j]
                data[:, index[f"vehicle{k}.wheelset{i}.QP_{side}"]] = np.abs(Y) / np.maximum(
                    N, 0.01 * P_bar
                )
    return list(columns) + new_cols, np.column_stack([data, *new])


def add_linear_creep_columns(columns, data: np.ndarray, train: Train, sc):
    """With the linear creep law (``[contact] saturation = "none"``, docs/formulation.md §14.1) the
    per-wheel columns of ``add_wheel_creep_columns`` (``vehicle<k>.wheelset<i>.<L|R>.<q>``, q in
    ``WHEEL_CREEP_COLUMNS``), appended after the other columns. There the creep forces are part of
    the vehicle's own matrices, so they are computed here from the recorded state: per wheelset
    e = y + r0 phi - y_rail, the creepages at the end of each step

        xi_y = e_dot / V - psi + psi_r        xi_x = -+ (b0 psi_dot / V + gamma e / r0)   (left, right)

    and the forces T = -f xi with the law's constant f11, f22 (the linear law's forces: also on a
    lifted wheel). The velocities come from the recorded displacements and accelerations by
    Newmark's relations of the integrator (beta, gamma of ``sc.integrator_params``),
    v_n = (u_{n+1} - u_n)/dt - dt ((1/2 - beta) a_n + beta a_{n+1}) and, for the last row,
    v_N = v_{N-1} + dt ((1 - gamma) a_{N-1} + gamma a_N); psi_r is the rail's heading under the
    wheelset (``vehicle_rail_heading``, row r + 1 for the history row r at t = r dt). N is the
    wheel's vertical contact force floored at 0, Fflange 0, state 1 in contact, 0 lifted. The same
    function on the same recorded rows in process, over Zenoh and in ``replay --export``: the
    same bytes. Unchanged without a car3d with the linear creep law."""
    linear = [
        k
        for k, tv in enumerate(train.vehicles)
        if getattr(tv.model, "creep", None) is not None
        and not getattr(tv.model, "interface_creep", False)
    ]
    if not linear:
        return columns, data
    from railvbi.track.irregularity import vehicle_rail_heading

    params = sc.integrator_params
    dt, beta, gamma_n = params.dt, params.beta, params.gamma
    speed = sc.run["speed"]
    track = sc.build_track()
    n_steps = sc.n_steps(train)
    index = {c: i for i, c in enumerate(columns)}
    rows = data.shape[0]

    def velocity(u: np.ndarray, a: np.ndarray) -> np.ndarray:
        v = np.empty_like(u)
        v[:-1] = (u[1:] - u[:-1]) / dt - dt * ((0.5 - beta) * a[:-1] + beta * a[1:])
        if rows > 1:
            v[-1] = v[-2] + dt * ((1 - gamma_n) * a[-2] + gamma_n * a[-1])
        else:
            v[-1] = 0.0
        return v

    new_cols, new = [], []
    for k in linear:
        tv = train.vehicles[k]
        m = cast(Any, tv.model)
        law = m.creep
        V, gam, b0, r0 = law.speed, law.conicity, m.b0, m.r0
        heading = vehicle_rail_heading(track, tv, speed, dt, n_steps)[1 : rows + 1]
        kinds = np.array(m.contact_kinds)
        left, right = np.flatnonzero(kinds == "left"), np.flatnonzero(kinds == "right")

        def col(name: str, q: str, k=k) -> np.ndarray:
            return data[:, index[f"vehicle{k}.{name}.{q}"]]

        for i in range(len(law.f11)):
            w = f"wheelset{i + 1}"
            e = col(f"{w}.y", "u") + r0 * col(f"{w}.roll", "u") - col(f"rail{i + 1}.y", "u")
            e_a = col(f"{w}.y", "a") + r0 * col(f"{w}.roll", "a") - col(f"rail{i + 1}.y", "a")
            psi, psi_a = col(f"{w}.yaw", "u"), col(f"{w}.yaw", "a")
            e_dot, psi_dot = velocity(e, e_a), velocity(psi, psi_a)
            xi_y = e_dot / V - psi + heading[:, i]
            spin_x = b0 * psi_dot / V + gam * e / r0
            for side, sign, j in (("L", -1.0, left[i]), ("R", 1.0, right[i])):
                xi_x = sign * spin_x
                N = np.maximum(data[:, index[f"vehicle{k}.contact{j}.force"]], 0.0)
                new_cols += [f"vehicle{k}.{w}.{side}.{q}" for q in WHEEL_CREEP_COLUMNS]
                new += [
                    N,
                    -law.f11[i] * xi_x,
                    -law.f22[i] * xi_y,
                    np.zeros(rows),
                    xi_x,
                    xi_y,
                    (N > 0.0).astype(float),
                ]
    return list(columns) + new_cols, np.column_stack([data, *new])


def wheel_lateral_force(m, side: str, N, Ty, F, data, index, k: int, i: int) -> np.ndarray:
    """Y of one wheel [N] (+y), with saturating creep and flange contact: its lateral creep force,
    its flange force (-F left, +F right) and the lateral component of its tread's normal force,
    tilted inward by the cone angle tan d0 = gamma and by the wheelset's roll gamma e / b0 on the
    cone (left -N (gamma + gamma e / b0), right +N (gamma - gamma e / b0)); so the static -+ N tan d0
    is in Y (EN 14363's Y). The dynamics keep, for the normal forces' lateral components, the
    gravitational stiffness W gamma / b0 at the static axle load W (docs/formulation.md §14.6)."""
    law = m.creep
    gamma, b0 = law.conicity, m.b0
    e = (
        data[:, index[f"vehicle{k}.wheelset{i}.y.u"]]
        + m.r0 * data[:, index[f"vehicle{k}.wheelset{i}.roll.u"]]
        - data[:, index[f"vehicle{k}.rail{i}.y.u"]]
    )
    if side == "L":
        return Ty - F - N * (gamma + gamma * e / b0)
    return Ty + F + N * (gamma - gamma * e / b0)


CONTACT_COLUMNS = ("state", "delta")


def add_contact_columns(columns, data: np.ndarray, train: Train, contact: dict):
    """With compliant vertical contact (``[contact] vertical`` not rigid), the columns
    ``vehicle<k>.contact<j>.state`` (1 in contact, 0 lifted or, bilateral, in tension) and
    ``vehicle<k>.contact<j>.delta`` (total compression of the contact [m]: Hertz plus the track
    layer; 0 while lifted; ``ContactLaw.compression``) of every vertical contact, computed from
    the contact forces after the run and appended after the other columns. Returns (columns,
    data); unchanged for rigid contact."""
    from railvbi.interface.contact import RIGID, build_contact_law

    if contact.get("vertical", "rigid") == "rigid" or not train.n_constraints:
        return columns, data
    static = np.concatenate(
        [tv.model.static_contact_forces for tv in train.vehicles if tv.model.is_constrained]
    )
    # the compression from the forces needs no dashpot (its static deflection c_t lam, §13.5)
    law = build_contact_law({**contact, "track_damping": 0.0}, train, static)
    if law is None:  # pragma: no cover - rigid returned above
        return columns, data
    index = {c: i for i, c in enumerate(columns)}
    lam = data[:, [index[f"{label}.force"] for label in law.labels]]
    delta = law.compression(lam)
    new_cols, new = [], []
    for j, label in enumerate(law.labels):
        if law.mode[j] == RIGID:
            continue
        new_cols += [f"{label}.state", f"{label}.delta"]
        new += [(lam[:, j] > 0.0).astype(float), delta[:, j]]
    return list(columns) + new_cols, np.column_stack([data, *new])


def allocate_history(rows: int, columns: int) -> np.ndarray:
    """The histories array, or RunError if the machine cannot hold it."""
    try:
        return np.empty((rows, columns))
    except (MemoryError, ValueError) as exc:
        raise RunError(
            f"cannot allocate the histories ({rows} rows x {columns} columns, "
            f"{8.0 * rows * columns / 1e9:.3g} GB): {type(exc).__name__}"
        ) from None


def read_histories(path) -> tuple[list[str], np.ndarray]:
    """Read a histories.csv back: (columns, data)."""
    path = Path(path)
    with path.open() as fh:
        header = fh.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return header, data
