"""A car2d vehicle that joins a railvbi run without importing railvbi.

Written from the protocol (docs/protocol.md), the formulation (docs/formulation.md §3, §4, §8)
and the published parameters (docs/parameters.md §2.1) only: it imports eclipse-zenoh, protobuf,
numpy and the standard library. Its messages are built at run time from the schema file railvbi
ships (``src/railvbi/distributed/proto/railvbi/v1/messages.binpb``, the FileDescriptorSet of
``messages.proto``), so a later schema version needs only that file; the versions it must send
are read from the same file (the ``SchemaVersion`` and ``ProtocolVersion`` enums).

    python car2d_participant.py --scenario S.toml --run-id RUN --slot K --connect tcp/127.0.0.1:7447
    python car2d_participant.py ... --secure certs/vehicle<K> --connect tls/127.0.0.1:7447

Exit status: 0 the run finished, 1 the run failed (lost interface, abort, timeout), 2 bad input
or refused by the interface. One line on stderr says why.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import queue
import sys
import time
import tomllib
import uuid
from pathlib import Path

import numpy as np
import zenoh
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError

VERSION = "foreign-car2d 0.1"
GRAVITY = 9.81  # [m/s^2] (docs/parameters.md)
SCHEMA_DEFAULT = (
    Path(__file__).resolve().parents[2] / "src/railvbi/distributed/proto/railvbi/v1/messages.binpb"
)

# docs/parameters.md §2.1: body mass, body pitch inertia, bogie mass, bogie pitch inertia, wheelset
# mass, primary stiffness and damping (per wheelset), secondary stiffness and damping (per bogie),
# bogie spacing 2 l_c, wheelbase 2 l_t
PARAMETERS = (
    "body_mass",
    "body_pitch_inertia",
    "bogie_mass",
    "bogie_pitch_inertia",
    "wheelset_mass",
    "primary_stiffness",
    "primary_damping",
    "secondary_stiffness",
    "secondary_damping",
    "bogie_spacing",
    "wheelbase",
)
PRESETS = {
    "ice3": (47800, 1957888, 3500, 1715, 1800, 2.4e6, 2.0e4, 7.0e5, 4.0e4, 17.375, 2.5),
    "s300": (41750, 2.08e6, 3040, 3930, 1780, 1.18e6, 3.92e4, 5.30e5, 9.02e4, 17.5, 2.5),
    "manchester": (32000, 1.97e6, 2615, 1476, 1813, 2.4e6, 8.0e3, 8.6e5, 4.0e4, 19.0, 2.56),
    "trailer": (4.4e4, 2.7e6, 2.4e3, 2.2e3, 2.4e3, 1.4e6, 8.0e4, 6.0e5, 8.0e4, 17.375, 2.5),
}
CONTACTS = {"moving_force": 0, "sprung_mass": 1, "car2d": 4}  # constrained contacts per kind


class Failed(Exception):
    """The run failed (exit 1)."""


class BadInput(Exception):
    """Bad input or refused (exit 2)."""


# --- the schema, from the file ----------------------------------------------------------------


class Schema:
    """Message classes and versions from a serialized FileDescriptorSet."""

    def __init__(self, path: Path):
        try:
            fds = descriptor_pb2.FileDescriptorSet.FromString(path.read_bytes())
        except (OSError, DecodeError) as exc:
            raise BadInput(f"{path}: not a schema file ({exc})") from None
        pool = descriptor_pool.DescriptorPool()
        for f in fds.file:
            pool.Add(f)
        proto = fds.file[0]
        self.package = proto.package
        enums = {e.name: {v.name: v.number for v in e.value} for e in proto.enum_type}
        try:
            self.schema_version = enums["SchemaVersion"]["SCHEMA_VERSION_CURRENT"]
            self.protocol_version = enums["ProtocolVersion"]["PROTOCOL_VERSION_CURRENT"]
        except KeyError:
            raise BadInput(f"{path}: no SchemaVersion/ProtocolVersion constants") from None
        self.cls = {
            m.name: message_factory.GetMessageClass(
                pool.FindMessageTypeByName(f"{proto.package}.{m.name}")
            )
            for m in proto.message_type
        }

    def make(self, name: str, run_id: str, step: int, sender: str, sim_time: float, **fields):
        msg = self.cls[name]()
        h = msg.header
        h.run_id, h.step, h.schema_version, h.sender, h.sim_time = (
            run_id,
            step,
            self.schema_version,
            sender,
            sim_time,
        )
        for key, value in fields.items():
            if isinstance(value, np.ndarray):
                getattr(msg, key).extend(value.tolist())
            else:
                setattr(msg, key, value)
        return msg.SerializeToString(deterministic=True)

    def read(self, name: str, payload: bytes):
        """The message, or None if it is not one of this schema version (it is then ignored:
        unknown fields of a newer minor change are kept by protobuf and not looked at)."""
        try:
            msg = self.cls[name].FromString(payload)
        except DecodeError:
            return None
        if not msg.HasField("header") or msg.header.schema_version != self.schema_version:
            return None
        return msg


# --- the scenario: what this vehicle needs of it ---------------------------------------------


def scenario_sha256(data: dict) -> str:
    """docs/protocol.md: SHA-256 of the canonical JSON of the effective scenario table."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def vehicle_entries(data: dict) -> list[dict]:
    """The scenario's [[vehicles]] entries, each ``repeat`` expanded (train order)."""
    if "vehicles" not in data:
        raise BadInput("the scenario has no [[vehicles]] (a [train] preset: give --first-contact)")
    out = []
    for v in data["vehicles"]:
        out += [v] * int(v.get("repeat", 1))
    return out


def contacts_of(v: dict) -> int:
    if v.get("kind") == "external":
        return len(v["contact_offsets"])
    if v.get("kind") not in CONTACTS:
        raise BadInput(f"a vehicle of kind {v.get('kind')!r} before this one: give --first-contact")
    return CONTACTS[v["kind"]]


def car2d_parameters(v: dict, preset: str | None) -> dict:
    """The car2d of a scenario entry (its preset, then its own values) or of ``preset``."""
    name = preset or v.get("preset")
    if name is not None and name not in PRESETS:
        raise BadInput(f"unknown car2d preset {name!r} (known: {', '.join(PRESETS)})")
    p = dict(zip(PARAMETERS, PRESETS[name], strict=True)) if name else {}
    if preset is None:
        p.update({k: float(v[k]) for k in PARAMETERS if k in v})
    missing = [k for k in PARAMETERS if k not in p]
    if missing:
        raise BadInput(f"car2d parameters missing: {', '.join(missing)}")
    return p


# --- the vehicle: docs/formulation.md §3, §4, §8 ----------------------------------------------


def car2d_matrices(p: dict):
    """M, C, K, F, W of the 10-DOF car2d (§8): body z, pitch; bogie 1 z, pitch; bogie 2 z,
    pitch; wheelsets 1-4 z. A point at offset a_x (forward positive) moves by z - theta a_x."""
    lc, lt = p["bogie_spacing"] / 2, p["wheelbase"] / 2
    rows, k, c = [], [], []
    for i, ax in enumerate((lc, -lc)):  # secondary: body point above bogie i minus the bogie
        b = np.zeros(10)
        b[0], b[1], b[2 + 2 * i] = 1.0, -ax, -1.0
        rows.append(b)
        k.append(p["secondary_stiffness"])
        c.append(p["secondary_damping"])
    for i in range(2):  # primary: bogie point above wheelset j minus the wheelset
        for j, ax in enumerate((lt, -lt)):
            b = np.zeros(10)
            b[2 + 2 * i], b[3 + 2 * i], b[6 + 2 * i + j] = 1.0, -ax, -1.0
            rows.append(b)
            k.append(p["primary_stiffness"])
            c.append(p["primary_damping"])
    K = sum(ki * np.outer(b, b) for ki, b in zip(k, rows, strict=True))
    C = sum(ci * np.outer(b, b) for ci, b in zip(c, rows, strict=True))
    m = [p["body_mass"], p["body_pitch_inertia"]] + [p["bogie_mass"], p["bogie_pitch_inertia"]] * 2
    m += [p["wheelset_mass"]] * 4
    M = np.diag(m)
    F = np.zeros(10)
    for i in (0, 2, 4, 6, 7, 8, 9):
        F[i] = -GRAVITY * m[i]
    W = np.zeros((10, 4))
    W[6:, :] = np.eye(4)
    return M, C, K, F, W


def integrator_coefficients(run: dict):
    """(beta, gamma, alpha_m, alpha_f) of run.integrator (§3; default generalized-alpha)."""
    scheme = run.get("integrator", "generalized-alpha")
    if scheme == "newmark":
        return 0.25, 0.5, 0.0, 0.0
    rho = float(run.get("rho_inf", 0.8))
    am, af = (2 * rho - 1) / (rho + 1), rho / (rho + 1)
    return 0.25 * (1 - am + af) ** 2, 0.5 - am + af, am, af


class Vehicle:
    """The vehicle subsystem, integrated as the deviation du from its static equilibrium u_s on
    a smooth rail (§3, §4): Khat du = R + W lam, R = F_{n+1-af} - K du + Bv v + Ba a."""

    def __init__(self, p: dict, dt: float, coefficients):
        M, C, K, F, W = car2d_matrices(p)
        beta, gamma, am, af = coefficients
        a0, a1, a2 = 1 / (beta * dt * dt), gamma / (beta * dt), 1 / (beta * dt)
        a3, a4, a5 = 1 / (2 * beta) - 1, gamma / beta - 1, dt * (gamma / (2 * beta) - 1)
        self.dt, self.gamma, self.a0, self.a2, self.a3 = dt, gamma, a0, a2, a3
        n, nc = 10, 4
        self.n, self.M, self.C, self.K, self.W = n, M, C, K, W
        Khat = (1 - am) * a0 * M + (1 - af) * a1 * C + (1 - af) * K
        Bv = (1 - am) * a2 * M + ((1 - af) * a4 - af) * C
        Ba = ((1 - am) * a3 - am) * M + (1 - af) * a5 * C
        inv = np.linalg.inv(Khat)
        self.P = inv @ np.hstack([-K, Bv, Ba])  # du_free = P s + c
        self.G = inv @ W  # Khat^-1 W
        self.flexibility = W.T @ self.G  # F^V
        A = np.block([[K, -W], [W.T, np.zeros((nc, nc))]])
        x = np.linalg.solve(A, np.concatenate([F, np.zeros(nc)]))  # static, smooth rail
        self.u_static, lam_static = x[:n], x[n:]
        self.rail_offset = W.T @ self.u_static  # zero to round-off
        self.load = -W @ lam_static  # F_g - K u_s
        self.c = inv @ ((1 - af) * self.load + af * self.load if af else self.load.copy())
        self.WT = np.ascontiguousarray(W.T)
        self.s = np.zeros(3 * n)  # (du, v, a)
        self.du_free = np.zeros(n)

    def initialize(self, r0, rate, accel) -> np.ndarray:
        """§4.4: static on the profile, moving with it, no start-up impulse; returns lam_0."""
        n, nc, K, M, C, W = self.n, 4, self.K, self.M, self.C, self.W
        A = np.block([[K, -W], [W.T, np.zeros((nc, nc))]])
        D = np.block([[M, -W], [W.T, np.zeros((nc, nc))]])
        du0 = np.linalg.solve(A, np.concatenate([np.zeros(n), r0 - self.rail_offset]))[:n]
        v0 = np.linalg.solve(A, np.concatenate([np.zeros(n), rate]))[:n]
        x = np.linalg.solve(D, np.concatenate([self.load - C @ v0 - K @ du0, accel]))
        self.s = np.concatenate([du0, v0, x[:n]])
        return x[n:]

    def predict(self) -> np.ndarray:
        """d^V = W^T (du + du_free) + W^T u_s (§4.1, step 1)."""
        self.du_free = self.P @ self.s + self.c
        return self.WT @ (self.s[: self.n] + self.du_free) + self.rail_offset

    def advance(self, lam: np.ndarray) -> None:
        """du = du_free + Khat^-1 W lam, then the Newmark update (§3)."""
        n, g, dt = self.n, self.gamma, self.dt
        du = self.du_free + self.G @ lam
        u, v, a = self.s[:n], self.s[n : 2 * n], self.s[2 * n :]
        a_next = self.a0 * du - self.a2 * v - self.a3 * a
        v_next = v + dt * ((1 - g) * a + g * a_next)
        self.s = np.concatenate([u + du, v_next, a_next])

    def u_and_a(self):
        return self.u_static + self.s[: self.n], self.s[2 * self.n :]


# --- the protocol: docs/protocol.md ----------------------------------------------------------


class Participant:
    HELLO = 0.2  # [s] between Joins
    REPORT_GRACE = 0.5  # [s] beyond the step timeout (the interface names a lost peer first)

    def __init__(self, args, data: dict, schema: Schema, vehicle_params: dict, first_contact: int):
        self.args, self.schema = args, schema
        self.run_id = args.run_id
        self.digest = args.scenario_sha256 or scenario_sha256(data)
        self.slot = args.slot
        self.dt = float(data["run"]["dt"])
        self.vehicle = Vehicle(vehicle_params, self.dt, integrator_coefficients(data["run"]))
        self.contacts = slice(first_contact, first_contact + 4)
        self.instance = uuid.uuid4().hex[:16]
        self.name = f"vehicle-{self.instance[:6]}"
        self.q: queue.SimpleQueue = queue.SimpleQueue()
        self.handles: list = []

    def key(self, rest: str) -> str:
        return f"railvbi/{self.run_id}/{rest}"

    # -- zenoh ---------------------------------------------------------------------------------
    def open(self) -> None:
        a = self.args
        cfg = zenoh.Config()
        mode = "client" if a.secure else a.mode
        cfg.insert_json5("mode", json.dumps(mode))
        if mode == "client":  # keep trying to reach the router for 30 s (it may start later)
            cfg.insert_json5("connect/timeout_ms", '{"router": -1, "peer": -1, "client": 30000}')
            cfg.insert_json5(
                "connect/exit_on_failure", '{"router": false, "peer": false, "client": true}'
            )
        cfg.insert_json5("connect/endpoints", json.dumps([a.connect]))
        cfg.insert_json5("listen/endpoints", "[]")
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("scouting/gossip/enabled", "false")
        cfg.insert_json5("transport/link/rx/max_message_size", json.dumps(64 << 20))
        if a.secure:  # the identity folder of `railvbi certs` (docs/protocol.md, Secure mode)
            folder = Path(a.secure)
            ident = json.loads((folder / "identity.json").read_text())
            cfg.insert_json5(
                "transport/link/tls/root_ca_certificate", json.dumps(str(folder / "ca.pem"))
            )
            if ident["auth"] in ("tls", "both"):
                for what, file in (("certificate", "cert.pem"), ("private_key", "key.pem")):
                    cfg.insert_json5(
                        f"transport/link/tls/connect_{what}", json.dumps(str(folder / file))
                    )
                cfg.insert_json5("transport/link/tls/enable_mtls", "true")
            if ident["auth"] in ("password", "both"):
                password = (folder / "password").read_text().strip()
                cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(ident["name"]))
                cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
        try:
            self.session = zenoh.open(cfg)
        except Exception as exc:
            raise Failed(f"cannot open a Zenoh session to {a.connect}: {exc}") from None

    def subscribe(self, key: str, tag: str) -> None:
        put = self.q.put
        self.handles.append(
            self.session.declare_subscriber(
                key, lambda sample: put((tag, sample.payload.to_bytes(), None))
            )
        )

    def close(self) -> None:
        for h in reversed(self.handles):
            try:
                h.undeclare()
            except Exception:
                pass
        self.session.close()

    # -- the run -------------------------------------------------------------------------------
    def run(self) -> None:
        s = self.schema
        self.subscribe(self.key("interface/join-reply"), "reply")
        self.subscribe(self.key("interface/start"), "start")
        self.subscribe(self.key("interface/solution"), "solution")
        self.subscribe(self.key("interface/control"), "control")

        def alive(sample):
            self.q.put(("alive", b"", sample.kind == zenoh.SampleKind.PUT))

        self.handles.append(
            self.session.liveliness().declare_subscriber(
                self.key("alive/interface"), alive, history=True
            )
        )
        self.join()
        pub = self.session.declare_publisher(
            self.key(f"vehicle/{self.slot}/data"), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.handles.append(pub)
        start, start_bytes = self.wait_start()
        n_steps = start.n_steps
        c = self.contacts
        r0, rate, accel = (np.asarray(x)[c] for x in (start.r0, start.rate, start.accel))
        lam0 = self.vehicle.initialize(r0, rate, accel)
        init = self.data(0, np.zeros(0), self.vehicle.flexibility.ravel(), lam0)
        step = 1
        first = self.data(1, self.vehicle.predict(), np.zeros(0), np.zeros(0))
        pub.put(init)
        pub.put(first)
        last = b""
        finished = False
        while True:
            tag, payload, _ = self.next(self.args.step_timeout + self.REPORT_GRACE, step)
            if tag == "start":
                if payload != start_bytes and s.read("Start", payload) is not None:
                    raise Failed(f"{self.name}: a second, different Start at step {step}")
                if step == 1:
                    pub.put(init)
                    pub.put(first)
                continue
            if tag == "control":
                ctl = self.valid("Control", payload)
                if ctl is None:
                    continue
                if ctl.kind == 0 and finished:  # STOP
                    return
                what = "stopped" if ctl.kind == 0 else "aborted"
                if self.args.secure or ctl.kind == 0:
                    raise Failed(f"{self.name}: run {what} by the interface: {ctl.reason}")
                self.pending = ctl  # open run: obeyed once the interface's token vanishes
                continue
            if tag != "solution":
                continue
            sol = self.valid("Solution", payload)
            if sol is None or len(sol.lam) != len(start.r0):
                continue
            if sol.header.step < step:
                if sol.header.step == step - 1 and payload != last:
                    raise Failed(f"{self.name}: a second, different Solution of step {step - 1}")
                continue
            if sol.header.step != step or finished:
                continue
            self.vehicle.advance(np.asarray(sol.lam)[c])
            last = payload
            step += 1
            d = self.vehicle.predict() if step <= n_steps else np.zeros(0)
            pub.put(self.data(step, d, np.zeros(0), np.zeros(0)))
            finished = step > n_steps

    pending = None

    def data(self, step, d, flexibility, lam) -> bytes:
        u, a = self.vehicle.u_and_a()
        return self.schema.make(
            "VehicleData",
            self.run_id,
            step,
            self.name,
            max(step - 1, 0) * self.dt,
            slot=self.slot,
            d=d,
            flexibility=flexibility,
            u=u,
            a=a,
            lam=lam,
        )

    def valid(self, name: str, payload: bytes):
        """A message of the interface of this run, else None (dropped)."""
        msg = self.schema.read(name, payload)
        if msg is None or msg.header.run_id != self.run_id or msg.header.sender != "interface":
            return None
        return msg

    def next(self, timeout: float, step: int):
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise Failed(
                    f"{self.name}: nothing from the interface within {timeout:g} s (step {step})"
                )
            try:
                ev = self.q.get(timeout=remaining)
            except queue.Empty:
                continue
            if ev[0] == "alive":
                if ev[2] is False:
                    if self.pending is not None:
                        raise Failed(f"{self.name}: run aborted by the interface: {self.pending.reason}")
                    grace = time.monotonic() + 0.5  # a STOP or ABORT sent just before may be queued
                    while time.monotonic() < grace:
                        try:
                            tag, payload, _ = self.q.get(timeout=0.1)
                        except queue.Empty:
                            continue
                        ctl = self.valid("Control", payload) if tag == "control" else None
                        if ctl is not None:
                            return tag, payload, None
                    raise Failed(f"{self.name}: lost participant interface at step {step}")
                continue
            return ev

    def join(self) -> None:
        s = self.schema
        claim = f"vehicle{self.slot}"
        hello = s.make(
            "Join",
            self.run_id,
            0,
            self.instance,
            0.0,
            role="vehicle",
            instance_id=self.instance,
            scenario_sha256=self.digest,
            requested_slot=self.slot,
            software_version=VERSION,
            protocol_version=s.protocol_version,
        )
        pub = self.session.declare_publisher(self.key(f"join/{claim}"))
        deadline = time.monotonic() + self.args.join_timeout
        while True:
            if time.monotonic() > deadline:
                pub.undeclare()
                raise Failed(
                    f"{self.name}: no answer from an interface of run {self.run_id!r} within "
                    f"{self.args.join_timeout:g} s"
                )
            pub.put(hello)
            try:
                tag, payload, _ = self.q.get(timeout=self.HELLO)
            except queue.Empty:
                continue
            if tag != "reply":
                continue
            try:
                raw = s.cls["JoinReply"].FromString(payload)
            except DecodeError:
                continue
            if raw.instance_id != self.instance or raw.header.sender != "interface":
                continue
            if raw.header.schema_version != s.schema_version:
                raise BadInput(
                    f"{self.name}: the interface speaks schema version {raw.header.schema_version}, "
                    f"this participant {s.schema_version}: regenerate its schema file"
                )
            if not raw.accepted:
                raise BadInput(f"vehicle: refused by the interface of run {self.run_id!r}: {raw.reason}")
            if raw.protocol_version != s.protocol_version:
                raise BadInput(
                    f"{self.name}: the interface speaks protocol version {raw.protocol_version}, "
                    f"this participant {s.protocol_version}"
                )
            self.name = raw.participant
            self.handles.append(self.session.liveliness().declare_token(self.key(f"alive/{self.name}")))
            pub.undeclare()
            return

    def wait_start(self):
        while True:
            tag, payload, _ = self.next(self.args.join_timeout, 0)
            if tag == "start":
                start = self.valid("Start", payload)
                if start is None or len(start.r0) < self.contacts.stop:
                    continue
                return start, payload
            if tag == "control" and self.valid("Control", payload) is not None:
                ctl = self.valid("Control", payload)
                if self.args.secure:
                    raise Failed(f"{self.name}: run aborted before the start: {ctl.reason}")
                self.pending = ctl


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="a car2d vehicle of a railvbi run (no railvbi import)")
    ap.add_argument("--scenario", required=True, help="the run's scenario file (TOML)")
    ap.add_argument("--run-id", help="the run id (default: from --secure)")
    ap.add_argument("--slot", type=int, help="the vehicle slot (default: from --secure)")
    ap.add_argument("--connect", required=True, help="Zenoh endpoint (the interface or the router)")
    ap.add_argument("--mode", default="peer", choices=("peer", "client"))
    ap.add_argument("--secure", metavar="DIR", help="the identity folder of `railvbi certs`")
    ap.add_argument("--schema", default=os.environ.get("RAILVBI_SCHEMA", str(SCHEMA_DEFAULT)))
    ap.add_argument(
        "--preset", choices=tuple(PRESETS), help="car2d parameters (default: the scenario's)"
    )
    ap.add_argument("--first-contact", type=int, help="its first contact in train order")
    ap.add_argument("--scenario-sha256", help="default: computed from --scenario (no --set)")
    ap.add_argument("--join-timeout", type=float, default=60.0)
    ap.add_argument("--step-timeout", type=float, default=10.0)
    args = ap.parse_args(argv)
    p = None
    try:
        if args.secure:
            ident = json.loads((Path(args.secure) / "identity.json").read_text())
            args.run_id = args.run_id or ident["run_id"]
            args.slot = ident["slot"] if args.slot is None else args.slot
        if args.run_id is None or args.slot is None:
            raise BadInput("give --run-id and --slot (or --secure)")
        data = tomllib.loads(Path(args.scenario).read_text(encoding="utf-8"))
        schema = Schema(Path(args.schema))
        entries = vehicle_entries(data) if args.first_contact is None or args.preset is None else []
        if entries and not 0 <= args.slot < len(entries):
            raise BadInput(f"there is no vehicle slot {args.slot} in the scenario")
        first = args.first_contact
        if first is None:
            first = sum(contacts_of(v) for v in entries[: args.slot])
        entry = entries[args.slot] if entries else {}
        if args.preset is None and entry.get("kind") != "car2d":
            raise BadInput(f"slot {args.slot} is a {entry.get('kind')!r}, not a car2d: give --preset")
        p = Participant(args, data, schema, car2d_parameters(entry, args.preset), first)
        p.open()
        try:
            p.run()
        finally:
            p.close()
    except BadInput as exc:
        print(f"foreign-car2d: {exc}", file=sys.stderr)
        return 2
    except (OSError, tomllib.TOMLDecodeError, KeyError, ValueError) as exc:
        print(f"foreign-car2d: bad input: {exc}", file=sys.stderr)
        return 2
    except Failed as exc:
        print(f"foreign-car2d: {exc}", file=sys.stderr)
        return 1
    print(f"foreign-car2d: [{p.name}] run finished", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
