"""The bridge subsystem solver: what the interaction solver needs from the bridge, and nothing more.

Lifecycle (one name per call, the same in one process and across processes):

    initialize()            bridge at rest, measured from its dead-load equilibrium
    predict(step)           free response at t_{n+1} = step dt with lam unknown (docs/formulation.md §4):
                            returns d^B = W^B^T u_free and F^B = W^B^T Khat^-1 W^B
    advance(lam)            back-substitution u = u_free - Khat^-1 W^B lam, Newmark update
    monitors()              displacement and acceleration at the monitor positions

Contacts move: their positions at step n are ``x0 + speed * n * dt``. The bridge receives -lam.
Moving constant forces (vehicles without DOFs) are external loads -P N(x) on the bridge.
F^B uses the flexibility Khat^-1 restricted to the track DOFs, computed once (docs/formulation.md §4:
"a precomputed flexibility on the track DOFs"); nothing is refactorized in the time loop.
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.sparse as sp

from railvbi.bridge.model import BridgeModel
from railvbi.numerics.integrator import IntegratorParams, LinearIntegrator, State


class BridgeSolver:
    """Bridge participant of the partitioned scheme.

    Parameters
    ----------
    model : the assembled bridge (any ``model.BridgeModel``: beam, frame or their modal reductions)
    params : integrator coefficients (dt [s] and scheme)
    contact_x0 : initial positions [m] of every constrained contact of the train, global order
    speed : train speed [m/s]
    load_x0, load_P : initial positions [m] and magnitudes [N, downward] of moving forces
    monitor_x : monitor positions along the bridge [m]
    contact_kinds, contact_y : per constrained contact "z" (vertical) or "y" (lateral) and its
        lateral offset from the track centre line [m] (default: vertical on the centre line)
    monitor_groups : sizes of consecutive groups of ``monitor_x`` whose monitors are computed apart
        (default: one group), so that a group's numbers do not depend on the others: an
        in-process run's own monitors and the deck points it adds (``build_simulation``), of which
        a distributed bridge has the first group only (used by modal models, whose monitors are
        dense products; :func:`dense_monitor_groups`)

    The model provides ``contact_rows(x, kinds, offsets) -> (dofs, vals)`` (one row of W^B per
    contact, held DOFs as index 0 / value 0), ``monitor_rows(x, component)``,
    ``monitor_components`` and ``track_dofs`` (``model.BridgeModel``).

    The state is defined from construction on (the bridge at rest); ``initialize`` resets it.
    """

    def __init__(
        self,
        model: BridgeModel,
        params: IntegratorParams,
        contact_x0,
        speed: float,
        load_x0=(),
        load_P=(),
        monitor_x=(),
        contact_kinds=None,
        contact_y=None,
        monitor_groups=None,
    ):
        self.model = model
        self.params = params
        self.integrator = LinearIntegrator(model.M, model.C, model.K, params)
        self.contact_x0 = np.asarray(contact_x0, dtype=float)
        self.speed = float(speed)
        self.load_x0 = np.asarray(load_x0, dtype=float)
        self.load_P = np.asarray(load_P, dtype=float)
        n_c = self.contact_x0.size
        self.contact_kinds = tuple(contact_kinds) if contact_kinds is not None else ("z",) * n_c
        self.contact_y = np.zeros(n_c) if contact_y is None else np.asarray(contact_y, float)
        mx = np.asarray(monitor_x, dtype=float)
        self._mon = [model.monitor_rows(mx, c) for c in model.monitor_components]
        self._mon_matrix = monitor_matrix(self._mon, model.n_dof)
        self._mon_groups = monitor_group_products(self._mon, model.n_dof, monitor_groups)
        # Khat^-1 on the track DOFs (the DOFs contacts can load), once per run.
        track = np.asarray(model.track_dofs)
        self._tpos = -np.ones(model.n_dof, dtype=int)
        self._tpos[track] = np.arange(track.size)
        E = np.zeros((model.n_dof, track.size))
        E[track, np.arange(track.size)] = 1.0
        self.G = self.integrator.solve(E)[track]
        # modal models give every contact a dense row over all modes (dofs = 0..n-1)
        self._dense_rows = getattr(model, "Phi", None) is not None
        empty = np.zeros((0, 0), dtype=int)
        self.s: np.ndarray = np.zeros(3 * model.n_dof)  # stacked state (u, v, a), 3 n_dof
        self._F_prev: np.ndarray | None = None
        self._F_next: np.ndarray | None = None
        self._pending: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._rows_block = -1
        self.last_step: int | None = None  # the run's last step, once known: rows stop there
        self._rows: tuple[np.ndarray, np.ndarray] = (empty, empty.astype(float))
        self._on: np.ndarray = np.zeros((0, 0), dtype=bool)
        self._loads_block = -1
        self._load_rows: tuple[np.ndarray, np.ndarray] = (empty, empty.astype(float))
        self._flex_cache: tuple[int, np.ndarray] | None = None
        self._tpos_safe: np.ndarray | None = None
        self._gs_cache: tuple[np.ndarray, np.ndarray] | None = None  # (group DOFs, G gathered)
        self._gwin: np.ndarray | None = None  # windows of consecutive columns of G
        self.initialize()

    @property
    def track_positions(self) -> np.ndarray:
        """Position of each bridge DOF among the track DOFs (the rows and columns of G), -1 for
        a DOF no contact can load. Read-only."""
        return self._tpos

    @property
    def monitor_rows(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(dofs, values) rows of the monitors, one pair per monitored component (the model's
        ``monitor_components``; vertical first). Read-only."""
        return self._mon

    @classmethod
    def for_train(
        cls, model, params: IntegratorParams, train, speed: float, monitor_x=(), monitor_groups=None
    ):
        """The bridge solver for every contact and moving load of ``train`` (a Train)."""
        return cls(
            model,
            params,
            train.contact_x0,
            speed,
            train.load_x0,
            train.load_forces,
            monitor_x,
            train.contact_kinds,
            train.contact_y,
            monitor_groups,
        )

    @property
    def n_contacts(self) -> int:
        """Number of constrained contacts (columns of W^B)."""
        return self.contact_x0.size

    def time(self, step: int) -> float:
        """Time of ``step`` [s]."""
        return step * self.params.dt

    def contact_positions(self, step: int) -> np.ndarray:
        """Positions of the constrained contacts at ``step`` [m]."""
        return self.contact_x0 + self.speed * self.time(step)

    def load_vector(self, step: int) -> np.ndarray | None:
        """External load F(t) on the bridge at ``step`` from moving constant forces [N] (None if
        the train has none)."""
        if not self.load_P.size:
            return None
        block = step // self.ROW_BLOCK
        if self._loads_block != block:  # positions are known ahead: rows for a block of steps
            first = block * self.ROW_BLOCK
            steps = np.arange(first, first + self.ROW_BLOCK)
            x = self.load_x0[None, :] + self.speed * (steps[:, None] * self.params.dt)
            n = x.size
            dofs, vals = self.model.contact_rows(x.ravel(), ("z",) * n, np.zeros(n))
            w = -vals * np.tile(self.load_P, self.ROW_BLOCK)[:, None]
            shape = (self.ROW_BLOCK, -1)
            self._load_rows = (dofs.reshape(shape), w.reshape(shape))
            self._loads_block = block
        i = step - block * self.ROW_BLOCK
        dofs, w = self._load_rows[0][i], self._load_rows[1][i]
        return np.bincount(dofs, weights=w, minlength=self.model.n_dof)

    ROW_BLOCK = 256  # steps of contact rows tabulated at once

    def contact_rows(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        """W^B at ``step`` as per-contact (dofs, values), each (n_contacts, 4).

        Positions are known in advance (x0 + v t), so rows are tabulated for blocks of steps.
        """
        block = step // self.ROW_BLOCK
        i = step - block * self.ROW_BLOCK
        if self._rows_block != block or i >= self._rows[0].shape[0]:
            first = block * self.ROW_BLOCK
            stop = first + self.ROW_BLOCK
            if self.last_step is not None:  # no rows for steps after the run (short runs)
                stop = min(stop, max(self.last_step + 1, step + 1))
            steps = np.arange(first, stop)
            x = self.contact_x0[None, :] + self.speed * (steps[:, None] * self.params.dt)
            reps = steps.size
            dofs, vals = self.model.contact_rows(
                x.ravel(), self.contact_kinds * reps, np.tile(self.contact_y, reps)
            )
            shape = (reps, self.n_contacts, dofs.shape[1])
            self._rows = (dofs.reshape(shape), vals.reshape(shape))
            self._on = np.any(self._rows[1] != 0.0, axis=2)  # contacts on the bridge, per step
            self._rows_block = block
        return self._rows[0][i], self._rows[1][i]

    def contacts_on(self, step: int) -> np.ndarray:
        """Indices of the contacts on the bridge (nonzero rows of W^B) at ``step``."""
        self.contact_rows(step)
        return np.flatnonzero(self._on[step - self._rows_block * self.ROW_BLOCK])

    def contact_matrix(self, step: int):
        """W^B at ``step`` as a sparse (n_dof, n_contacts) matrix."""
        dofs, vals = self.contact_rows(step)
        cols = np.repeat(np.arange(self.n_contacts), dofs.shape[1])
        return sp.csc_matrix(
            (vals.ravel(), (dofs.ravel(), cols)), shape=(self.model.n_dof, self.n_contacts)
        )

    def initialize(self) -> None:
        """Set the bridge at rest (displacements from the dead-load equilibrium).

        Notes
        -----
        Must be called once before the first ``predict``.
        """
        self.s = np.zeros(3 * self.model.n_dof)
        self._F_prev = self.load_vector(0)

    def checkpoint_state(self) -> dict[str, np.ndarray]:
        """The bridge's state at a step boundary, as arrays (a checkpoint's part): the stacked
        state s and the moving forces' load of the last step (``F_prev``, when the train has
        any). The tables and caches (contact rows, F^B, gathered G) are rebuilt from the step
        number to the same bits, so restoring this continues the run bit for bit."""
        out = {"s": self.s.copy()}
        if self._F_prev is not None:
            out["F_prev"] = self._F_prev.copy()
        return out

    def restore_state(self, state: dict[str, np.ndarray]) -> None:
        """Set the bridge to a state of :meth:`checkpoint_state` (ValueError: wrong shape or
        parts)."""
        s = np.asarray(state["s"], dtype=float)
        if s.shape != self.s.shape:
            raise ValueError(f"bridge state of shape {s.shape}, expected {self.s.shape}")
        if ("F_prev" in state) != (self._F_prev is not None):
            raise ValueError("bridge state: the moving-force load does not match this train")
        self.s = s.copy()
        if self._F_prev is not None:
            self._F_prev = np.asarray(state["F_prev"], dtype=float).copy()
        self._F_next, self._pending = None, None

    @property
    def state(self) -> State:
        """Displacement, velocity and acceleration [m, rad, per s, per s^2] (views of ``s``)."""
        n = self.model.n_dof
        return State(self.s[:n], self.s[n : 2 * n], self.s[2 * n :])

    def increment_rhs(self, step: int) -> np.ndarray:
        """R of ``Khat du = R - W^B lam`` for the step to ``step``; stores the new load."""
        F_next = self.load_vector(step)
        self._F_next = F_next
        if F_next is None or self._F_prev is None:  # no moving forces (both None together)
            return self.integrator.Kbar @ self.s
        return self.integrator.free_rhs(self.s, F_next, self._F_prev)

    def free_increment(self, step: int) -> np.ndarray:
        """du_free = Khat^-1 R for the step to ``step`` [m] (dense bridges: P s + Khat^-1 F)."""
        integ = self.integrator
        if integ.P is None:
            return integ.solve(self.increment_rhs(step))
        F_next = self.load_vector(step)
        self._F_next = F_next
        du = integ.P @ self.s
        if F_next is not None and self._F_prev is not None:
            af = self.params.alpha_f
            du += integ.solve((1 - af) * F_next + af * self._F_prev if af else F_next)
        return du

    def predict(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        """Free interface displacement d^B (n_c,) [m] and flexibility F^B (n_c, n_c) [m/N].

        Notes
        -----
        Previous calls: ``initialize`` and, for every earlier step, ``advance``.
        """
        du_free = self.free_increment(step)
        dofs, vals = self.contact_rows(step)
        d = (vals * (self.s[: self.model.n_dof] + du_free)[dofs]).sum(axis=1)
        self._pending = (du_free, dofs, vals)
        return d, self.flexibility(step)

    DENSE_TRACK = 128  # up to this many track DOFs, F^B = V G V^T with dense rows V
    GATHER_MAX = 64  # up to this many contact DOFs on the deck, G is gathered at them each step

    def flexibility(self, step: int) -> np.ndarray:
        """F^B = W^B^T Khat^-1 W^B at ``step`` (n_c, n_c) [m/N]. It depends on the contact
        positions only, so it can be computed ahead (a distributed bridge does it while it waits
        for the interface); the last one is cached. It is exactly symmetric: its upper triangle
        mirrored below, as ``messages.unpack_flexibility`` rebuilds it from a BridgeData (so
        both runtimes solve the same matrix bit for bit).

        Only the contacts on the bridge have nonzero rows. With few track DOFs the rows are made
        dense (V G V^T); otherwise G is gathered at the DOFs of the contacts, grouped by the DOFs
        they share, and kept from step to step (``_flexibility_grouped``)."""
        if self._flex_cache is not None and self._flex_cache[0] == step:
            return self._flex_cache[1]
        dofs, vals = self.contact_rows(step)
        on = self.contacts_on(step)
        n_c = self.n_contacts
        F = np.zeros((n_c, n_c))
        if on.size and on[-1] - on[0] + 1 == on.size:  # a contiguous run of contacts (a train)
            i, j = on[0], on[-1] + 1
            F[i:j, i:j] = _mirrored(self._flexibility_on(dofs[i:j], vals[i:j]))
        elif on.size:
            F[np.ix_(on, on)] = _mirrored(self._flexibility_on(dofs[on], vals[on]))
        self._flex_cache = (step, F)
        return F

    def _flexibility_on(self, dofs: np.ndarray, vals: np.ndarray) -> np.ndarray:
        """F^B among contacts with rows (dofs, vals), all on the bridge."""
        G = self.G
        if self._dense_rows:  # modal model: rows are dense over all modes
            return vals @ G @ vals.T
        if self._tpos_safe is None:
            self._tpos_safe = np.maximum(self._tpos, 0)  # held DOFs (value 0) -> any position
        n_on, k = vals.shape
        n_t = G.shape[0]
        pos = self._tpos_safe[dofs]
        if n_t <= self.DENSE_TRACK:
            V = np.zeros((n_on, n_t))
            np.add.at(V, (np.repeat(np.arange(n_on), k), pos.ravel()), vals.ravel())
            return (V @ G) @ V.T
        if n_on * k <= self.GATHER_MAX:  # few contact DOFs: gather G at them, every step
            f = pos.ravel()
            Gs = G.take(f[:, None] * n_t + f)  # G[f][:, f], (n_on k, n_on k)
            V = np.zeros((n_on, n_on * k))  # block-diagonal rows: contact a on its own k columns
            i = np.arange(n_on)
            V.reshape(n_on, n_on, k)[i, i] = vals
            return (V @ Gs) @ V.T
        return self._flexibility_grouped(pos, vals)

    def _flexibility_grouped(self, pos: np.ndarray, vals: np.ndarray) -> np.ndarray:
        """F^B = V G_s V^T with the contacts grouped by the track DOFs they load.

        Consecutive contacts whose rows use the same DOFs (the vertical and lateral contacts of a
        wheelset on one element) form a group; G_s is G gathered at each group's DOFs once
        (m groups x k DOFs), kept from step to step with only the blocks of the groups that moved
        to another element gathered again, and F^B is two batched products with the groups' rows.
        G_s always equals ``G[u][:, u]`` exactly, whatever the order of the calls."""
        n_on, k = pos.shape
        new = np.ones(n_on, dtype=bool)
        new[1:] = (pos[1:] != pos[:-1]).any(axis=1)
        starts = np.flatnonzero(new)
        m = starts.size
        counts = np.diff(np.append(starts, n_on))
        c = int(counts.max())
        Gs = self._gathered(pos[starts]).reshape(m, k, m * k)
        if c * m == n_on:  # every group the same size (the usual case): no padding
            Vg, sel = vals.reshape(m, c, k), None
        else:
            grp = np.repeat(np.arange(m), counts)
            slot = np.arange(n_on) - starts[grp]
            Vg = np.zeros((m, c, k))
            Vg[grp, slot] = vals
            sel = grp * c + slot
        X = np.matmul(Vg, Gs).reshape(m * c, m, k).transpose(1, 0, 2)  # rows of V G_s by group
        F = np.matmul(X, Vg.transpose(0, 2, 1)).transpose(1, 0, 2).reshape(m * c, m * c)
        return F if sel is None else F[np.ix_(sel, sel)]

    def _gathered(self, U: np.ndarray) -> np.ndarray:
        """``G[u][:, u]`` for the group DOFs ``U`` (m, k), u = U.ravel(): the previous call's gather
        when no group moved, with the rows and columns of a few moved groups gathered again, else
        gathered anew (by windows of k consecutive columns when each group's DOFs are consecutive,
        as an element's are: a third of the time of an element-by-element gather)."""
        G, u = self.G, U.ravel()
        m, k = U.shape
        cache = self._gs_cache
        if cache is not None and cache[0].shape == U.shape:
            U0, Gs = cache
            changed = np.flatnonzero((U != U0).any(axis=1))
            if changed.size * 4 <= m:
                for g in changed:
                    r, b = U[g], slice(g * k, (g + 1) * k)
                    Gs[b, :] = G[r[:, None], u]
                    Gs[:, b] = G[u[:, None], r]
                U0[changed] = U[changed]
                return Gs
        a = U[:, 0]
        if k > 1 and (U == a[:, None] + np.arange(k)).all():
            if self._gwin is None or self._gwin.shape[-1] != k:
                self._gwin = np.lib.stride_tricks.sliding_window_view(G, k, axis=1)
            Gs = self._gwin[u[:, None], a].reshape(m * k, m * k)
        else:
            Gs = G[u[:, None], u]
        self._gs_cache = (U.copy(), Gs)
        return Gs

    def advance(self, lam: np.ndarray) -> None:
        """Back-substitute the contact forces ``lam`` [N] (force on the vehicles, +z) and update.

        Notes
        -----
        Previous call: ``predict`` for this step.
        """
        if self._pending is None:
            raise RuntimeError("BridgeSolver.advance without predict for the step")
        du_free, dofs, vals = self._pending
        self.commit(du_free - self.integrator.solve(self.contact_load(dofs, vals, lam)))

    def contact_load(self, dofs, vals, lam) -> np.ndarray:
        """W^B lam as a DOF vector [N] from the contact rows."""
        w = (vals * np.asarray(lam)[:, None]).ravel()
        return np.bincount(dofs.ravel(), weights=w, minlength=self.model.n_dof)

    def commit(self, du: np.ndarray) -> None:
        """Accept the increment du = u_{n+1} - u_n [m] (also used by the baseline solvers)."""
        self.s = self.integrator.update_stacked(self.s, du)
        self._F_prev = self._F_next
        self._pending = None

    def monitors(self) -> tuple[np.ndarray, np.ndarray]:
        """Vertical displacement [m] and acceleration [m/s^2] at the monitor positions (3D
        bridges: vertical then lateral, one block per component)."""
        return self.monitors_of(self.s)

    def monitors_of(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`monitors` of the stacked state ``s`` (3 n_dof,): the monitor matrix applied to
        its displacements and accelerations. Modal models (every monitor row dense over the modes):
        per monitor group one dense product ``[u; a] @ D`` (:func:`dense_monitors`) where the
        blocks of the recorder give its bits (:func:`monitor_group_products`), else the group's
        CSR rows; other models the CSR product (:func:`monitor_matrix`)."""
        n = self.model.n_dof
        groups = self._mon_groups
        if groups is not None:
            if len(groups) == 1 and groups[0][0] is not None:
                return dense_monitors(groups[0][0], s, n)
            w = self._mon_matrix.shape[0]
            uz, az = np.empty(w), np.empty(w)
            for D, pos, M_g in groups:
                if D is not None:
                    uz[pos], az[pos] = dense_monitors(D, s, n)
                else:  # CSR rows: the same bits as those rows of the whole matrix
                    uz[pos], az[pos] = M_g @ s[:n], M_g @ s[2 * n :]
            return uz, az
        M = self._mon_matrix
        return M @ s[:n], M @ s[2 * n :]

    @property
    def monitor_matrix(self) -> sp.csr_matrix:
        """The monitor rows of every component as one CSR matrix (rows: the monitors of the
        first component, then of the next; columns: the bridge DOFs), entries in the rows' order
        (:func:`monitor_matrix`). Read-only."""
        return self._mon_matrix

    @property
    def monitor_groups(self) -> list[tuple[np.ndarray | None, np.ndarray, sp.csr_matrix]] | None:
        """Per monitor group (``monitor_groups``): (D_g, the positions of its rows among the
        monitor rows, its CSR rows M_g), D_g the transposed dense monitor matrix (n_dof, its rows)
        that :meth:`monitors` multiplies with, or None where the group takes its CSR rows; for
        models whose monitor rows are dense over the DOFs (the modal reductions), else None
        (:func:`monitor_group_products`). Read-only."""
        return self._mon_groups


def dense_monitor_matrix(rows: list[tuple[np.ndarray, np.ndarray]], n_dof: int) -> np.ndarray | None:
    """The monitor rows as the transposed dense matrix D (n_dof, sum of m), C-contiguous, where
    every row reads every DOF once in order (dofs 0 .. n_dof - 1: the rows of a modal model, u =
    Phi q, dense over the modes); None otherwise (or without monitors).

    The monitors of one step are then one dense product ``[u; a] @ D`` (:func:`dense_monitors`,
    two rows) and those of k steps one product of 2 k rows with the same D: BLAS's kernels add a
    row's K = n_dof products in the same order whatever the number of rows, so the in-process
    recorder's blocks and the per-step call (a distributed bridge's message) are the same bits.
    That is probed where the blocks are used (``railvbi.analysis.history.MonitorBlock``, per-step
    fallback), not assumed. A 302-point deck of 60 modes: 36 240 products per component and row
    kind, a sparse kernel's 22 us per step in blocks against 5 us dense."""
    if not rows or n_dof == 0:
        return None
    ref = np.arange(n_dof)
    for d, _ in rows:
        d = np.asarray(d)
        if d.ndim != 2 or d.shape[1] != n_dof or not (d == ref).all():
            return None
    D = np.concatenate([np.asarray(v, dtype=float) for _, v in rows], axis=0).T
    return np.ascontiguousarray(D)


def dense_monitor_groups(
    rows: list[tuple[np.ndarray, np.ndarray]], n_dof: int, groups=None
) -> list[tuple[np.ndarray, np.ndarray]] | None:
    """:func:`dense_monitor_matrix` per group of consecutive monitors (``groups``: their sizes,
    default one group of all): [(D_g, positions of its rows among the monitor rows, which are
    one block of all monitors per component)], or None where the rows are not dense over the
    DOFs. D_g is the matrix a bridge with group g's monitors alone has (a distributed bridge:
    the run's own monitors), so a group's products are the same whatever the other groups."""
    if dense_monitor_matrix(rows, n_dof) is None:
        return None
    m = np.asarray(rows[0][0]).shape[0]
    sizes = [m] if groups is None else [int(g) for g in groups if int(g) > 0]
    if sum(sizes) != m:
        raise ValueError(f"monitor groups of {sum(sizes)} monitors for {m} monitors")
    out = []
    start = 0
    for size in sizes:
        part = [(d[start : start + size], v[start : start + size]) for d, v in rows]
        D = dense_monitor_matrix(part, n_dof)
        if D is None:  # pragma: no cover - a part of dense rows is dense
            return None
        pos = np.concatenate([c * m + start + np.arange(size) for c in range(len(rows))])
        out.append((D, pos))
        start += size
    return out


DENSE_PROBE_STEPS = 64  # block lengths 1 .. this the dense product is probed for (the recorder's)


def monitor_group_products(
    rows: list[tuple[np.ndarray, np.ndarray]], n_dof: int, groups=None, steps: int = DENSE_PROBE_STEPS
) -> list[tuple[np.ndarray | None, np.ndarray, sp.csr_matrix]] | None:
    """How each monitor group (:func:`dense_monitor_groups`) is computed: [(D_g or None,
    positions of its rows, its CSR rows M_g)], None where the rows are not dense over the DOFs
    (or no group takes the dense product: the whole CSR matrix then). A group takes the dense
    product where :func:`dense_product_is_exact` holds for its D_g (the blocks of 1 .. ``steps``
    steps give the per-step bits), else its CSR rows, whose bits are those of the whole matrix's.
    The choice depends on D_g and the machine's BLAS only, so a distributed bridge (the run's own
    monitors alone) makes the same choice as the in-process run's first group."""
    dense = dense_monitor_groups(rows, n_dof, groups)
    if dense is None:
        return None
    out = []
    start = 0
    m = np.asarray(rows[0][0]).shape[0]
    sizes = [m] if groups is None else [int(g) for g in groups if int(g) > 0]
    for (D, pos), size in zip(dense, sizes, strict=True):
        part = [(d[start : start + size], v[start : start + size]) for d, v in rows]
        exact = dense_product_is_exact(D, steps)
        out.append((D if exact else None, pos, monitor_matrix(part, n_dof)))
        start += size
    if all(D is None for D, _, _ in out):
        return None
    return out


def dense_product_is_exact(D: np.ndarray, steps: int = DENSE_PROBE_STEPS) -> bool:
    """Whether :func:`dense_block_monitors` with ``D`` gives :func:`dense_monitors` step by step
    bit for bit for every block of 1 .. ``steps`` steps, probed on random states with zeros of
    both signs among them (the kernels BLAS picks depend on the number of rows and on the sizes:
    a 10-mode beam's do not agree, the arch's 60 modes do, here)."""
    rng = np.random.default_rng(12345)
    n = D.shape[0]
    S = rng.standard_normal((max(steps, 1), 3 * n))
    S[rng.random(S.shape) < 0.3] = 0.0
    S[rng.random(S.shape) < 0.5] *= -1.0  # -0.0 among the zeros
    want = np.array([np.concatenate(dense_monitors(D, s, n)) for s in S])
    B = np.ascontiguousarray(np.concatenate([S[:, :n], S[:, 2 * n :]], axis=1))
    for k in range(1, S.shape[0] + 1):
        uz, az = dense_block_monitors(D, B[:k])
        if np.concatenate([uz, az], axis=1).tobytes() != want[:k].tobytes():
            return False
    return True


def dense_monitors(D: np.ndarray, s: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The monitors (displacements, accelerations) of the stacked state ``s`` (3 n,) with the
    dense transposed monitor matrix ``D`` (n, rows): one BLAS product of the two rows (u, a)
    of s with D, the product :func:`dense_block_monitors` makes for k steps at once."""
    Y = s.reshape(3, n)[::2] @ D  # rows: u, a
    return Y[0], Y[1]


DENSE_PRODUCT_SIZE = 8 * 604 * 60  # multiply-adds per product of dense_block_monitors, at most


def dense_block_monitors(D: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The monitors of k steps at once: ``B`` (k, 2 n), each row a step's displacements then
    accelerations, times ``D`` (n, rows); (uz, az), each (k, rows).

    The product is made as many steps at a time as keep it within ``DENSE_PRODUCT_SIZE``
    multiply-adds (the arch's 302 deck points x 2 components x 60 modes: 4 steps, 8 rows; a few
    monitors: the whole block): OpenBLAS runs such products on the calling thread, while it
    splits larger ones over its threads, which on a shared 2-core machine costs more CPU time
    than it saves (measured on the arch: 4.2 us a step in products of 8 rows, one thread; 1.4 us
    of the calling thread's and 2.6 us of CPU time in one product of 128 rows on two threads)."""
    k, n = B.shape[0], D.shape[0]
    X = B.reshape(2 * k, n)
    r = 2 * max(1, DENSE_PRODUCT_SIZE // (2 * max(D.size, 1)))  # rows per product
    if r >= 2 * k:
        Y = X @ D
    else:
        Y = np.empty((2 * k, D.shape[1]))
        for i in range(0, 2 * k, r):
            np.matmul(X[i : i + r], D, out=Y[i : i + r])
    return Y[0::2], Y[1::2]


def monitor_matrix(rows: list[tuple[np.ndarray, np.ndarray]], n_dof: int) -> sp.csr_matrix:
    """The monitor rows ``[(dofs, values), ...]`` (one pair per component, each (m, w)) as one
    (sum of m, n_dof) CSR matrix whose entries keep each row's order, zeros and repeated DOFs
    included (nothing is sorted or summed).

    Its product with a vector is scipy's CSR kernel, which adds each row's products one after
    the other from 0 (0 + p_0 + p_1 + ...), and its product with a matrix of k columns adds the
    same products in the same order for every column: the monitors of one step
    (``BridgeSolver.monitors``) and of a block of steps at once (the in-process history recorder)
    are the same numbers bit for bit, and either costs one sparse product."""
    data = np.concatenate([np.asarray(v, dtype=float).ravel() for _, v in rows] or [np.zeros(0)])
    cols = np.concatenate([np.asarray(d).ravel() for d, _ in rows] or [np.zeros(0, dtype=int)])
    counts = np.concatenate(
        [np.full(np.asarray(d).shape[0], np.asarray(d).shape[1]) for d, _ in rows]
        or [np.zeros(0, dtype=int)]
    )
    indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
    M = sp.csr_matrix((data, cols.astype(np.int32), indptr), shape=(counts.size, n_dof), copy=False)
    return M


@functools.lru_cache(maxsize=32)
def _lower(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices (row-major, n x n) of the strict lower triangle and of its mirror above."""
    i, j = np.tril_indices(n, -1)
    lo, up = i * n + j, j * n + i
    lo.flags.writeable = up.flags.writeable = False
    return lo, up


def _mirrored(F: np.ndarray) -> np.ndarray:
    """``F`` (square) with its strict lower triangle replaced by the upper one, in place where F
    is C-contiguous (as the products give it; else in a copy): one flat gather and scatter, a
    third of the time of 2-D fancy indexing on the few contacts on a deck."""
    if not F.flags.c_contiguous:  # pragma: no cover - the products give contiguous F
        F = np.ascontiguousarray(F)
    lo, up = _lower(F.shape[0])
    f = F.reshape(-1)  # a view
    f[lo] = f[up]
    return F
