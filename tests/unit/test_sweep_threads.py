"""How a sweep's workers start (railvbi.sweeps.threads.start_method): forked only where a forked
worker has what a spawned one would (Linux, one thread here, the BLAS variables set before
numpy was loaded), spawned otherwise; and the BLAS variables a sweep sets."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

from railvbi.sweeps import threads


@pytest.fixture
def clean_blas(monkeypatch):
    for k in threads.BLAS_VARIABLES:
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setattr(threads, "_SET_BEFORE_NUMPY", [])


def test_the_python_api_gets_spawned_workers(clean_blas):
    """numpy is loaded in this process (the caller's threads): spawn, even with the variables
    set afterwards."""
    assert "numpy" in sys.modules
    assert threads.start_method("fast", 2) == "spawn"
    threads.apply_thread_environment("fast", 2)
    assert all(os.environ[k] == "1" for k in threads.BLAS_VARIABLES)
    assert threads._SET_BEFORE_NUMPY == []  # (numpy was already loaded: not noted)
    assert threads.start_method("fast", 2) == "spawn"


@pytest.mark.skipif(sys.platform != "linux", reason="fork is used on Linux only")
def test_fork_when_the_variables_were_set_before_numpy_and_one_thread_runs(clean_blas, monkeypatch):
    monkeypatch.setattr(threads, "_SET_BEFORE_NUMPY", [("fast", 2)])
    for k in threads.BLAS_VARIABLES:
        monkeypatch.setenv(k, "1")
    monkeypatch.setattr(threading, "active_count", lambda: 1)  # (the suite's own threads aside)
    assert threads.start_method("fast", 2) == "fork"
    assert threads.start_method("step", 2) == "spawn"  # (set for another sweep)
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert threads.start_method("fast", 2) == "spawn"  # (a variable missing)


def test_spawn_while_another_thread_runs(clean_blas, monkeypatch):
    monkeypatch.setattr(threads, "_SET_BEFORE_NUMPY", [("fast", 2)])
    for k in threads.BLAS_VARIABLES:
        monkeypatch.setenv(k, "1")
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, args=(30,), daemon=True)
    t.start()
    try:
        assert threads.start_method("fast", 2) == "spawn"
    finally:
        stop.set()
        t.join(timeout=5)


@pytest.mark.skipif(sys.platform != "linux", reason="fork is used on Linux only")
def test_the_cli_sets_the_variables_before_numpy():
    """What `railvbi sweep` does first (cli/sweep.py): in a fresh interpreter, the variables are set
    before numpy is loaded, so its workers are forked."""
    code = (
        "import os, sys\n"
        "from railvbi.sweeps import threads\n"
        "assert 'numpy' not in sys.modules, 'numpy loaded by the import of threads'\n"
        "threads.apply_thread_environment('fast', 2)\n"
        "import numpy\n"
        "print(threads.start_method('fast', 2))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in threads.BLAS_VARIABLES}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "fork"
