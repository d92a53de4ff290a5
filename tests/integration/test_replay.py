"""``railvbi replay`` on a real distributed run (Zenoh on loopback, one process per participant).

One run of the ICE3 example (0.3 s) is recorded per module; the tests summarize, export, verify
and republish it, and damaged copies of it (a changed Solution, a cut file, an ABORT).

Every process a test starts is ended by PID in a ``finally`` block; every wait is bounded.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader
from mcap.writer import Writer

from railvbi.cli import main
from railvbi.distributed.launch import free_port
from railvbi.distributed.messages import Control, Join, Solution, decode
from railvbi.distributed.recording.reader import is_finalized, read_run
from railvbi.distributed.zenoh_transport import ZenohTransport, make_config

ROOT = Path(__file__).resolve().parents[2]
TRAIN = str(ROOT / "scenarios" / "ice3-train-two-span-psd.toml")
RUN_ID = "replay-t1"
N_STEPS = 300  # run.duration = 0.3 s at dt = 1 ms
N_VEHICLES = 4


def cli(*args, timeout: float = 60.0, preexec_fn=None) -> subprocess.CompletedProcess:
    """``python -m railvbi.cli ARGS``; the process is ended by PID whatever happens."""
    cmd = [sys.executable, "-m", "railvbi.cli", *map(str, args)]
    p = subprocess.Popen(
        cmd,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        preexec_fn=preexec_fn,
    )
    try:
        out, err = p.communicate(timeout=timeout)
        return subprocess.CompletedProcess(cmd, p.returncode, out, err)
    finally:
        end(p)


def replay(capsys, *args) -> subprocess.CompletedProcess:
    """``railvbi replay ARGS`` in this process (``railvbi.cli.main``), output captured."""
    capsys.readouterr()
    rc = main(["replay", *map(str, args)])
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(["replay", *args], rc, out, err)


def end(p: subprocess.Popen) -> None:
    """End ``p`` by PID if it still runs, and reap it."""
    if p.poll() is None:
        os.kill(p.pid, signal.SIGKILL)
    try:
        p.communicate(timeout=10)
    except (subprocess.TimeoutExpired, ValueError):
        pass


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """The output folder of one distributed run: run.mcap, histories.csv, summary.json."""
    out = tmp_path_factory.mktemp("replay") / "run"
    r = cli(
        "run",
        TRAIN,
        "--out",
        out,
        "--transport",
        "zenoh",
        "--set",
        "run.duration=0.3",
        "--run-id",
        RUN_ID,
        timeout=180,
    )
    assert r.returncode == 0, r.stderr
    assert (out / "run.mcap").is_file() and (out / "summary.json").is_file()
    return out


def rewrite(src: Path, dst: Path, edit, metadata_edit=None) -> None:
    """Copy run file ``src`` to ``dst`` with mcap's reader and writer; ``edit(messages)`` returns
    the messages to write (dicts: topic, schema, schema_data, payload, log_time, publish_time,
    sequence), so a test can change, drop or add some. Metadata and attachments are kept
    (``metadata_edit(name, data)`` may change a metadata record in place)."""
    with open(src, "rb") as f:
        reader = make_reader(f)
        metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        for name, data in metadata:
            if metadata_edit is not None:
                metadata_edit(name, data)
        attachments = list(reader.iter_attachments())
        msgs = [
            {
                "topic": ch.topic,
                "schema": sch.name,
                "schema_data": sch.data,
                "payload": m.data,
                "log_time": m.log_time,
                "publish_time": m.publish_time,
                "sequence": m.sequence,
            }
            for sch, ch, m in reader.iter_messages(log_time_order=False)
        ]
    msgs = edit(msgs)
    with open(dst, "wb") as f:
        w = Writer(f)
        w.start()
        for name, data in metadata:
            w.add_metadata(name, data)
        for a in attachments:
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        for m in msgs:
            if m["schema"] not in schemas:
                schemas[m["schema"]] = w.register_schema(m["schema"], "protobuf", m["schema_data"])
            if m["topic"] not in channels:
                channels[m["topic"]] = w.register_channel(m["topic"], "protobuf", schemas[m["schema"]])
            w.add_message(
                channels[m["topic"]], m["log_time"], m["payload"], m["publish_time"], m["sequence"]
            )
        w.finish()


def step_of(m: dict) -> int:
    return decode(m["schema"], m["payload"]).step


def counts_by_topic(log) -> Counter:
    return Counter(m.topic for m in log.messages)


# -- summary ---------------------------------------------------------------------------------------


def test_summary_counts_are_those_of_the_run(capsys, recorded):
    """--json: n_steps + 2 data messages per participant (steps 0 .. n + 1), n solutions, one
    Start (or re-sends), one Control STOP, a join per participant on one join channel, nothing
    dropped; metadata as recorded."""
    log_path = recorded / "run.mcap"
    r = replay(capsys, log_path, "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    run = json.loads((recorded / "summary.json").read_text())
    assert s["run_id"] == RUN_ID and s["railvbi_version"] == run["railvbi_version"]
    assert s["scenario_file"] == Path(TRAIN).name
    assert s["scenario_sha256"] == run["scenario_sha256"]
    assert s["overrides"] == ["run.duration=0.3"]
    assert s["participants"] == [f"vehicle{k}" for k in range(N_VEHICLES)] + ["bridge"]
    assert s["n_steps"] == N_STEPS and s["last_step"] == N_STEPS + 1
    assert s["last_solution_step"] == N_STEPS
    by_channel = {c["topic"].removeprefix(f"railvbi/{RUN_ID}/"): c for c in s["channels"]}
    for k in range(N_VEHICLES):
        assert by_channel[f"vehicle/{k}/data"]["count"] == N_STEPS + 2
        assert by_channel[f"vehicle/{k}/data"]["schema"] == "railvbi.v1.VehicleData"
    assert by_channel["bridge/data"]["count"] == N_STEPS + 2
    assert by_channel["interface/solution"]["count"] == N_STEPS
    assert by_channel["interface/start"]["count"] >= 1
    assert by_channel["interface/control"]["count"] == 1
    joined = {j["participant"] for j in s["joins"] if j["participant"]}
    assert joined == set(s["participants"])
    # one join channel and one join-reply channel, whatever the number of processes (issue 7)
    assert [t for t in by_channel if "join" in t] == ["interface/join-reply", "join"]
    assert len(by_channel) == N_VEHICLES + 6  # + bridge, start, solution, control, join, reply
    assert s["dropped"] == {"count": 0, "by_kind": {}, "first": []}
    assert sum(c["count"] for c in s["channels"]) == s["messages"] == len(read_run(log_path).messages)
    assert s["sim_time_s"] == [0.0, (N_STEPS + 1) * 1e-3]
    assert 0 < s["wall_clock"]["span_s"] < 120
    assert s["finalized"] and not s["recovered"]
    assert s["end"]["kind"] == "stop" and s["end"]["step"] == N_STEPS

    text = replay(capsys, log_path)
    assert text.returncode == 0, text.stderr
    for expected in (
        f"run {RUN_ID}",
        "overrides: run.duration=0.3",
        f"steps: {N_STEPS} (Start)",
        f"last step seen {N_STEPS + 1}",
        "file: finalized",
        f"ended: Control STOP at step {N_STEPS}",
    ):
        assert expected in text.stdout, text.stdout


# -- export ----------------------------------------------------------------------------------------


def test_export_rebuilds_the_results_byte_for_byte(capsys, recorded, tmp_path):
    """histories.csv from the log alone is byte-identical; summary.json has the run's keys plus
    exported_from, the same max_abs and the same run parameters."""
    out = tmp_path / "export"
    r = replay(capsys, recorded / "run.mcap", "--export", out)
    assert r.returncode == 0, r.stderr
    assert f"exported {N_STEPS + 1} rows" in r.stdout
    assert (out / "histories.csv").read_bytes() == (recorded / "histories.csv").read_bytes()
    run = json.loads((recorded / "summary.json").read_text())
    exp = json.loads((out / "summary.json").read_text())
    assert set(exp) == set(run) | {"exported_from"}
    assert exp["exported_from"] == str(recorded / "run.mcap")
    assert exp["max_abs"] == run["max_abs"]
    for key in (
        "steps",
        "dt",
        "duration_s",
        "speed",
        "solver",
        "integrator",
        "scenario_sha256",
        "railvbi_version",
        "transport",
        "run_id",
        "participants",
    ):
        assert exp[key] == run[key], key
    # timed from the publish times: close to the interface's own clock (loosely: under load the
    # two clocks' end points lie apart by whatever the scheduler adds; the setup is not in either)
    assert exp["wall_time_s"] == pytest.approx(run["wall_time_s"], rel=0.5, abs=0.5)


def test_export_refuses_to_replace_the_runs_own_results(capsys, recorded):
    """Exporting into the log's own folder would replace the run's summary: exit 2."""
    before = (recorded / "summary.json").read_bytes()
    r = replay(capsys, recorded / "run.mcap", "--export", recorded)
    assert r.returncode == 2 and "own folder" in r.stderr
    assert (recorded / "summary.json").read_bytes() == before


@pytest.mark.parametrize("where", ["run.mcap", "run.mcap/sub"])
def test_export_to_a_file_exits_2_before_anything(capsys, recorded, tmp_path, where):
    """--export naming the log itself (or a folder under a file) ended in a FileExistsError
    traceback from mkdir: one line, exit 2, the log untouched."""
    log = tmp_path / "run.mcap"
    log.write_bytes((recorded / "run.mcap").read_bytes())
    r = replay(capsys, log, "--export", tmp_path / where)
    assert r.returncode == 2 and r.stderr.startswith("railvbi: error: --export "), r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert log.read_bytes() == (recorded / "run.mcap").read_bytes()


# -- verify ----------------------------------------------------------------------------------------


def test_verify_passes(capsys, recorded):
    """The in-process re-run regenerates every recorded message."""
    log = read_run(recorded / "run.mcap")
    r = replay(capsys, recorded / "run.mcap", "--verify")
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"verified {len(log.messages)} messages on {len(counts_by_topic(log))} channels" in r.stdout


@pytest.mark.parametrize("how", ["reencode", "flip"])
def test_verify_names_the_first_divergence(capsys, recorded, tmp_path, how):
    """One changed Solution in the middle of the run: exit 1, naming the channel, its step, the
    type and the first differing field."""
    target = N_STEPS // 2

    def edit(msgs):
        for m in msgs:
            if m["schema"] == "railvbi.v1.Solution" and step_of(m) == target:
                if how == "reencode":  # one contact force changed by 1 N
                    sol = Solution.from_bytes(m["payload"])
                    lam = np.array(sol.lam)
                    lam[3] += 1.0
                    m["payload"] = Solution(
                        sol.run_id, sol.step, sol.sender, sol.sim_time, lam=lam, uf=sol.uf
                    ).to_bytes()
                else:  # one bit of the last byte: the exponent of the last uf value
                    p = bytearray(m["payload"])
                    p[-1] ^= 0x01
                    m["payload"] = bytes(p)
        return msgs

    bad = tmp_path / "tampered.mcap"
    rewrite(recorded / "run.mcap", bad, edit)
    r = replay(capsys, bad, "--verify")
    assert r.returncode == 1, r.stdout + r.stderr
    line = r.stdout.splitlines()[0]
    n_uf = len(
        Solution.from_bytes(
            next(m.payload for m in read_run(bad).messages if m.schema_name == "railvbi.v1.Solution")
        ).uf
    )
    field = "lam[3]" if how == "reencode" else f"uf[{n_uf - 1}]"
    assert line.startswith(
        f"first divergence: channel railvbi/{RUN_ID}/interface/solution, "
        f"step {target}, Solution, {field}: recorded "
    ), line


def test_run_mcap_records_the_numerical_environment(recorded):
    """The run's metadata names the interface's numerical environment: Python, numpy, scipy, libc,
    machine, system, as this process sees them (the run was made here)."""
    import platform

    import numpy
    import scipy

    meta = read_run(recorded / "run.mcap").metadata
    assert meta["env.python"] == platform.python_version()
    assert meta["env.numpy"] == numpy.__version__ and meta["env.scipy"] == scipy.__version__
    assert meta["env.machine"] == platform.machine()
    assert {"env.libc", "env.system", "env.implementation"} <= set(meta)


def _other_numpy(name, data):
    if name == "railvbi.run":
        data["env.numpy"] = "0.0.1"


def test_verify_names_another_numerical_environment(capsys, recorded, tmp_path):
    """A log recorded with another numpy: identical messages still verify (exit 0); a message
    that differs is reported with a note naming the environment difference."""
    import numpy

    same = tmp_path / "other-env.mcap"
    rewrite(recorded / "run.mcap", same, lambda msgs: msgs, _other_numpy)
    r = replay(capsys, same, "--verify")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "numerical environment" not in r.stdout

    def flip(msgs):
        for m in msgs:
            if m["schema"] == "railvbi.v1.Solution" and step_of(m) == N_STEPS // 2:
                p = bytearray(m["payload"])
                p[-1] ^= 0x01
                m["payload"] = bytes(p)
        return msgs

    bad = tmp_path / "other-env-diverges.mcap"
    rewrite(recorded / "run.mcap", bad, flip, _other_numpy)
    r = replay(capsys, bad, "--verify")
    assert r.returncode == 1, r.stdout + r.stderr
    assert r.stdout.startswith("first divergence: "), r.stdout
    assert f"another numerical environment (numpy: recorded 0.0.1, here {numpy.__version__})" in (
        r.stdout
    )


def test_verify_ignores_resends_and_compares_joins_by_content(capsys, recorded, tmp_path):
    """A re-sent Start and a repeated Join/JoinReply (timing dependent) verify; a Join whose
    content differs (another requested slot) is named, on its join channel, at step 0."""

    def resend(msgs):
        out = []
        for m in msgs:
            out.append(m)
            if m["schema"] in ("railvbi.v1.Start", "railvbi.v1.Join", "railvbi.v1.JoinReply"):
                out.append({**m, "sequence": m["sequence"] + 1})
        return out

    ok = tmp_path / "resent.mcap"
    rewrite(recorded / "run.mcap", ok, resend)
    r = replay(capsys, ok, "--verify")
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"verified {len(read_run(ok).messages)} messages" in r.stdout

    changed = {}

    def other_slot(msgs):
        m = next(m for m in msgs if m["schema"] == "railvbi.v1.Join")
        join = Join.from_bytes(m["payload"])
        m["payload"] = dataclasses.replace(join, requested_slot=7).to_bytes()
        changed["topic"] = m["topic"]
        return msgs

    bad = tmp_path / "join.mcap"
    rewrite(recorded / "run.mcap", bad, other_slot)
    r = replay(capsys, bad, "--verify")
    assert r.returncode == 1, r.stdout + r.stderr
    assert r.stdout.startswith(
        f"first divergence: channel {changed['topic']}, step 0, Join, "
        "requested_slot: recorded 7, regenerated -1"
    ), r.stdout


# -- logs that end early -----------------------------------------------------------------------------


def test_a_crashed_log_is_recovered_exported_in_part_and_verified_in_part(capsys, recorded, tmp_path):
    """A file cut in the middle (no footer, as after SIGKILL): the summary says it was recovered
    and that no Control came; export writes the complete rows (exit 1); verify checks the part
    there is (exit 0) and says the log ends early."""
    cut = tmp_path / "crashed" / "run.mcap"
    cut.parent.mkdir()
    data = (recorded / "run.mcap").read_bytes()
    cut.write_bytes(data[: len(data) // 2])

    r = replay(capsys, cut, "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert not s["finalized"] and s["recovered"]
    assert s["end"]["kind"] == "none" and "the interface died" in s["end"]["text"]
    last = s["last_solution_step"]
    assert 0 < last < N_STEPS
    text = replay(capsys, cut).stdout
    assert "file: not finalized" in text and "recovered" in text
    assert "ended: no Control message: the interface died" in text

    out = tmp_path / "export"
    e = replay(capsys, cut, "--export", out)
    assert e.returncode == 1, e.stdout + e.stderr
    assert "did not finish" in e.stderr and "Traceback" not in e.stderr
    rows = (out / "histories.csv").read_text().splitlines()
    full = (recorded / "histories.csv").read_text().splitlines()
    assert len(rows) > 1 and len(rows) < len(full) and rows == full[: len(rows)]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False and summary["steps"] == len(rows) - 2
    assert summary["planned_steps"] == N_STEPS

    v = replay(capsys, cut, "--verify")
    assert v.returncode == 0, v.stdout + v.stderr
    n = len(read_run(cut).messages)
    assert f"verified {n} messages" in v.stdout and "the log ends early" in v.stdout


def test_recover_writes_a_finalized_copy_that_the_standard_reader_opens(capsys, recorded, tmp_path):
    """A crashed log (cut in the middle, as after SIGKILL) fails in mcap's standard reader;
    ``railvbi replay LOG --recover OUT`` writes a finalized copy that the standard reader opens
    with every complete message, and the summary of the crashed log hints at it."""
    cut = tmp_path / "crashed.mcap"
    data = (recorded / "run.mcap").read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with open(cut, "rb") as f, pytest.raises(Exception):  # noqa: B017 - mcap's own error types
        list(make_reader(f).iter_messages())
    text = replay(capsys, cut).stdout
    assert f"railvbi replay {cut} --recover OUT.mcap" in text

    fixed = tmp_path / "fixed.mcap"
    r = replay(capsys, cut, "--recover", fixed)
    n = len(read_run(cut).messages)
    assert r.returncode == 0, r.stderr
    assert f"recovered {n} messages of the crashed log into {fixed}" in r.stdout
    with open(fixed, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary().statistics.message_count == n
        assert len(list(reader.iter_messages())) == n
    assert is_finalized(fixed)

    bad = replay(capsys, cut, "--recover", tmp_path)
    assert bad.returncode == 2 and bad.stderr.startswith("railvbi: error: --recover"), bad.stderr


def test_an_aborted_log(capsys, recorded, tmp_path):
    """A run that ends with Control ABORT at step 151 (vehicle2 lost): the summary names the
    reason and the participant; verify compares what came before the ABORT."""
    stop_at = 151

    def edit(msgs):
        kept = [
            m
            for m in msgs
            if m["schema"] != "railvbi.v1.Control"
            and step_of(m) <= stop_at
            and not (m["schema"] == "railvbi.v1.Solution" and step_of(m) == stop_at)
        ]
        control = next(m for m in msgs if m["schema"] == "railvbi.v1.Control")
        abort = Control(
            RUN_ID,
            stop_at,
            "interface",
            stop_at * 1e-3,
            kind=Control.Kind.ABORT,
            reason=f"lost participant vehicle2 at step {stop_at}",
            lost_participant="vehicle2",
        )
        return kept + [{**control, "payload": abort.to_bytes(), "log_time": stop_at * 10**6}]

    log = tmp_path / "aborted.mcap"
    rewrite(recorded / "run.mcap", log, edit)
    r = replay(capsys, log)
    assert r.returncode == 0, r.stderr
    assert (
        f"ended: Control ABORT at step {stop_at}: lost participant vehicle2 at step "
        f"{stop_at}; lost participant vehicle2"
    ) in r.stdout
    v = replay(capsys, log, "--verify")
    assert v.returncode == 0, v.stdout + v.stderr
    assert f"verified {len(read_run(log).messages) - 1} messages" in v.stdout
    assert "the log ends early" in v.stdout and "ABORT was not compared" in v.stdout


# -- republish ---------------------------------------------------------------------------------------


class Listener:
    """A Zenoh subscriber in the test process, listening on a loopback port."""

    def __init__(self, key_expr: str):
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.transport = ZenohTransport(make_config("peer", (), [self.endpoint]))
        self.lock = threading.Lock()
        self.samples: list[tuple[str, bytes]] = []
        self.sub = self.transport.session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes()))

    def count(self) -> int:
        with self.lock:
            return len(self.samples)

    def wait_for(self, n: int, timeout: float) -> int:
        deadline = time.monotonic() + timeout
        while self.count() < n and time.monotonic() < deadline:
            time.sleep(0.02)
        return self.count()

    def close(self) -> None:
        self.sub.undeclare()
        self.transport.close()


@pytest.mark.parametrize("prefix,rate", [("replaytest/p1", "4"), (None, "max")])
def test_republish_delivers_every_message(recorded, prefix, rate):
    """Every recorded message arrives, on the recorded key (or with railvbi/<run> replaced by
    --prefix), in order per key, with its recorded payload."""
    log = read_run(recorded / "run.mcap")
    listener = Listener(f"{prefix or 'railvbi'}/**")
    proc = None
    try:
        cmd = [
            sys.executable,
            "-m",
            "railvbi.cli",
            "replay",
            str(recorded / "run.mcap"),
            "--republish",
            "--connect",
            listener.endpoint,
            "--rate",
            rate,
            "--wait-subscribers",
            "60",  # returns as soon as every key has the listener
        ]
        cmd += ["--prefix", prefix] if prefix else []
        proc = subprocess.Popen(
            cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        out, err = proc.communicate(timeout=180)
        assert proc.returncode == 0, err
        assert listener.wait_for(len(log.messages), timeout=60) == len(log.messages)
        assert f"republished {len(log.messages)} messages on {len(counts_by_topic(log))} keys" in out
        if rate == "4":
            seconds = float(out.split(" in ")[1].split(" s")[0])
            assert seconds >= 0.9 * (N_STEPS + 1) * 1e-3 / 4  # paced by the log times
    finally:
        if proc is not None:
            end(proc)
        listener.close()
    expected: dict[str, list[bytes]] = {}
    for m in log.messages:
        key = m.topic.replace(f"railvbi/{RUN_ID}", prefix, 1) if prefix else m.topic
        expected.setdefault(key, []).append(m.payload)
    got: dict[str, list[bytes]] = {}
    for key, payload in listener.samples:
        got.setdefault(key, []).append(payload)
    assert got == expected


def test_republish_stops_cleanly_on_ctrl_c(recorded):
    """SIGINT in the middle of a slow republish: exit 130, a line saying how far it got."""
    listener = Listener("railvbi/**")
    proc = None
    try:
        # SIGINT back to its default, in case this test runs where it is ignored (a background job)
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "railvbi.cli",
                "replay",
                str(recorded / "run.mcap"),
                "--republish",
                "--connect",
                listener.endpoint,
                "--rate",
                "0.05",
                "--wait-subscribers",
                "60",  # returns as soon as every key has the listener
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
        assert listener.wait_for(1, timeout=120) >= 1
        time.sleep(0.3)
        os.kill(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 130, out + err
        assert "interrupted: republished" in err and "Traceback" not in err
    finally:
        if proc is not None:
            end(proc)
        listener.close()


# -- bad input ---------------------------------------------------------------------------------------


def _no_railvbi_metadata(path: Path) -> None:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        ch = w.register_channel("/other", "json", w.register_schema("", "", b""))
        w.add_message(ch, 0, b"{}", 0)
        w.finish()


@pytest.mark.parametrize("kind", ["missing", "directory", "empty", "text", "no-metadata"])
def test_bad_files_exit_2_with_one_line_naming_the_file(capsys, tmp_path, kind):
    """Missing, a folder, empty, not MCAP, an MCAP file of another program: exit 2, one line."""
    path = tmp_path / "bad.mcap"
    if kind == "directory":
        path.mkdir()
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "text":
        path.write_text("histories, not a log\n")
    elif kind == "no-metadata":
        _no_railvbi_metadata(path)
    r = replay(capsys, path)
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"railvbi: error: {path}"), r.stderr


@pytest.mark.parametrize(
    "args", [["--rate", "2"], ["--republish", "--rate", "-1"], ["--republish", "--prefix", "a/*"]]
)
def test_bad_options_exit_2(capsys, recorded, args):
    """Republish options without --republish, a negative rate, a wildcard prefix: exit 2."""
    r = replay(capsys, recorded / "run.mcap", *args)
    assert r.returncode == 2 and r.stderr.startswith("railvbi: error: "), r.stderr


def test_the_command_line_reports_a_bad_file_in_one_line(tmp_path):
    """End to end (a real ``railvbi`` process): a file that is not MCAP, exit 2, no traceback."""
    path = tmp_path / "notes.mcap"
    path.write_text("not a log\n")
    r = cli("replay", path, "--verify")
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr == f"railvbi: error: {path}: not an MCAP file (bad magic)\n"


def test_a_log_of_the_previous_schema_version_is_refused_by_name(capsys, recorded, tmp_path):
    """A run file whose messages carry schema version 2 (as railvbi wrote them before the creep
    forces became interface unknowns, schema 3): `railvbi replay` (summary, --export, --verify)
    exits 2 with one line naming the file and both versions, nothing written."""
    from railvbi.distributed.messages import protobuf_class

    def edit(msgs):
        for m in msgs:
            pb = protobuf_class(m["schema"]).FromString(m["payload"])
            if pb.HasField("header"):
                pb.header.schema_version = 2
                m["payload"] = pb.SerializeToString()
        return msgs

    old = tmp_path / "v2.mcap"
    rewrite(recorded / "run.mcap", old, edit)
    for extra in ((), ("--export", tmp_path / "out"), ("--verify",)):
        r = replay(capsys, old, *extra)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1, r.stderr
        assert "v2.mcap" in lines[0] and "schema version 2" in lines[0] and "version 3" in lines[0]
    assert not (tmp_path / "out").exists()
