"""A bridge of 200,000 DOFs given as matrix files: read, reduced to its lowest modes and run,
without a dense matrix (``[bridge] kind = "matrices"``; docs/guide/bridges.md).

The bridge stands in for a shell model exported from another FE program: a two-span box girder
(2 x 60 m) as a lattice of beam elements, rings of nodes around the box's perimeter every 0.2 m
joined along the span, around the ring and by panel diagonals (6 DOFs per node; supports under
the webs at x = 0, 60 and 120 m). The script builds it with railvbi's frame assembly and writes
K and M (scipy .npz), the DOF map and the node coordinates, as the other program would; then, in
a fresh subprocess per size, it measures:

- read: ``load_scenario`` (the nodes and DOF files, the matrices' headers);
- reduce: ``build_bridge`` (the matrices read, checked: symmetric, no zero stiffness, the track a
  chain with mass; the lowest modes by shift-invert Lanczos on the sparse LU of K + M);
- run: ``railvbi.run`` of a moving-force train on the modal model (which builds the bridge
  again: the stepping alone is given apart),

each with the wall time and the peak resident memory of the process, next to the memory a dense
K alone would take (8 n^2 bytes). Two sizes side by side (``--quick``: 20,000 and 5,000 DOFs).

    python benchmarks/bench_large_matrices.py            # 200,000 and 20,000 DOFs (several minutes)
    python benchmarks/bench_large_matrices.py --quick    # 20,000 and 5,000 DOFs
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import add_common_arguments, environment, table, write_json

RING = 56  # nodes around the box perimeter
MODES = 40


def build_files(n_dof_target: int, folder: Path) -> dict:
    """Write the lattice box girder of about ``n_dof_target`` DOFs as matrix files."""
    import numpy as np
    import scipy.sparse as sp

    from railvbi.bridge.frame3d import Section, build_frame

    stations = max(4, round(n_dof_target / (6 * RING)))
    x = np.linspace(0.0, 120.0, stations)
    # the ring: a 12 m x 4 m rectangle, RING nodes evenly along its perimeter
    per = 2 * (12.0 + 4.0)
    s = np.arange(RING) * per / RING
    ring = []
    for t in s:
        if t < 12.0:
            ring.append((t - 6.0, 0.0))
        elif t < 16.0:
            ring.append((6.0, -(t - 12.0)))
        elif t < 28.0:
            ring.append((6.0 - (t - 16.0), -4.0))
        else:
            ring.append((-6.0, -4.0 + (t - 28.0)))
    ring = np.array(ring)
    nodes = np.array([(xi, y, z) for xi in x for (y, z) in ring])
    idx = np.arange(stations * RING).reshape(stations, RING)
    plate = Section(E=2.1e11, G=8.1e10, rho=7850.0, A=0.012, Iy=4e-5, Iz=4e-5, J=8e-5)
    diag = Section(E=2.1e11, G=8.1e10, rho=7850.0, A=0.004, Iy=1e-5, Iz=1e-5, J=2e-5)
    el, sec = [], []
    for i in range(stations):
        for k in range(RING):
            el.append((idx[i, k], idx[i, (k + 1) % RING]))
            sec.append(0)
            if i + 1 < stations:
                el.append((idx[i, k], idx[i + 1, k]))
                sec.append(0)
                el.append((idx[i, k], idx[i + 1, (k + 1) % RING]))
                sec.append(1)
    track_k = int(np.argmin(np.abs(ring[:, 0]) + np.abs(ring[:, 1])))  # top flange, y = 0
    webs = [int(np.argmin(np.abs(ring[:, 0] - w) + np.abs(ring[:, 1] + 4.0))) for w in (-6.0, 6.0)]
    supports = {}
    for xs in (0.0, 60.0, 120.0):
        i = int(np.argmin(np.abs(x - xs)))
        for k in webs:
            supports[int(idx[i, k])] = "u v w" if xs == 0.0 else "v w"
    frame = build_frame(nodes, el, (plate, diag), supports, section_index=sec)
    n = frame.n_dof
    sp.save_npz(folder / "K.npz", frame.K)
    sp.save_npz(folder / "M.npz", frame.M)
    names = "u v w rx ry rz".split()
    owner = {
        int(frame.dof_map[i, k]): (i, names[k])
        for i in range(len(nodes))
        for k in range(6)
        if frame.dof_map[i, k] >= 0
    }
    with (folder / "dofs.csv").open("w") as f:
        f.write("node,dof\n")
        f.writelines(f"{owner[r][0]},{owner[r][1]}\n" for r in range(n))
    with (folder / "nodes.csv").open("w") as f:
        f.write("node,x,y,z\n")
        f.writelines(f"{i},{p[0]!r},{p[1]!r},{p[2]!r}\n" for i, p in enumerate(nodes.tolist()))
    track = [int(idx[i, track_k]) for i in range(stations)]
    scenario = {
        "run": {"dt": 0.002, "speed": 80.0, "duration": 0.5},
        "bridge": {
            "kind": "matrices",
            "stiffness": "K.npz",
            "mass": "M.npz",
            "dofs": "dofs.csv",
            "nodes": "nodes.csv",
            "track": track,
            "modal_modes": MODES,
            "damping": {"kind": "modal", "ratio": 0.01},
        },
        "vehicles": [
            {"kind": "moving_force", "load": 1.7e5, "repeat": 8, "spacing": 12.5, "position": 0.0}
        ],
        "output": {"monitors": [30.0, 60.0, 90.0]},
    }
    (folder / "scenario.json").write_text(json.dumps(scenario))
    return {"n_dof": n, "nnz_K": int(frame.K.nnz), "stations": stations}


CHILD = """
import json, sys, time
import railvbi
folder = sys.argv[1]
out = {}
def peak_mb():  # VmHWM: this process image's own peak (ru_maxrss would carry the parent's over fork)
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return float(line.split()[1]) / 1024
    return float("nan")
def mark(name, t0):
    out[name + "_s"] = time.perf_counter() - t0
    out[name + "_rss_mb"] = peak_mb()
t0 = time.perf_counter()
sc = railvbi.load_scenario(json.load(open(folder + "/scenario.json")), base_dir=folder)
mark("read", t0)
t0 = time.perf_counter()
model = sc.build_bridge()
mark("reduce", t0)
out["f1_hz"] = float(model.omega[0] / 6.283185307179586)
t0 = time.perf_counter()
res = railvbi.run(sc)
mark("run", t0)
out["uz_max_mm"] = 1e3 * float(abs(res["bridge.uz@60.0"]).max())
out["steps"] = int(res.t.size - 1)
out["stepping_s"] = res.summary["time_per_step_us"] * out["steps"] * 1e-6
print(json.dumps(out))
"""


def measure(folder: Path) -> dict:
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(folder)], capture_output=True, text=True, timeout=3600
    )
    if proc.returncode != 0:
        raise SystemExit(f"the measured run failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_common_arguments(p, "20,000 and 5,000 DOFs instead of 200,000 and 20,000")
    args = p.parse_args(argv)
    sizes = (20_000, 5_000) if args.quick else (200_000, 20_000)
    rows, results = [], {}
    for target in sizes:
        with tempfile.TemporaryDirectory(prefix="railvbi-large-") as tmp:
            folder = Path(tmp)
            t0 = time.perf_counter()
            info = build_files(target, folder)
            info["write_s"] = time.perf_counter() - t0
            info.update(measure(folder))
        n = info["n_dof"]
        info["dense_K_gb"] = 8.0 * n * n / 1e9
        results[n] = info
        rows.append(
            [
                f"{n:,}",
                f"{info['nnz_K']:,}",
                f"{info['read_s']:.2f}",
                f"{info['reduce_s']:.1f}",
                f"{info['run_s']:.1f}",
                f"{info['stepping_s']:.2f}",
                f"{info['run_rss_mb']:.0f}",
                f"{info['dense_K_gb']:.3g}",
                f"{info['f1_hz']:.3f}",
            ]
        )
    print(f"A lattice box girder as matrix files, {MODES} modes, a moving-force train over 0.5 s")
    print(
        table(
            [
                "DOFs",
                "nnz(K)",
                "read [s]",
                "reduce [s]",
                "run [s]",
                "steps [s]",
                "peak RSS [MB]",
                "dense K [GB]",
                "f1 [Hz]",
            ],
            rows,
        )
    )
    big, small = (results[k] for k in sorted(results, reverse=True))
    memory = big["run_rss_mb"] / small["run_rss_mb"]
    print(
        f"ratio large/small: DOFs {big['n_dof'] / small['n_dof']:.1f}, reduce time "
        f"{big['reduce_s'] / small['reduce_s']:.1f}, peak memory {memory:.1f}"
    )
    dense = big["run_rss_mb"] / 1e3 / big["dense_K_gb"]
    print(f"peak memory / dense K: {dense:.2g} at {big['n_dof']:,} DOFs")
    write_json(
        args.json,
        {
            "environment": environment(),
            "results": results,
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
