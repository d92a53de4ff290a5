"""CPU per step per process of a distributed run (and of the floor), from /proc.

What it measures
----------------
The case of ``bench_scaling.py`` (N ICE3 coaches over the two-span beam, default N = 8) run as
``PY -m railvbi.cli run S.toml --transport zenoh`` (the interface, the bridge and N vehicle
processes on loopback) and as the raw lock-step floor (``benchmarks/floor.py``), each twice: with
``--steps`` steps and with ``--short`` steps. A sampler thread reads ``/proc/<pid>/task/*/stat``
(user + system time of every thread) of every descendant process every ``--interval`` s and keeps
the last reading of each. The CPU per step of a process is

    (CPU of the long run - CPU of the short run) / (steps - short)

so that start-up (imports, joining, factorizations) and shutdown cancel out. The table gives,
per role, the total CPU per step [µs], that of the main thread and of the other threads (grouped
by thread name; Python threads inherit the name of the process, Zenoh's tokio threads have their
own) and the voluntary context switches per step. Per-vehicle figures are the mean over the N
vehicle processes.

``--python PY`` (repeatable) measures the zenoh run of other checkouts too (their venvs), e.g.
the commit before a change; the series are interleaved, ``--repeats`` times.

The kernel counts CPU time in clock ticks (10 ms here): with 3000 - 500 steps a figure of
300 µs per step rests on about 75 ticks, so differences below about 5 % are noise. The last
reading before a process exits can miss up to ``--interval`` s of its shutdown; that error is the
same in both runs on average.

``--breakdown`` instead runs one zenoh run (``--steps``) per checkout and repeat with a hook that
sums the main thread's CPU time (``time.thread_time_ns``, ns) inside each call a step goes
through (the waits with their wake-ups, decoding, validating, advancing, encoding, publishing,
the solve, the recording) and prints µs per step per call, with the step loop's total and what
the named calls leave of it.

Usage::

    python benchmarks/cpu_per_step.py                                  # N = 8, this checkout + floor
    python benchmarks/cpu_per_step.py --python /work/venvs/old/bin/python --repeats 2
    python benchmarks/cpu_per_step.py --vehicles 4 --steps 2000 --short 400 --json cpu.json
    python benchmarks/cpu_per_step.py --breakdown --python /work/venvs/old/bin/python --repeats 2
    python benchmarks/cpu_per_step.py --quick                          # smoke test

Exit status 0, 1 if a run failed, 2 on bad usage.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import uuid
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_scaling import write_scenario  # noqa: E402 - the benchmark folder is not a package
from floor import run_local  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")

# The hook (a sitecustomize.py in a temporary folder on the children's PYTHONPATH): when the
# interface's module is imported, its gather is wrapped so that the end of the gather of step 1
# (the clock of the time loop starts) and of step n_steps + 1 (it stops) each write a snapshot of
# every thread of every process of the run (found by the run id in their command lines).
HOOK = r"""
import importlib.abc, importlib.machinery, json, os, sys

_OUT = os.environ.get("RAILVBI_CPU_SNAPSHOTS")


def _snapshot(run_id, label):
    procs = {}
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                cmd = f.read().decode(errors="replace").split("\0")
            if run_id not in cmd:
                continue
            threads = {}
            for tid in os.listdir(f"/proc/{pid}/task"):
                with open(f"/proc/{pid}/task/{tid}/stat") as f:
                    text = f.read()
                with open(f"/proc/{pid}/task/{tid}/status") as f:
                    vcsw = [int(x.split()[1]) for x in f if x.startswith("voluntary_ctxt")][0]
                fields = text[text.rindex(")") + 2 :].split()
                name = "main" if tid == pid else text[text.index("(") + 1 : text.rindex(")")]
                threads[tid] = [name, int(fields[11]) + int(fields[12]), vcsw]
            procs[pid] = {"cmdline": cmd, "threads": threads}
        except (OSError, IndexError):
            continue
    with open(_OUT, "a") as f:
        f.write(json.dumps({"label": label, "procs": procs}) + "\n")


def _patch(module):
    cls = module.InterfaceNode
    gather = cls._gather

    def _gather(self, q, step, *args, **kwargs):
        got = gather(self, q, step, *args, **kwargs)
        if step == 1:
            _snapshot(self.run_id, "start")
        elif step == self.n_steps + 1:
            _snapshot(self.run_id, "end")
        return got

    cls._gather = _gather


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name != "railvbi.distributed.interface_node.loop":
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None:
            return None
        run = spec.loader.exec_module

        def exec_module(module):
            run(module)
            _patch(module)

        spec.loader.exec_module = exec_module
        return spec


if _OUT:
    sys.meta_path.insert(0, _Finder())
"""


def _read(path: str) -> str | None:
    try:
        with open(path) as f:
            return f.read()
    except OSError:
        return None


# The breakdown hook (``--breakdown``): the main thread's CPU time (``time.thread_time_ns``: the
# kernel's per-thread clock, in ns, not ticks) inside the functions a step goes through, summed
# per function and written as JSON by every process at exit. The step loop's own span: from the
# end of the gather of step 1 to that of the last step (interface), from the first to the last
# advance (participants). The wrapper itself costs about 1 µs hot per call (two clock reads).
BREAKDOWN_HOOK = r"""
import atexit, importlib.abc, importlib.machinery, json, os, sys, threading, time

_OUT = os.environ.get("RAILVBI_CPU_BREAKDOWN")
_acc, _span = {}, {}
_clock = time.thread_time_ns


def _wrap(owner, attr, label, mark=None):
    f = getattr(owner, attr)

    def wrapper(*args, **kwargs):
        if threading.get_ident() != _main:
            return f(*args, **kwargs)
        t = _clock()
        try:
            return f(*args, **kwargs)
        finally:
            now = _clock()
            x = _acc.setdefault(label, [0, 0])
            x[0] += now - t
            x[1] += 1
            if mark is not None:
                mark(args, now)

    setattr(owner, attr, wrapper)


def _advance_mark(args, now):
    _span.setdefault("first", now)
    _span["last"] = now
    _span["steps"] = _span.get("steps", -1) + 1


def _gather_mark(args, now):
    node, step = args[0], args[2]
    if step == 1:
        _span["first"] = now
    elif step == node.n_steps + 1:
        _span["last"] = now
        _span["steps"] = node.n_steps


def _participant(m):
    _wrap(m.Participant, "_next", "wait (queue get, wake-up)")
    _wrap(m.Participant, "_receive", "decode + validate")


def _node(m, cls):
    _wrap(cls, "advance", "advance (back-substitute)", _advance_mark)
    _wrap(cls, "data_bytes", "data of the next step (predict, encode)")
    _wrap(cls, "ahead", "ahead (work for the step after)")


def _inbox(m):
    _wrap(m.Inbox, "_gather", "gather", _gather_mark)
    _wrap(m.Inbox, "_wait", "gather: wait (queue get, wake-up)")
    _wrap(m.Inbox, "_data", "gather: per message")
    _wrap(m.Inbox, "_decode", "gather: per message: decode")
    _wrap(m.Inbox, "_check", "gather: per message: validate")


def _loop(m):
    _wrap(m.InterfaceNode, "_flush", "record: flush (MCAP chunk)")
    _wrap(m.InterfaceNode, "_row", "history row")
    _wrap(m, "solve_interface", "solve")
    _wrap(m, "solve_contact", "solve")
    _wrap(m, "unpack_flexibility", "unpack F^B")
    _wrap(m.Solution, "encode", "encode Solution")


_PATCH = {
    "railvbi.distributed.participant": _participant,
    "railvbi.distributed.vehicle_node": lambda m: _node(m, m.VehicleNode),
    "railvbi.distributed.bridge_node": lambda m: _node(m, m.BridgeNode),
    "railvbi.distributed.zenoh_transport": lambda m: _wrap(m._Pub, "put", "publish (zenoh put)"),
    "railvbi.distributed.interface_node.inbox": _inbox,
    "railvbi.distributed.interface_node.loop": _loop,
}


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name not in _PATCH:
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None:
            return None
        run = spec.loader.exec_module

        def exec_module(module):
            run(module)
            _PATCH[name](module)

        spec.loader.exec_module = exec_module
        return spec


def _dump():
    with open(f"{_OUT}.{os.getpid()}.json", "w") as f:
        json.dump({"argv": sys.argv, "acc": _acc, "span": _span}, f)


if _OUT:
    _main = threading.main_thread().ident
    sys.meta_path.insert(0, _Finder())
    atexit.register(_dump)
"""


def _stat_fields(text: str) -> list[str]:
    """The fields of a /proc stat line after the command name (which may hold spaces)."""
    return text[text.rindex(")") + 2 :].split()


def _role(cmdline: list[str]) -> str | None:
    """interface, bridge or vehicle for a railvbi service or floor process, else None."""
    for i, arg in enumerate(cmdline):
        if (
            arg == "service"
            and i + 1 < len(cmdline)
            and cmdline[i + 1] in ("interface", "bridge", "vehicle")
        ):
            return cmdline[i + 1]
        if arg.endswith("floor.py") and i + 1 < len(cmdline):
            return {"coordinator": "interface"}.get(cmdline[i + 1], cmdline[i + 1])
    return None


class Sampler:
    """Keeps the last CPU reading of every thread of every descendant service process."""

    def __init__(self, interval: float):
        self.interval = interval
        self.procs: dict[int, dict] = {}  # pid -> {"role", "threads": {tid: (name, ticks, vcsw)}}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self) -> Sampler:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def _descendants(self) -> list[int]:
        parent: dict[int, int] = {}
        for entry in os.listdir("/proc"):
            if entry.isdigit():
                text = _read(f"/proc/{entry}/stat")
                if text:
                    parent[int(entry)] = int(_stat_fields(text)[1])
        me, out, frontier = os.getpid(), [], {os.getpid()}
        while frontier:
            frontier = {p for p, pp in parent.items() if pp in frontier and p != me}
            out += frontier
        return out

    def _loop(self) -> None:
        while not self._stop.wait(self.interval):
            for pid in self._descendants():
                info = self.procs.get(pid)
                if info is None:
                    cmd = _read(f"/proc/{pid}/cmdline")
                    role = _role(cmd.split("\0")) if cmd else None
                    if role is None:
                        continue
                    info = self.procs[pid] = {"role": role, "threads": {}}
                try:
                    tids = os.listdir(f"/proc/{pid}/task")
                except OSError:
                    continue
                for tid in tids:
                    text = _read(f"/proc/{pid}/task/{tid}/stat")
                    status = _read(f"/proc/{pid}/task/{tid}/status")
                    if not text or not status:
                        continue
                    name = text[text.index("(") + 1 : text.rindex(")")]
                    f = _stat_fields(text)
                    vcsw = 0
                    for line in status.splitlines():
                        if line.startswith("voluntary_ctxt_switches"):
                            vcsw = int(line.split()[1])
                    main = int(tid) == pid
                    info["threads"][int(tid)] = ("main" if main else name, int(f[11]) + int(f[12]), vcsw)

    def totals(self) -> dict:
        """role -> {"n": processes, "total": ticks, "main": ticks, "<thread name>": ticks,
        "vcsw": voluntary context switches}, summed over the processes of the role."""
        out: dict = defaultdict(lambda: defaultdict(float))
        for info in self.procs.values():
            r = out[info["role"]]
            r["n"] += 1
            for name, ticks, vcsw in info["threads"].values():
                r["total"] += ticks
                r[name] += ticks
                r["vcsw"] += vcsw
        return {k: dict(v) for k, v in out.items()}


def _hooked_run(
    python: str, scenario: Path, workdir: Path, run_id: str, hook, variable: str, value: Path
) -> None:
    """`railvbi run SCENARIO --transport zenoh` into workdir/run_id with ``hook`` (folder name,
    sitecustomize.py text) first on every process's PYTHONPATH and ``variable`` = ``value`` in
    the environment (where the hook writes); RuntimeError with the log's end if it fails."""
    hook_dir = workdir / hook[0]
    hook_dir.mkdir(exist_ok=True)
    (hook_dir / "sitecustomize.py").write_text(hook[1])
    cmd = [python, "-m", "railvbi.cli", "run", str(scenario), "--transport", "zenoh"]
    cmd += ["--out", str(workdir / run_id), "--run-id", run_id]
    env = dict(os.environ)
    env.pop("ZENOH_RUNTIME", None)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(hook_dir), env.get("PYTHONPATH")]))
    env[variable] = str(value)
    log_path = workdir / f"{run_id}.log"
    with log_path.open("w") as log:
        code = subprocess.run(
            cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=env, timeout=600
        ).returncode
    if code != 0:
        raise RuntimeError(f"zenoh run failed ({code}): {log_path.read_text()[-2000:]}")


def measure_zenoh(python: str, scenario: Path, workdir: Path) -> dict:
    """One zenoh run with the hook: {"totals": role -> figures over the time loop, ...}."""
    run_id = f"cpu-{uuid.uuid4().hex[:8]}"
    out = workdir / run_id
    snapshots = workdir / f"{run_id}.jsonl"
    _hooked_run(python, scenario, workdir, run_id, ("hook", HOOK), "RAILVBI_CPU_SNAPSHOTS", snapshots)
    snaps = {}
    for line in snapshots.read_text().splitlines():
        snap = json.loads(line)
        snaps[snap["label"]] = snap["procs"]
    if set(snaps) != {"start", "end"}:
        raise RuntimeError(f"zenoh run: snapshots {sorted(snaps)}, expected start and end")
    summary = json.loads((out / "summary.json").read_text())
    totals: dict = defaultdict(lambda: defaultdict(float))
    for pid, proc in snaps["end"].items():
        role = _role(proc["cmdline"])
        before = snaps["start"].get(pid)
        if role is None or before is None:
            continue
        r = totals[role]
        r["n"] += 1
        for tid, (name, ticks, vcsw) in proc["threads"].items():
            t0 = before["threads"].get(tid, [name, 0, 0])
            r["total"] += ticks - t0[1]
            r[name] += ticks - t0[1]
            r["vcsw"] += vcsw - t0[2]
    return {
        "totals": {k: dict(v) for k, v in totals.items()},
        "wall_time_s": summary["wall_time_s"],
        "steps": summary["steps"],
    }


def measure_floor(scenario: Path, steps: int, workdir: Path, interval: float) -> dict:
    env = dict(os.environ)
    env.pop("ZENOH_RUNTIME", None)
    with Sampler(interval) as s:
        res = run_local(scenario, steps, env, workdir / f"floor-{uuid.uuid4().hex[:6]}.log")
    return {"totals": s.totals(), "wall_time_s": res["wall_time_s"], "steps": steps}


def per_step(long: dict, short: dict, steps: int) -> dict:
    """role -> {figure: µs (or count) per step, per process of the role}."""
    out = {}
    for role, lt in long["totals"].items():
        st = short["totals"].get(role, {})
        n = lt["n"]
        row = {}
        for name, value in lt.items():
            if name == "n":
                continue
            diff = (value - st.get(name, 0.0)) / steps / n
            row[name] = diff if name == "vcsw" else diff / TICK * 1e6
        out[role] = row
    return out


def measure_breakdown(python: str, scenario: Path, workdir: Path) -> dict:
    """One zenoh run with the breakdown hook: role -> {label: [µs per step, calls per step]}
    (vehicle: the mean of the vehicle processes), with "step loop" the main thread's CPU per
    step over the step loop and "other" what the named calls leave of it."""
    run_id = f"cpu-{uuid.uuid4().hex[:8]}"
    prefix = workdir / f"{run_id}-breakdown"
    hook = ("breakdown-hook", BREAKDOWN_HOOK)
    _hooked_run(python, scenario, workdir, run_id, hook, "RAILVBI_CPU_BREAKDOWN", prefix)
    per_role: dict = defaultdict(list)
    for path in workdir.glob(f"{prefix.name}.*.json"):
        got = json.loads(path.read_text())
        role = _role(got["argv"])
        span = got["span"]
        if role is None or "steps" not in span or span["steps"] < 1:
            continue
        steps = span["steps"]
        figs = {k: [ns / steps / 1e3, n / steps] for k, (ns, n) in got["acc"].items()}
        loop = (span["last"] - span["first"]) / steps / 1e3
        named = sum(v[0] for k, v in figs.items() if ":" not in k)
        figs["step loop"] = [loop, 1.0]
        figs["other"] = [loop - named, 0.0]
        per_role[role].append(figs)
    out = {}
    for role, reps in per_role.items():
        labels = {k for r in reps for k in r}
        out[role] = {
            k: [statistics.fmean(r.get(k, [0.0, 0.0])[i] for r in reps) for i in (0, 1)] for k in labels
        }
        out[role]["n"] = [len(reps), 0.0]
    return out


def print_breakdown(results: dict) -> None:
    """Medians over the repeats of the breakdown: µs of main-thread CPU per step per call site."""
    print("\nMain thread CPU per step by call [µs] (medians; calls per step in parentheses)")
    labels = list(results)
    print("| process | call | " + " | ".join(labels) + " |")
    print("|---|---|" + "---:|" * len(labels))
    for role in ("interface", "bridge", "vehicle"):
        names: set[str] = set()
        for label in labels:
            for rep in results[label]:
                names |= set(rep.get(role, {})) - {"n", "step loop", "other"}
        for name in [*sorted(names), "other", "step loop"]:
            cells = []
            for label in labels:
                vals = [rep[role][name] for rep in results[label] if name in rep.get(role, {})]
                if not vals:
                    cells.append("")
                    continue
                us = statistics.median(v[0] for v in vals)
                calls = statistics.median(v[1] for v in vals)
                cells.append(f"{us:.1f}" + (f" ({calls:.2f})" if calls and name != "step loop" else ""))
            print(f"| {role} | {name} | " + " | ".join(cells) + " |")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--vehicles", type=int, default=8, help="N (default 8)")
    p.add_argument("--steps", type=int, default=3000, help="steps of the long run (default 3000)")
    p.add_argument("--short", type=int, default=500, help="steps of the short run (default 500)")
    p.add_argument(
        "--python",
        action="append",
        default=[],
        metavar="PY",
        help="another checkout's interpreter (repeatable)",
    )
    p.add_argument("--repeats", type=int, default=1, help="interleaved repeats (default 1)")
    p.add_argument("--no-floor", action="store_true", help="skip the floor")
    p.add_argument("--interval", type=float, default=0.05, help="[s] sampling interval (default 0.05)")
    p.add_argument("--json", help="write every figure here")
    p.add_argument("--quick", action="store_true", help="smoke test: N = 2, 400 - 100 steps")
    p.add_argument(
        "--breakdown",
        action="store_true",
        help="instead: the main thread's CPU per step by call (decode, validate, wait, ...) "
        "in one --steps run per checkout and repeat",
    )
    a = p.parse_args(argv)
    if a.quick:
        a.vehicles, a.steps, a.short, a.repeats = 2, 400, 100, 1
    if a.vehicles < 1 or a.short < 1 or a.steps <= a.short or a.repeats < 1:
        p.error("--vehicles >= 1, --repeats >= 1 and --steps > --short >= 1")
    pythons = [sys.executable, *a.python]
    labels = ["this"] + [f"py{i + 1}" for i in range(len(a.python))]
    series = list(zip(labels, pythons, strict=True)) + ([] if a.no_floor else [("floor", None)])
    results: dict = {label: [] for label, _ in series}
    print(
        f"N = {a.vehicles}, {a.steps} - {a.short} steps, load avg {os.getloadavg()[0]:.1f}", flush=True
    )
    try:
        with tempfile.TemporaryDirectory(prefix="cpu-per-step-") as tmp:
            work = Path(tmp)
            sc = {}
            for steps in (a.steps, a.short):
                d = work / f"s{steps}"
                d.mkdir()
                sc[steps] = write_scenario(d, a.vehicles, steps)
            if a.breakdown:
                runs_b: dict = {label: [] for label in labels}
                for r in range(a.repeats):
                    pairs = list(zip(labels, pythons, strict=True))
                    for label, py in pairs[r % len(pairs) :] + pairs[: r % len(pairs)]:
                        runs_b[label].append(measure_breakdown(py, sc[a.steps], work))
                        print(f"  {label} repeat {r + 1} (breakdown)", flush=True)
                print_breakdown(runs_b)
                print(f"load avg at the end {os.getloadavg()[0]:.1f}")
                if a.json:
                    Path(a.json).write_text(json.dumps({"breakdown": runs_b}, indent=1))
                return 0
            for r in range(a.repeats):
                order = series[r % len(series) :] + series[: r % len(series)]
                for label, py in order:
                    runs = {}
                    if py is None:
                        for steps in (a.steps, a.short):
                            runs[steps] = measure_floor(sc[steps], steps, work, a.interval)
                        figs = per_step(runs[a.steps], runs[a.short], a.steps - a.short)
                    else:
                        runs[a.steps] = measure_zenoh(py, sc[a.steps], work)
                        figs = per_step(runs[a.steps], {"totals": {}}, a.steps)
                    figs["_steps_per_s"] = a.steps / runs[a.steps]["wall_time_s"]
                    results[label].append(figs)
                    print(f"  {label} repeat {r + 1}: {figs['_steps_per_s']:.0f} steps/s", flush=True)
    except (RuntimeError, subprocess.TimeoutExpired) as exc:
        print(f"cpu_per_step: {exc}", file=sys.stderr)
        return 1
    print_table(results, a.vehicles)
    print(f"load avg at the end {os.getloadavg()[0]:.1f}")
    if a.json:
        Path(a.json).write_text(
            json.dumps({"python": dict(zip(labels, pythons, strict=True)), "results": results}, indent=1)
        )
    return 0


def print_table(results: dict, n: int) -> None:
    """Medians over the repeats: µs of CPU per step per process (vehicle: one process)."""
    print("\nCPU per step per process [µs] (medians; vcsw = voluntary context switches per step)")
    labels = list(results)
    rows: list[tuple[str, str, str]] = []  # (label, role, figure)
    for role in ("interface", "bridge", "vehicle"):
        names: list[str] = []
        for label in labels:
            for rep in results[label]:
                for name in rep.get(role, {}):
                    if name not in names:
                        names.append(name)
        order = (
            ["total", "main"] + sorted(x for x in names if x not in ("total", "main", "vcsw")) + ["vcsw"]
        )
        rows += [(role, name, "") for name in order if name in names]
    print(f"| {'process':<10} | {'figure':<16} | " + " | ".join(f"{x:>8}" for x in labels) + " |")
    print("|---|---|" + "---:|" * len(labels))

    def med(label, role, name):
        vals = [rep[role][name] for rep in results[label] if name in rep.get(role, {})]
        return statistics.median(vals) if vals else None

    for role, name, _ in rows:
        values = [med(label, role, name) for label in labels]
        if name not in ("total", "main", "vcsw") and all(not v for v in values):
            continue  # a thread that used no measurable CPU in any series
        cells = [
            f"{'':>8}" if v is None else f"{v:8.1f}" if name == "vcsw" else f"{v:8.0f}" for v in values
        ]
        print(f"| {role:<10} | {name:<16} | " + " | ".join(cells) + " |")
    cells = [f"{statistics.median(_all_cpu(rep, n) for rep in results[label]):8.0f}" for label in labels]
    print(f"| {'all':<10} | {'total':<16} | " + " | ".join(cells) + " |")
    cells = [
        f"{statistics.median(rep['_steps_per_s'] for rep in results[label]):8.0f}" for label in labels
    ]
    print(f"| {'run':<10} | {'steps/s':<16} | " + " | ".join(cells) + " |")
    if "floor" in results:
        floor = statistics.median(_all_cpu(rep, n) for rep in results["floor"])
        for label in labels:
            if label == "floor":
                continue
            if floor <= 0.0:  # a short run (--quick): the floor's CPU is below the 10 ms ticks
                print(
                    f"CPU per step {label}/floor: no ratio (the floor's CPU, {floor:.0f} µs per "
                    "step, is within the clock ticks' resolution: use more --steps)"
                )
                continue
            ratio = statistics.median(_all_cpu(rep, n) for rep in results[label]) / floor
            print(f"CPU per step {label}/floor: {ratio:.2f}")


def _all_cpu(rep: dict, n: int) -> float:
    """µs of CPU per step of every process of one run (n vehicles)."""
    return sum(
        rep[r]["total"] * (n if r == "vehicle" else 1)
        for r in ("interface", "bridge", "vehicle")
        if r in rep
    )


if __name__ == "__main__":
    sys.exit(main())
