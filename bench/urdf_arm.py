"""Derive time of a 7-joint URDF arm (xArm7 of example-robot-data) mounted under a TOML base.

``python -m bench.urdf_arm`` derives it ``--reps`` times and writes ``bench/results/urdf_arm.json``
and ``bench/results/urdf_arm.md``, which ``python -m bench`` puts into BENCHMARKS.md. Wall time
and the CPU time of the derive processes are both reported: on a shared machine the wall time
includes waiting for a core, the CPU time does not. Target: <= 20 s.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
ARM = "xarm_description/urdf/xarm7.urdf"
TOML = """name = "xarm7_mounted"
[base]
mass = 3.0
inertia = [0.05, 0.05, 0.08]
com = [0.0, 0.0, 0.01]
[arm]
urdf = "xarm7.urdf"
mount_xyz = [0.0, 0.0, -0.05]
mount_rpy = [3.141592653589793, 0.0, 0.0]
"""


def run(reps: int = 3, log=print) -> dict:
    from example_robot_data.robots_loader import getModelPath

    urdf = Path(getModelPath(ARM)) / ARM
    walls, cpus = [], []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        shutil.copyfile(urdf, tmp / "xarm7.urdf")
        (tmp / "xarm7_mounted.toml").write_text(TOML)
        for _ in range(reps):
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "derive", str(tmp / "xarm7_mounted.toml"), "--out", str(tmp / "out"), "--quiet"],
                           check=True, cwd=ROOT)
            walls.append(time.perf_counter() - t)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
            log(f"xarm7 derive: {walls[-1]:.1f} s wall, {cpus[-1]:.1f} s CPU")
        n = json.loads((tmp / "out" / "xarm7_mounted" / "MANIFEST.json").read_text())["n_joints"]
    return {"urdf": ARM, "n_joints": n, "wall_s": walls, "cpu_s": cpus, "loadavg": [round(x, 2) for x in os.getloadavg()]}


def markdown(r: dict) -> str:
    w, c = r["wall_s"], r["cpu_s"]
    return (f"`python -m derive` of example-robot-data's `{r['urdf']}` ({r['n_joints']} joints) mounted under a TOML base "
            f"(`[arm]`), {len(w)} runs: wall median {statistics.median(w):.1f} s [{min(w):.1f}, {max(w):.1f}], "
            f"CPU (user + system of the derive processes) median {statistics.median(c):.1f} s [{min(c):.1f}, {max(c):.1f}] "
            f"(target <= 20 s). Load average at the end {r['loadavg']} on 2 cores: the wall time includes waiting for a core. "
            "Slower than the synthetic 7-joint arm above: the URDF's `rpy = 1.5708` (not exactly pi/2) makes every joint "
            "rotation dense, as the file says.")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.urdf_arm", description=__doc__)
    p.add_argument("--reps", type=int, default=3)
    args = p.parse_args(argv)
    r = run(args.reps, log=lambda s: print(s, file=sys.stderr))
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "urdf_arm.json").write_text(json.dumps(r, indent=2) + "\n")
    (RESULTS / "urdf_arm.md").write_text(markdown(r) + "\n")
    print(markdown(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
