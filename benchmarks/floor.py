"""The raw Zenoh lock-step floor: the message pattern of a railvbi run with no physics.

One coordinator and N + 1 workers (N vehicles and the bridge), each its own process, with the
same transport class as the real services (``railvbi.distributed.zenoh_transport.ZenohTransport``:
callback into a ``queue.SimpleQueue``, BLOCK publishers, ``make_config``), the same keys
(``railvbi.distributed.messages.Keys``) and payloads of the byte size of the real messages of the
scenario (measured by encoding real ``railvbi.distributed.messages``: ``VehicleData`` per vehicle,
``BridgeData``
and the interface's ``Solution``). Every payload starts with the step number.

The protocol, as in a real run:

- **join** (untimed): each worker says hello on ``join/<instance>`` until the coordinator answers
  on ``join-reply/<instance>`` with its slot and payload size (vehicles get slots 0..N-1 in the
  order they come, the bridge slot N). So the workers need to know nothing but their role, as
  the real vehicle containers.
- **start** (untimed): the coordinator sends a Solution-sized start, repeated until every worker
  has answered with its step-0 and step-1 messages; the clock starts.
- **steps**: ``--steps`` rounds: the coordinator gathers the N + 1 messages of step s and
  broadcasts its Solution-sized reply; each worker, on that reply, publishes its message for
  s + 1. The clock stops after the gather of the step ``steps + 1`` messages, as in
  ``InterfaceNode.run``.
- **stop**: the coordinator sends a stop (repeated) and each worker answers bye.

The coordinator prints its result as one JSON line on stdout (``steps``, ``wall_time_s``,
``workers``, ``byes``, ``sizes``) and with ``--result FILE`` also writes it there.

Connections are those of ``railvbi service``: ``--mode peer|client``, ``--connect``,
``--listen``, ``--config``. On one host (``benchmarks/bench_scaling.py``) the coordinator
listens and the workers connect to it (peer star); in containers
(``benchmarks/bench_containers.py``) every process is a client of the router service.

Usage::

    python benchmarks/floor.py coordinator --scenario S.toml --listen tcp/127.0.0.1:7460 --steps 1000
    python benchmarks/floor.py vehicle --connect tcp/127.0.0.1:7460     # N of these
    python benchmarks/floor.py bridge --connect tcp/127.0.0.1:7460

Library use: :func:`message_sizes`, :func:`run_local` (the whole floor as local processes).

Every wait is bounded (join, step and stop timeouts); every Zenoh session is closed. Exit
status: 0 done, 1 a timeout or an unexpected message, 2 bad usage.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import queue
import struct
import subprocess
import sys
import time
import uuid
from collections import defaultdict
from pathlib import Path

# wire header: step, sender slot (-1 = coordinator); special steps below
HEADER = struct.Struct("<qi")
REPLY = struct.Struct("<qii16s")  # join reply: step (HELLO), slot, payload size, instance id
HELLO, START, STOP, BYE = -1, 0, -2, -3
ROLES = ("coordinator", "vehicle", "bridge")


class FloorError(RuntimeError):
    """A floor process timed out or saw an unexpected message."""


def message_sizes(scenario_path: Path, run_id: str) -> dict:
    """Byte sizes of the real per-step messages of the case (a mid-run step).

    ``vehicle``: one ``VehicleData`` per vehicle slot with DOFs (d, u, a; no flexibility or lam
    after step 0); ``bridge``: ``BridgeData`` (d, the upper triangle of the n_c x n_c flexibility,
    uz, az at the monitors); ``solution``: the interface's ``Solution`` (lam, uf).
    """
    import numpy as np

    from railvbi.distributed.messages import BridgeData, Solution, VehicleData
    from railvbi.scenario.load import load_scenario

    sc = load_scenario(scenario_path)
    train = sc.build_train()
    n_c, step, dt = train.n_constraints, 500, sc.run["dt"]
    n_mon = len(sc.monitors) * len(sc.monitor_components)
    rng = np.random.default_rng(0)
    empty = np.zeros(0)
    vehicle = []
    for k, v in enumerate(train.vehicles):
        if not v.model.is_constrained:
            continue
        nc_k, ndof = train.slices[k].stop - train.slices[k].start, v.model.n_dof
        msg = VehicleData(
            run_id=run_id,
            step=step,
            sender=f"vehicle{k}",
            sim_time=(step - 1) * dt,
            slot=k,
            d=rng.standard_normal(nc_k),
            flexibility=empty,
            u=rng.standard_normal(ndof),
            a=rng.standard_normal(ndof),
            lam=empty,
        )
        vehicle.append(len(msg.to_bytes()))
    bridge = BridgeData(
        run_id=run_id,
        step=step,
        sender="bridge",
        sim_time=(step - 1) * dt,
        d=rng.standard_normal(n_c),
        flexibility_contacts=np.arange(n_c),  # every contact on the bridge: the largest message
        flexibility_upper=rng.standard_normal(n_c * (n_c + 1) // 2),
        uz=rng.standard_normal(n_mon),
        az=rng.standard_normal(n_mon),
        uy=np.zeros(0),
        ay=np.zeros(0),
    )
    sol = Solution(
        run_id=run_id,
        step=step,
        sender="interface",
        sim_time=step * dt,
        lam=rng.standard_normal(n_c),
        uf=rng.standard_normal(n_c),
    )
    return {
        "contacts": n_c,
        "vehicle": vehicle,
        "bridge": len(bridge.to_bytes()),
        "solution": len(sol.to_bytes()),
    }


def _payload(step: int, slot: int, size: int) -> bytes:
    return HEADER.pack(step, slot) + bytes(max(size - HEADER.size, 0))


def _transport(a):
    from railvbi.distributed.zenoh_transport import ZenohTransport, make_config

    mode = a.mode or ("peer" if not a.config else None)
    return ZenohTransport(make_config(mode, a.connect or (), a.listen or (), a.config))


def coordinator(a) -> int:
    """Join the workers, then gather N + 1 messages per step and broadcast one Solution-sized
    payload; print (and write) the result."""
    from railvbi.distributed.messages import Keys

    keys = Keys(a.run_id)
    sizes = message_sizes(Path(a.scenario), a.run_id)
    n_vehicles = len(sizes["vehicle"])
    n_workers = n_vehicles + 1
    t = _transport(a)
    try:
        q: queue.SimpleQueue = queue.SimpleQueue()
        t.subscribe(keys.join_all, q, "join")
        t.subscribe(keys.vehicle_data_all, q, "vdata")
        t.subscribe(keys.bridge_data, q, "bdata")
        pub = t.publisher(keys.solution)
        reply_pub = t.publisher(keys.join_reply)  # one key for every reply (messages v2)
        slots: dict[str, int] = {}  # instance -> slot
        seen: dict[int, set[int]] = defaultdict(set)

        def on_join(ev) -> None:
            body = ev.payload[HEADER.size :]
            instance, role = body[:16].decode(), body[16:].decode()
            if instance not in slots:
                taken = set(slots.values())
                if role == "bridge":
                    slot = n_vehicles if n_vehicles not in taken else None
                else:
                    free = [k for k in range(n_vehicles) if k not in taken]
                    slot = free[0] if free else None
                if slot is None:
                    raise FloorError(f"floor coordinator: no free slot for a {role} ({instance})")
                slots[instance] = slot
            slot = slots[instance]
            size = sizes["bridge"] if slot == n_vehicles else sizes["vehicle"][slot]
            reply_pub.put(REPLY.pack(HELLO, slot, size, instance.encode()))

        def gather(step: int, timeout: float, resend: bytes | None = None) -> None:
            deadline = time.monotonic() + timeout
            next_resend = time.monotonic() + 0.5
            got = seen[step]
            while len(got) < n_workers:
                now = time.monotonic()
                if resend is not None and now >= next_resend:
                    pub.put(resend)
                    next_resend = now + 0.5
                until = min(deadline, next_resend) if resend is not None else deadline
                try:
                    ev = q.get(timeout=max(until - now, 0.0))
                except queue.Empty:
                    if time.monotonic() >= deadline:
                        raise FloorError(
                            f"floor coordinator: {len(got)} of {n_workers} messages of step "
                            f"{step} within {timeout:g} s"
                        ) from None
                    continue
                if ev.tag == "join":
                    on_join(ev)
                    continue
                s, i = HEADER.unpack_from(ev.payload)
                if s == step or (step >= 0 and s > step):
                    seen[s].add(i)  # a later step's message is kept for its own gather
            del seen[step]

        deadline = time.monotonic() + a.join_timeout
        while len(slots) < n_workers:  # the join (answered again while gathering)
            try:
                ev = q.get(timeout=max(deadline - time.monotonic(), 0.0))
            except queue.Empty:
                raise FloorError(
                    f"floor coordinator: {len(slots)} of {n_workers} workers joined within "
                    f"{a.join_timeout:g} s"
                ) from None
            if ev.tag == "join":
                on_join(ev)
        start = _payload(START, -1, sizes["solution"])
        pub.put(start)
        gather(START, a.join_timeout, resend=start)  # every worker's step-0 data
        t0 = time.perf_counter()
        gather(1, a.step_timeout)
        for step in range(1, a.steps + 1):
            pub.put(_payload(step, -1, sizes["solution"]))
            gather(step + 1, a.step_timeout)
        wall = time.perf_counter() - t0
        stop = _payload(STOP, -1, sizes["solution"])
        pub.put(stop)
        byes = True
        try:
            gather(BYE, 5.0, resend=stop)
        except FloorError:
            byes = False  # the timing is complete; a worker that missed the stop times out
        result = {
            "steps": a.steps,
            "wall_time_s": wall,
            "workers": n_workers,
            "byes": byes,
            "sizes": sizes,
        }
        line = json.dumps(result)
        print(line, flush=True)
        if a.result:
            Path(a.result).write_text(line + "\n")
        return 0
    except FloorError as exc:
        print(exc, file=sys.stderr, flush=True)
        return 1
    finally:
        t.close()


def worker(a) -> int:
    """Join, then on each broadcast of step s publish this participant's payload for s + 1."""
    from railvbi.distributed.messages import Keys

    keys = Keys(a.run_id)
    instance = uuid.uuid4().hex[:16]
    t = _transport(a)
    try:
        q: queue.SimpleQueue = queue.SimpleQueue()
        t.subscribe(keys.join_reply, q, "reply")
        t.subscribe(keys.solution, q, "solution")
        hello_pub = t.publisher(keys.join(a.role))
        hello = HEADER.pack(HELLO, -1) + instance.encode() + a.role.encode()
        deadline = time.monotonic() + a.join_timeout
        while True:  # hello until answered (early puts can be lost)
            hello_pub.put(hello)
            try:
                ev = q.get(timeout=0.2)
            except queue.Empty:
                ev = None
            if ev is not None and ev.tag == "reply":
                _, slot, size, to = REPLY.unpack_from(ev.payload)
                if to.decode() == instance:
                    break
            if time.monotonic() > deadline:
                raise FloorError(
                    f"floor {a.role} {instance}: no join reply within {a.join_timeout:g} s"
                ) from None
        hello_pub.undeclare()
        key = keys.bridge_data if a.role == "bridge" else keys.vehicle_data(slot)
        pub = t.publisher(key)
        while True:  # until the start
            try:
                ev = q.get(timeout=max(deadline - time.monotonic(), 0.0))
            except queue.Empty:
                raise FloorError(
                    f"floor {a.role} {slot}: no start within {a.join_timeout:g} s"
                ) from None
            if ev.tag == "solution" and HEADER.unpack_from(ev.payload)[0] == START:
                break
        pub.put(_payload(START, slot, size))
        pub.put(_payload(1, slot, size))
        step = 1
        while True:
            try:
                ev = q.get(timeout=a.step_timeout)
            except queue.Empty:
                raise FloorError(
                    f"floor {a.role} {slot}: no broadcast of step {step} within {a.step_timeout:g} s"
                ) from None
            if ev.tag != "solution":
                continue
            s = HEADER.unpack_from(ev.payload)[0]
            if s == START:  # the coordinator did not get our step-0 data yet
                if step == 1:
                    pub.put(_payload(START, slot, size))
                    pub.put(_payload(1, slot, size))
                continue
            if s == STOP:
                pub.put(_payload(BYE, slot, size))
                return 0
            if s < step:
                continue  # a duplicate
            if s != step:
                raise FloorError(f"floor {a.role} {slot}: broadcast of step {s} while at step {step}")
            step += 1
            pub.put(_payload(step, slot, size))
    except FloorError as exc:
        print(exc, file=sys.stderr, flush=True)
        return 1
    finally:
        t.close()


# ---------------------------------------------------------------------------------------------
# the whole floor on this host


def stop_procs(procs: list[subprocess.Popen], grace: float = 3.0) -> None:
    """End every still-running child by PID: SIGTERM, then SIGKILL after ``grace`` s."""
    for p in procs:
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                p.terminate()
    deadline = time.monotonic() + grace
    for p in procs:
        try:
            p.wait(timeout=max(deadline - time.monotonic(), 0.01))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5.0)


def run_local(
    scenario_path: Path,
    steps: int,
    env: dict,
    log_path: Path,
    join_timeout: float = 60.0,
    step_timeout: float = 10.0,
) -> dict:
    """One floor measurement on this host: the coordinator listening on a free loopback port,
    N vehicle workers and the bridge worker connecting to it (peer star, scouting off), each a
    process with environment ``env``. Returns the coordinator's result."""
    from railvbi.distributed.launch import free_port

    run_id = f"floor-{uuid.uuid4().hex[:8]}"  # as long as the real run's id (same sizes)
    n_vehicles = len(message_sizes(scenario_path, run_id)["vehicle"])
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--run-id", run_id, "--join-timeout", str(join_timeout)]
    common += ["--step-timeout", str(step_timeout)]
    me = [sys.executable, str(Path(__file__).resolve())]
    cmds = [
        [*me, "coordinator", "--listen", endpoint, "--scenario", str(scenario_path)]
        + ["--steps", str(steps), *common]
    ]
    cmds.append([*me, "bridge", "--connect", endpoint, *common])
    cmds += [[*me, "vehicle", "--connect", endpoint, *common] for _ in range(n_vehicles)]
    procs: list[subprocess.Popen] = []
    limit = time.monotonic() + join_timeout + steps * 0.05 + 30.0
    with log_path.open("w") as log:
        try:
            coord = subprocess.Popen(
                cmds[0], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=log, env=env, text=True
            )
            procs.append(coord)
            for cmd in cmds[1:]:
                procs.append(
                    subprocess.Popen(
                        cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=env
                    )
                )
            try:
                stdout, _ = coord.communicate(timeout=max(limit - time.monotonic(), 1.0))
            except subprocess.TimeoutExpired:
                stdout = ""
            while any(p.poll() is None for p in procs[1:]) and time.monotonic() < limit:
                time.sleep(0.05)
        finally:
            stop_procs(procs)
    codes = [p.returncode for p in procs]
    lines = [x for x in (stdout or "").splitlines() if x.startswith("{")]
    if codes[0] != 0 or not lines:
        tail = log_path.read_text()[-2000:]
        raise RuntimeError(f"floor run N={n_vehicles} failed (exit codes {codes}):\n{tail}")
    out = json.loads(lines[-1])
    out["exit_codes"] = codes
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("role", choices=ROLES)
    p.add_argument("--scenario", help="coordinator: the scenario (message sizes, vehicle count)")
    p.add_argument("--run-id", default="floor", help="the key prefix (default floor)")
    p.add_argument("--steps", type=int, default=1000, help="coordinator: timed steps (default 1000)")
    p.add_argument("--result", help="coordinator: also write the JSON result here")
    p.add_argument("--mode", choices=("peer", "client"), help="Zenoh mode (default peer)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT")
    p.add_argument("--listen", action="append", metavar="ENDPOINT")
    p.add_argument("--config", help="Zenoh config file (JSON5); the options above override it")
    p.add_argument("--join-timeout", type=float, default=60.0, help="[s] (default 60)")
    p.add_argument("--step-timeout", type=float, default=10.0, help="[s] (default 10)")
    a = p.parse_args(argv)
    if a.role == "coordinator" and not a.scenario:
        p.error("coordinator needs --scenario")
    if a.steps < 1:
        p.error("--steps must be >= 1")
    if a.role == "coordinator":
        return coordinator(a)
    return worker(a)


if __name__ == "__main__":
    sys.exit(main())
