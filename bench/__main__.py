"""``make bench`` = ``python -m bench``: run every benchmark, write bench/results/*.json and BENCHMARKS.md."""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from . import derive_scaling

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
BENCH_MODEL = ROOT / "src" / "amv_codegen" / "models" / "pelican_2dof.toml"


def derive_wall_time(reps: int = 5) -> list[float]:
    times = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(reps):
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "derive", str(BENCH_MODEL), "--out", tmp, "--quiet"], check=True, cwd=ROOT)
            times.append(time.perf_counter() - t)
    return times


def sim_wall_time(reps: int = 5) -> dict:
    """The paper's 120 s scenario, in process, per backend available."""
    from amv_codegen import sim

    out = {}
    import inspect

    backends = ["c", "python"] if "backend" in inspect.signature(sim.run).parameters else [None]
    for b in backends:
        times = []
        n = reps if b != "python" else 1
        for _ in range(n):
            kw = {} if b is None else {"backend": b}
            t = time.perf_counter()
            sim.run(**kw)
            times.append(time.perf_counter() - t)
        out[b or "default"] = times
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    p.add_argument("--max-joints", type=int, default=7, help="largest arm in the cost-growth table (default 7)")
    p.add_argument("--skip-sim", action="store_true", help="skip the closed-loop simulation timing")
    args = p.parse_args(argv)
    RESULTS.mkdir(parents=True, exist_ok=True)
    machine = {"python": platform.python_version(), "machine": platform.machine(), "processor": platform.processor(), "cflags": "-O3 -fPIC -shared -std=c99"}

    print("derive wall time (benchmark model) ...", file=sys.stderr)
    dt = derive_wall_time()
    print("cost growth, arms of 0..%d joints ..." % args.max_joints, file=sys.stderr)
    rows = derive_scaling.run(args.max_joints, log=lambda s: print(s, file=sys.stderr))
    sim_times = {} if args.skip_sim else sim_wall_time()
    results = {"machine": machine, "derive_wall_s": dt, "scaling": rows, "sim_wall_s": sim_times}
    (RESULTS / "bench.json").write_text(json.dumps(results, indent=2) + "\n")

    md = [
        "# Benchmarks",
        "",
        "Produced by `make bench` (`python -m bench`); raw numbers in `bench/results/bench.json`.",
        f"Machine: 2 cores, Python {machine['python']}, {machine['machine']}; generated C compiled with `cc {machine['cflags']}`.",
        "Medians over the repetitions, spread as [min, max]; comparisons are interleaved in the same run.",
        "",
        "## `make derive` on the benchmark (pelican_2dof)",
        "",
        f"Wall time of `python -m derive` (process start included), {len(dt)} runs: median {statistics.median(dt):.2f} s [{min(dt):.2f}, {max(dt):.2f}] (target < 30 s).",
        "",
        "## Cost growth with the number of joints",
        "",
        "Synthetic arms (`bench/arms.py`: revolute joints, axes cycling y, x, z). `ops` are arithmetic operations of the",
        "generated CasADi functions (MANIFEST.json). `fd` = forward dynamics (RNEA bias + unrolled LDL^T of A);",
        "per-call times include the ctypes call from Python; `pin.aba` is Pinocchio's articulated-body algorithm",
        "on the equivalent chain, called from Python, measured in the same run.",
        "",
        derive_scaling.markdown(rows),
        "",
    ]
    if sim_times:
        md += ["## Paper scenario (120 s at 1 kHz), in process", ""]
        for b, ts in sim_times.items():
            md.append(f"- backend `{b}`: median {statistics.median(ts):.2f} s wall [{min(ts):.2f}, {max(ts):.2f}] over {len(ts)} run(s), real-time factor {120 / statistics.median(ts):.0f}x")
        md.append("")
    (ROOT / "BENCHMARKS.md").write_text("\n".join(md))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
