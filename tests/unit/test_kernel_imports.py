"""Numerical kernels import neither the transport (zenoh) nor the recorder (mcap)."""

import subprocess
import sys

KERNELS = [
    "railvbi.numerics.integrator",
    "railvbi.track.irregularity",
    "railvbi.vehicle.train",
    "railvbi.scenario",
    "railvbi.analysis.run",
    "railvbi.bridge.beam",
    "railvbi.bridge.solver",
    "railvbi.bridge.track_line",
    "railvbi.bridge.imported",
    "railvbi.vehicle.models",
    "railvbi.vehicle.solver",
    "railvbi.interface.llm",
    "railvbi.interface.coordinator",
    "railvbi.interface.baselines",
    "railvbi.fast.moving_forces",
    "railvbi.fast.interaction",
    "railvbi.standards.en1991",
    "railvbi.scenario.trainsets",
    "railvbi.sweeps.execute",
]


def test_kernels_import_with_zenoh_and_mcap_blocked():
    """Importing every kernel module succeeds with `zenoh` and `mcap` made unimportable."""
    code = (
        "import sys; sys.modules['zenoh'] = None; sys.modules['mcap'] = None\n"
        + "".join(f"import {m}\n" for m in KERNELS)
        + "assert 'zenoh' not in [m for m in sys.modules if sys.modules[m] is not None]\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
