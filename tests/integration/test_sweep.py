"""`railvbi sweep`: the same table with --jobs 1, --jobs 2 and on a Dask LocalCluster; an interrupted
sweep resumed gives the same table; bad input exits 2."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from railvbi.cli import main
from railvbi.sweeps.execute import run_sweep
from railvbi.sweeps.grid import parse_speeds

SCENARIO = """
[run]
dt = 0.004
speed = 50.0
integrator = "newmark"
[bridge]
spans = [15.0]
EI = 1e10
mass = 15000.0
elements_per_span = 6
[bridge.damping]
kind = "modal"
ratio = 0.01
[output]
monitors = [7.5, 3.75]
"""
TRAINS = ["HSLM-A1", "HSLM-A9"]
SPEEDS = "150:250:25"


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    path = tmp_path_factory.mktemp("sweep") / "s.toml"
    path.write_text(SCENARIO)
    return path


@pytest.fixture(scope="module")
def reference(scenario, tmp_path_factory):
    """The uninterrupted sweep in one process: its envelopes.csv bytes."""
    out = tmp_path_factory.mktemp("ref")
    res = run_sweep(scenario, out, TRAINS, parse_speeds(SPEEDS), report=False)
    assert len(res.rows) == 10 and res.ran == 10
    return (out / "envelopes.csv").read_bytes()


def test_jobs_2_gives_the_same_table_as_jobs_1(scenario, reference, tmp_path):
    """`railvbi sweep --jobs 2` (this process and a spawned worker): envelopes.csv byte-identical to
    --jobs 1; the report (HTML and PDF), the whole-deck plot and one plot per monitor are
    written."""
    out = tmp_path / "j2"
    argv = ["sweep", str(scenario), "--out", str(out), "--trains", ",".join(TRAINS)]
    assert main([*argv, "--speeds", SPEEDS, "--jobs", "2"]) == 0
    assert (out / "envelopes.csv").read_bytes() == reference
    assert (out / "report.html").read_text().count("data:image/png;base64,") == 3
    assert (out / "report.pdf").read_bytes().startswith(b"%PDF")
    plots = sorted(p.name for p in (out / "plots").iterdir())
    assert plots == ["deck.png", "monitor-3.75.png", "monitor-7.5.png"]


def test_the_cli_with_forked_workers_gives_the_same_table_and_report(scenario, reference, tmp_path):
    """`railvbi sweep --jobs 2` as a user runs it (a fresh process: its worker forked,
    railvbi.sweeps.threads.start_method): the same table as --jobs 1; the plots drawn by the
    worker (sent back as PNG) byte-identical to those one process draws; the PDF holds the
    statement in the viewer's Courier (nothing embedded) and one image per plot
    (railvbi.sweeps.pdf)."""
    one, two = tmp_path / "j1", tmp_path / "j2"
    run_sweep(scenario, one, TRAINS, parse_speeds(SPEEDS))
    cmd = [sys.executable, "-m", "railvbi", "sweep", str(scenario), "--out", str(two)]
    cmd += ["--trains", ",".join(TRAINS), "--speeds", SPEEDS, "--jobs", "2"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert (two / "envelopes.csv").read_bytes() == reference
    for name in ("deck.png", "monitor-3.75.png", "monitor-7.5.png"):
        assert (two / "plots" / name).read_bytes() == (one / "plots" / name).read_bytes(), name
    pdf = (two / "report.pdf").read_bytes()
    assert b"/BaseFont /Courier" in pdf and b"/FontFile" not in pdf
    assert pdf.count(b"/Subtype /Image") == 3
    assert len(pdf) > 0.5 * len((one / "report.pdf").read_bytes())


def test_a_statement_outside_courier_falls_back_to_matplotlibs_pdf(scenario, tmp_path):
    """A scenario named in Cyrillic: its name is on the statement page, which Courier's encoding
    cannot show; report.pdf is then matplotlib's, with its font embedded, and still one image
    per plot."""
    path = tmp_path / "мост.toml"
    path.write_text(scenario.read_text())
    out = tmp_path / "out"
    run_sweep(path, out, TRAINS[:1], parse_speeds("150,200"))
    pdf = (out / "report.pdf").read_bytes()
    assert pdf.startswith(b"%PDF") and b"DejaVuSansMono" in pdf and b"/Courier" not in pdf
    assert pdf.count(b"/Subtype /Image") == 3


def test_interrupted_then_resumed_gives_the_same_table(scenario, reference, tmp_path):
    """Stopped after 3 analyses (Ctrl-C in the progress callback) and with a torn last line in the
    log, the resumed sweep runs only the 7 missing analyses and writes the same table."""
    out = tmp_path / "r"
    calls = []

    def stop_after_three(done, total):
        calls.append(done)
        if done == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(scenario, out, TRAINS, parse_speeds(SPEEDS), progress=stop_after_three)
    assert not (out / "envelopes.csv").exists()
    log = out / "analyses.jsonl"
    assert len(log.read_text().splitlines()) == 3
    with log.open("a") as fh:
        fh.write('{"key": "HSLM-A9@250", "row": {"tr')  # a write cut short
    res = run_sweep(scenario, out, TRAINS, parse_speeds(SPEEDS), report=False)
    assert res.ran == 7
    assert (out / "envelopes.csv").read_bytes() == reference
    assert len(log.read_text().splitlines()) == 10


def test_sigint_stops_a_parallel_sweep_with_status_130_and_it_resumes(scenario, reference, tmp_path):
    """A real SIGINT to `railvbi sweep --jobs 2` after the first analysis: exit 130, the finished ones
    kept; running it again completes the same table."""
    out = tmp_path / "s"
    cmd = [sys.executable, "-m", "railvbi.cli", "sweep", str(scenario), "--out", str(out)]
    cmd += ["--trains", ",".join(TRAINS), "--speeds", SPEEDS, "--jobs", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        log = out / "analyses.jsonl"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if log.exists() and len(log.read_text().splitlines()) >= 1:
                break
            if proc.poll() is not None:
                break
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "railvbi: interrupted"
    n_done = len((out / "analyses.jsonl").read_text().splitlines())
    assert n_done >= 1, "no analysis had finished when the sweep was interrupted"
    assert n_done < len(TRAINS) * 5, f"all {n_done} analyses finished before the interrupt"
    res = run_sweep(scenario, out, TRAINS, parse_speeds(SPEEDS), report=False)
    assert res.ran == 10 - n_done
    assert (out / "envelopes.csv").read_bytes() == reference


def test_dask_local_cluster_gives_the_same_table(scenario, reference, tmp_path):
    """The sweep on a Dask distributed LocalCluster of two worker processes: the same table."""
    pytest.importorskip("distributed", reason="the optional extra railvbi[dask] (test extra too)")
    out = tmp_path / "dask"
    run_sweep(scenario, out, TRAINS, parse_speeds(SPEEDS), dask="local", jobs=2, report=False)
    assert (out / "envelopes.csv").read_bytes() == reference


def test_a_different_sweep_in_the_same_folder_is_refused(scenario, tmp_path, capsys):
    """Resuming with other speeds into a folder that holds a sweep: exit 2 naming what differs;
    --restart starts afresh."""
    out = tmp_path / "x"
    base = ["sweep", str(scenario), "--out", str(out), "--trains", "HSLM-A1"]
    assert main([*base, "--speeds", "200"]) == 0
    capsys.readouterr()
    assert main([*base, "--speeds", "210"]) == 2
    err = capsys.readouterr().err
    lines = [x for x in err.strip().splitlines() if not x.startswith("railvbi: warning: ")]
    assert "speeds_kmh" in err and len(lines) == 1  # (warnings: its dt is coarser than the rule)
    assert main([*base, "--speeds", "210", "--restart"]) == 0
    rows = json.loads((out / "envelopes.json").read_text())["rows"]
    assert [r["speed_kmh"] for r in rows] == [210.0]


@pytest.mark.parametrize(
    "args,word",
    [
        (["--speeds", "300:200:5"], "--speeds"),
        (["--speeds", "abc"], "--speeds"),
        (["--speeds", "0,100"], "--speeds"),
        (["--speeds", "200", "--trains", "HSLM-Z"], "--trains"),
        (["--speeds", "200", "--jobs", "0"], "--jobs"),
        # 1000 spawned workers (each importing numpy and scipy) filled the memory
        (["--speeds", "200", "--jobs", str(4 * (os.cpu_count() or 1) + 1)], "only add memory"),
        (["--speeds", "200", "--engine", "magic"], "--engine"),
        (["--speeds", "200", "--model", "car2d"], "train.model"),
    ],
)
def test_bad_sweep_input_exits_2_with_one_line(scenario, tmp_path, capsys, args, word):
    """Bad options: exit 2, one line naming the option or key."""
    argv = ["sweep", str(scenario), "--out", str(tmp_path / "o")]
    if "--trains" not in args:
        argv += ["--trains", "HSLM-A1"]
    assert main(argv + args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and word in err, err


@pytest.mark.parametrize("engine", ["step", "fast"])
def test_sweep_runs_the_checks_of_a_run_first(scenario, tmp_path, capsys, engine):
    """The checks before a run apply to a sweep: a step too coarse for the element length at
    the fastest speed is warned of once (the sweep runs), and with --strict it is an error
    (exit 2, one line) before anything is written. (0.35 m per step over 0.25 m elements; a
    step that cannot resolve the peaks at all is refused: tests/unit/test_input_holes.py.)"""
    base = ["sweep", str(scenario), "--trains", "HSLM-A1", "--speeds", "150,250"]
    base += ["--engine", engine, "--set", "run.dt=0.005", "--set", "bridge.elements_per_span=60"]
    assert main([*base, "--out", str(tmp_path / "warned")]) == 0
    err = capsys.readouterr().err
    coarse = [line for line in err.splitlines() if "run.dt:" in line and "per step" in line]
    assert coarse and len(coarse) == len(set(coarse)), err
    assert all(line.startswith("railvbi: warning: ") for line in coarse)
    assert (tmp_path / "warned" / "envelopes.csv").is_file()
    assert main([*base, "--out", str(tmp_path / "strict"), "--strict"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "run.dt:" in err and "[--strict]" in err, err
    assert not (tmp_path / "strict").exists()


def test_scenario_with_vehicles_is_refused(tmp_path, capsys):
    """A sweep takes its trains from --trains: a scenario with [[vehicles]] exits 2."""
    path = tmp_path / "v.toml"
    path.write_text(SCENARIO + '[[vehicles]]\nkind = "moving_force"\nload = 1.0\n')
    argv = ["sweep", str(path), "--out", str(tmp_path / "o"), "--trains", "HSLM-A1", "--speeds", "200"]
    assert main(argv) == 2
    assert "vehicles" in capsys.readouterr().err


def test_static_companion_matches_the_closed_form_influence_line(scenario, tmp_path):
    """uz_stat at mid-span of the 15 m beam under HSLM-A1: the maximum over train positions of
    sum_k P_k x (influence line P b (3L^2 - 4b^2) / 48 EI), evaluated here on a 1 mm grid."""
    import numpy as np
    from reference.closed_forms import midspan_static_influence

    from railvbi.scenario import trainsets

    res = run_sweep(scenario, tmp_path / "st", ["HSLM-A1"], (200.0,), report=False)
    comp = trainsets.composition("HSLM-A1")
    L = 15.0
    offsets = np.array(comp.axle_offsets)
    best = 0.0
    for s in np.arange(0.0, L + offsets[-1], 0.001):
        x = s - offsets
        on = (x >= 0) & (x <= L)
        best = max(best, float(midspan_static_influence(x[on], 170e3, L, 1e10).sum()))
    assert res.rows[0]["uz_stat@7.5"] == pytest.approx(best, rel=1e-4)


def test_interaction_sweep_reports_comfort_and_wheel_forces(scenario, tmp_path):
    """--model interaction (HSLM per-axle sprung masses): car-body peak with its EN 1990 level,
    wheel-force ratios around 1; --histories writes each analysis's histories."""
    out = tmp_path / "int"
    argv = ["sweep", str(scenario), "--out", str(out), "--trains", "HSLM-A9", "--speeds", "160"]
    argv += ["--model", "interaction", "--histories", "--set", "run.integrator=generalized-alpha"]
    assert main(argv) == 0
    (row,) = json.loads((out / "envelopes.json").read_text())["rows"]
    assert row["model"] == "sprung_mass"
    assert row["comfort"] in ("very good", "good", "acceptable", "beyond acceptable")
    assert row["carbody_az_max"] > 0
    assert row["wheel_force_ratio_min"] < 1.0 < row["wheel_force_ratio_max"]
    assert (out / "plots" / "vehicles.png").is_file()
    assert (out / "histories" / "HSLM-A9@160kmh" / "histories.csv").is_file()


def test_fast_engine_table_matches_the_step_by_step_engine(tmp_path):
    """`--engine fast` (exact modal superposition of the moving forces) gives the step-by-step
    engine's envelopes: peak displacement within 0.5% and peak EN-filtered acceleration within 1%
    at every speed and monitor. Both at dt 0.25 ms: the step engine's own time-step error on the
    filtered acceleration of this 15 m span is 1.1% at 0.5 ms and 0.2% at 0.25 ms (measured against
    0.125 ms), while the fast engine is converged to 0.05% at 1 ms already."""
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO.replace("dt = 0.004", "dt = 0.00025"))
    speeds = parse_speeds("150:250:50")
    rows = {}
    for engine in ("step", "fast"):
        res = run_sweep(path, tmp_path / engine, ["HSLM-A1"], speeds, engine=engine, report=False)
        rows[engine] = {r["speed_kmh"]: r for r in res.rows}
    assert sorted(rows["fast"]) == sorted(rows["step"]) and len(rows["fast"]) == 3
    for v, step in rows["step"].items():
        fast = rows["fast"][v]
        for mon in ("7.5", "3.75"):
            u_s, u_f = step[f"uz_max@{mon}"], fast[f"uz_max@{mon}"]
            a_s, a_f = step[f"az_filt_max@{mon}"], fast[f"az_filt_max@{mon}"]
            assert abs(u_f - u_s) <= 5e-3 * u_s, (v, mon, u_s, u_f)
            assert abs(a_f - a_s) <= 1e-2 * a_s, (v, mon, a_s, a_f)


def test_fast_engine_interaction_table_equals_the_step_engine(tmp_path):
    """`--engine fast` on an interaction model (HSLM sprung masses with wheel mass, generalized-
    alpha): the compiled llm loop gives the step engine's envelopes, every number to 1e-9
    relative (the same equations; tests/verification/test_fast_interaction.py compares the
    histories)."""
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO.replace('integrator = "newmark"', 'integrator = "generalized-alpha"'))
    rows = {}
    for engine in ("step", "fast"):
        res = run_sweep(
            path,
            tmp_path / engine,
            ["HSLM-A1"],
            (180.0, 250.0),
            model="interaction",
            engine=engine,
            report=False,
        )
        rows[engine] = res.rows
    assert len(rows["fast"]) == 2
    for step, fast in zip(rows["step"], rows["fast"], strict=True):
        assert step.keys() == fast.keys()
        for key, value in step.items():
            if isinstance(value, float):
                assert fast[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
            else:
                assert fast[key] == value, key


def test_fast_engine_refuses_interaction_without_numba(tmp_path, monkeypatch, capsys):
    """Without numba the fast engine refuses an interaction train before any analysis: one line
    naming the extra to install, exit 2 (moving forces still run: they need no numba)."""
    from railvbi.fast import interaction

    monkeypatch.setattr(interaction, "HAVE_NUMBA", False)
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    argv = ["sweep", str(path), "--out", str(tmp_path / "o"), "--trains", "HSLM-A1"]
    stable = ["--set", "run.integrator=generalized-alpha"]  # (Newmark with wheels: refused first)
    assert main([*argv, "--speeds", "200", "--model", "interaction", "--engine", "fast", *stable]) == 2
    err = capsys.readouterr().err
    assert "railvbi[fast]" in err and "Traceback" not in err
    assert not (tmp_path / "o" / "analyses.jsonl").exists()
    assert main([*argv, "--speeds", "200", "--engine", "fast", "--out", str(tmp_path / "mf")]) == 0


def test_a_diverging_analysis_in_a_worker_fails_the_sweep_with_its_message(tmp_path, capsys):
    """With --jobs 2, an analysis that blows up in a worker (sprung masses with wheel mass under
    Newmark, the unstable case) ends the sweep at once with exit 1 and the analysis' own message;
    it used to leave the pool's result thread failing to unpickle StateDiverged and the sweep
    waiting for --analysis-timeout."""
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    argv = ["sweep", str(path), "--out", str(tmp_path / "o"), "--trains", "HSLM-A1"]
    argv += ["--speeds", "200,210", "--model", "interaction", "--jobs", "2", "--force"]
    t0 = time.perf_counter()  # (--force: Newmark with wheel masses is refused before it runs)
    assert main([*argv, "--analysis-timeout", "300"]) == 1
    assert time.perf_counter() - t0 < 120
    err = capsys.readouterr().err
    assert "blew up" in err and "newmark" in err and "Traceback" not in err


class _Stop(Exception):
    """An interruption inside an analysis (a kill, as far as the sweep's folder can tell)."""


def test_long_analysis_of_a_sweep_resumes_from_its_own_checkpoint(scenario, tmp_path, monkeypatch):
    """An interaction analysis (HSLM-A9 as sprung masses, about 2200 steps) interrupted at step
    130 with a checkpoint every 50 steps: the resumed sweep continues it from step 100 (its log
    record says so), writes envelopes.csv byte-identical to an uninterrupted sweep, and leaves no
    checkpoint behind."""
    from railvbi.analysis import checkpoint
    from railvbi.analysis import run as run_module

    over = ("run.integrator=generalized-alpha", "run.checkpoint_every=50")
    args = dict(overrides=over, model="interaction", report=False)
    ref = tmp_path / "ref"
    run_sweep(scenario, ref, ["HSLM-A9"], (160.0,), **args)
    real = run_module.run_scenario

    def interrupted(sc, solver=None, progress=None, guard=True, checkpoints=None):
        def stop(step, n):
            if step == 130:
                raise _Stop

        return real(sc, solver, stop, guard, checkpoints)

    out = tmp_path / "out"
    monkeypatch.setattr(run_module, "run_scenario", interrupted)
    with pytest.raises(_Stop):
        run_sweep(scenario, out, ["HSLM-A9"], (160.0,), **args)
    monkeypatch.undo()
    folder = out / "checkpoints" / "HSLM-A9@160kmh"
    assert [s for s, _ in checkpoint.step_folders(folder)] == [100]
    res = run_sweep(scenario, out, ["HSLM-A9"], (160.0,), **args)
    assert res.ran == 1
    (rec,) = [json.loads(line) for line in (out / "analyses.jsonl").read_text().splitlines()]
    assert rec["resumed_from_step"] == 100
    assert (out / "envelopes.csv").read_bytes() == (ref / "envelopes.csv").read_bytes()
    assert not (out / "checkpoints").exists()


def test_sweep_of_the_real_trains(scenario, tmp_path, capsys):
    """`--trains real` runs ICE3, AVE-S103, ICE2 and TALGO-AV at every speed (the Python API gives
    the same table); `--model interaction` is refused before any analysis (ICE2 has none), and an
    unknown name among them is refused as before: exit 2, one line."""
    import railvbi

    out = tmp_path / "real"
    argv = ["sweep", str(scenario), "--out", str(out), "--trains", "real", "--speeds", "200,250"]
    assert main(argv) == 0
    rows = json.loads((out / "envelopes.json").read_text())["rows"]
    trains = ["ICE3", "AVE-S103", "ICE2", "TALGO-AV"]
    assert [(r["train"], r["speed_kmh"]) for r in rows] == [(t, v) for t in trains for v in (200, 250)]
    az = {(r["train"], r["speed_kmh"]): r["az_filt_max"] for r in rows}
    assert len(set(az.values())) == len(az)  # four different trains
    capsys.readouterr()
    with pytest.warns(railvbi.RailvbiWarning):
        api = railvbi.sweep(scenario, "real", [200, 250])
    assert [(r["train"], r["speed_kmh"], r["az_filt_max"]) for r in api.rows] == [
        (r["train"], r["speed_kmh"], r["az_filt_max"]) for r in rows
    ]
    for extra, word in (
        (["--model", "interaction"], "ICE2 has no interaction model"),
        (["--trains", "real,HSLM-Z"], "--trains: unknown train 'HSLM-Z'"),
    ):
        bad = ["sweep", str(scenario), "--out", str(tmp_path / "bad"), "--trains", "real"]
        assert main([*bad, "--speeds", "200", *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and word in err, err
        assert not (tmp_path / "bad").exists()
