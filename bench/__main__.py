"""``make bench`` = ``python -m bench``: run every benchmark, write bench/results/*.json and BENCHMARKS.md."""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from amv_codegen.runtime.compiled import host_cflags

from . import batch, call_overhead, derive_scaling, fd_kernel
from . import sweep as sweep_bench

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
BENCH_MODEL = ROOT / "src" / "amv_codegen" / "models" / "pelican_2dof.toml"


FREEFLYER_TITLE = "## Free-flyer base (issue 25), from `python -m bench.freeflyer`"

ENVS_TITLE = "## Reinforcement learning: the reach environment's throughput, from `python -m bench.envs`"

PIL_TITLE = "## Processor-in-the-loop (the firmware on the emulated Cortex-M4F), from `python -m bench.pil`"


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


def sim_cli_time(reps: int = 5, variants: dict | None = None) -> dict:
    """``make sim`` after set-up: ``python -m amv_codegen.sim`` end to end (start-up, run, run directory, figures).

    Parameters
    ----------
    reps : int
        Runs of each variant, interleaved (variant a, b, a, b, ...) so that a change of the
        machine's load touches all alike.
    variants : dict of str to list of str, optional
        Extra options per variant; default ``{"default": [], "plain log": ["--log-format", "plain"]}``
        (the log as written before issue 12's codec, for comparison).

    Returns
    -------
    dict
        Per variant: ``wall_s`` and ``cpu_s`` (user + system of the process and its children)
        per run, ``dir_bytes`` of the run directory, ``files`` (name to bytes).  The default
        variant's at the top level too.
    """
    import resource

    variants = {"default": [], "plain log": ["--log-format", "plain"]} if variants is None else variants
    out_all = {name: {"wall_s": [], "cpu_s": [], "dir_bytes": 0, "files": {}, "options": opts}
               for name, opts in variants.items()}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(reps):
            for name, opts in variants.items():
                res = out_all[name]
                out = Path(tmp) / f"run{i}-{len(res['wall_s'])}-{abs(hash(name))}"
                before = resource.getrusage(resource.RUSAGE_CHILDREN)
                t = time.perf_counter()
                subprocess.run([sys.executable, "-m", "amv_codegen.sim", "--quiet", "--out", str(out), *opts],
                               check=True, cwd=tmp)
                res["wall_s"].append(time.perf_counter() - t)
                after = resource.getrusage(resource.RUSAGE_CHILDREN)
                res["cpu_s"].append((after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime))
                res["files"] = {f.name: f.stat().st_size for f in sorted(out.iterdir())}
                res["dir_bytes"] = sum(res["files"].values())
    first = next(iter(out_all.values()))
    return {**{k: first[k] for k in ("wall_s", "cpu_s", "dir_bytes", "files")}, "variants": out_all}


def sim_cli_markdown(sim_cli: dict) -> str:
    """The ``make sim`` section: one paragraph per variant of :func:`sim_cli_time` (targets: 1.5 s, 15 MB)."""
    out = []
    for name, v in sim_cli.get("variants", {"default": sim_cli}).items():
        w, c = v["wall_s"], v["cpu_s"]
        opts = " ".join(v.get("options", ()))
        out.append(f"{'Default' if name == 'default' else name.capitalize()}"
                   f"{f' (`{opts}`)' if opts else ''}: wall time median {statistics.median(w):.2f} s "
                   f"[{min(w):.2f}, {max(w):.2f}] over {len(w)} runs (target <= 1.5 s); CPU time (user + system) "
                   f"median {statistics.median(c):.2f} s. Run directory: {v['dir_bytes'] / 1e6:.1f} MB "
                   f"(target <= 15 MB; " + ", ".join(f"{k} {b / 1e6:.2f} MB" for k, b in v["files"].items()) + ").")
    return "\n\n".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    p.add_argument("--max-joints", type=int, default=7, help="largest arm in the cost-growth table (default 7)")
    p.add_argument("--skip-sim", action="store_true", help="skip the closed-loop simulation timing")
    p.add_argument("--skip-batch", action="store_true", help="skip the run_batch throughput (1000 x 10 s, ~2-3 min)")
    p.add_argument("--skip-mujoco", action="store_true", help="skip the same-run MuJoCo comparison")
    p.add_argument("--batch-reps", type=int, default=5, help="repetitions of the batch benchmark (default 5)")
    p.add_argument("--skip-sweep", action="store_true", help="skip the sweep benchmark (threads vs Dask, 3 interleaved repetitions, ~15 min)")
    p.add_argument("--sweep-runs", type=int, default=10_000, help="runs of the sweep benchmark (default 10000)")
    p.add_argument("--skip-envs", action="store_true", help="skip the reach environment's throughput (bench/envs.py, ~1 min)")
    args = p.parse_args(argv)
    RESULTS.mkdir(parents=True, exist_ok=True)
    machine = {"python": platform.python_version(), "machine": platform.machine(), "processor": platform.processor(), "cflags": " ".join(host_cflags()),
               "loadavg_start": [round(x, 2) for x in os.getloadavg()]}

    print("derive wall time (benchmark model) ...", file=sys.stderr)
    dt = derive_wall_time()
    print("cost growth, arms of 0..%d joints ..." % args.max_joints, file=sys.stderr)
    rows = derive_scaling.run(args.max_joints, log=lambda s: print(s, file=sys.stderr))
    sim_times = {} if args.skip_sim else sim_wall_time()
    sim_cli = None if args.skip_sim else sim_cli_time()
    print("forward-dynamics kernel in a C loop (baked / payload / parametric) ...", file=sys.stderr)
    kernel = fd_kernel.run(log=lambda s: print(s, file=sys.stderr))
    print("per-call overhead of model.forward_dynamics vs pin.aba ...", file=sys.stderr)
    calls = call_overhead.run(log=lambda s: print(s, file=sys.stderr))
    batch_res = None
    if not args.skip_batch:
        print("run_batch throughput, 1000 x 10 s ...", file=sys.stderr)
        batch_res = batch.run(reps=args.batch_reps, log=lambda s: print(s, file=sys.stderr))
    sweep_res = None
    if not args.skip_sweep:
        print(f"sweep throughput, {args.sweep_runs} x 10 s, threads vs Dask LocalCluster ...", file=sys.stderr)
        sweep_res = sweep_bench.run(runs=args.sweep_runs, log=lambda s: print(s, file=sys.stderr))
        (RESULTS / "sweep.json").write_text(json.dumps(sweep_res, indent=2) + "\n")
        (RESULTS / "sweep.md").write_text(sweep_bench.markdown(sweep_res) + "\n")
    mujoco_res = None
    if not args.skip_mujoco:
        try:
            from . import mujoco_compare

            print("same-run MuJoCo comparison, 120 s ...", file=sys.stderr)
            mujoco_res = mujoco_compare.run(log=lambda s: print(s, file=sys.stderr))
        except ImportError as exc:
            print(f"MuJoCo comparison skipped: {exc}", file=sys.stderr)
    envs_res = None
    if not args.skip_envs:
        from . import envs as envs_bench

        print("reach environment throughput (rotor plant, N = 1 .. 4096, RotorPy beside) ...", file=sys.stderr)
        envs_res = envs_bench.run(log=lambda s: print(s, file=sys.stderr))
        (RESULTS / "envs.json").write_text(json.dumps(envs_res, indent=1) + "\n")
        (RESULTS / "envs.md").write_text(envs_bench.markdown(envs_res) + "\n")
    machine["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    results = {"machine": machine, "derive_wall_s": dt, "scaling": rows, "sim_wall_s": sim_times, "sim_cli": sim_cli,
               "fd_kernel": kernel, "call_overhead": calls, "batch": batch_res, "sweep": sweep_res, "mujoco": mujoco_res, "envs": envs_res}
    (RESULTS / "bench.json").write_text(json.dumps(results, indent=2) + "\n")

    md = [
        "# Benchmarks",
        "",
        "Produced by `make bench` (`python -m bench`); raw numbers in `bench/results/bench.json`.",
        f"Machine: 2 cores, Python {machine['python']}, {machine['machine']}; generated C compiled with `cc {machine['cflags']}`.",
        "Medians over the repetitions, spread as [min, max]; comparisons are interleaved in the same run.",
        f"Load average (1, 5, 15 min) at start {machine['loadavg_start']}, at end {machine['loadavg_end']}: "
        "figures taken on a busy machine (load above the 2 cores) are slower than on an idle one, thread speed-ups most of all.",
        "",
        "## `make derive` on the benchmark (pelican_2dof)",
        "",
        f"Wall time of `python -m derive` (process start included), {len(dt)} runs: median {statistics.median(dt):.2f} s [{min(dt):.2f}, {max(dt):.2f}] (target < 30 s).",
        "",
        "## Cost growth with the number of joints",
        "",
        "Synthetic arms (`bench/arms.py`: revolute joints, axes cycling y, x, z). `ops` are arithmetic operations of the",
        "generated CasADi functions (MANIFEST.json). `fd` = forward dynamics (RNEA bias + unrolled LDL^T of M(q));",
        "per-call times include the ctypes call from Python; `pin.aba` is Pinocchio's articulated-body algorithm",
        "on the equivalent chain, called from Python, measured in the same run.",
        "",
        derive_scaling.markdown(rows),
        "",
    ]
    if sim_times:
        md += ["## Paper scenario (120 s at 1 kHz), in process", ""]
        for b, ts in sim_times.items():
            md.append(f"- backend `{b}`: median {statistics.median(ts):.3f} s wall [{min(ts):.3f}, {max(ts):.3f}] over {len(ts)} run(s), real-time factor {120 / statistics.median(ts):.0f}x")
        md.append("")
    if sim_cli:
        md += ["## `make sim` after set-up (`python -m amv_codegen.sim`, process start to exit)", "",
               sim_cli_markdown(sim_cli), ""]
    md += ["## Forward-dynamics kernel (generated C, plain C loop)", "", fd_kernel.markdown(kernel), ""]
    md += ["## Per-call cost of `model.forward_dynamics` from Python", "", call_overhead.markdown(calls), ""]
    if batch_res is not None:
        md += ["## Batches: `amv_codegen.sim.run_batch`", "", batch.markdown(batch_res), ""]
    sweep_md = RESULTS / "sweep.md"
    if sweep_md.exists():  # this run's, or the last `python -m bench.sweep`'s when skipped
        md += [sweep_bench.TITLE, "", sweep_md.read_text(), ""]
    if mujoco_res is not None:
        md += ["## Same-run comparison with MuJoCo (120 s at 1 ms)", "", mujoco_compare.markdown(mujoco_res), ""]
    trajectory_md = RESULTS / "trajectory.md"
    if trajectory_md.exists():  # refreshed by `python -m bench.trajectory`
        md += ["## Trajectory tracking (issue 15), from `python -m bench.trajectory`", "", trajectory_md.read_text(), ""]
    freeflyer_md = RESULTS / "freeflyer.md"
    if freeflyer_md.exists():  # refreshed by `python -m bench.freeflyer`
        md += [FREEFLYER_TITLE, "", freeflyer_md.read_text(), ""]
    urdf_md = RESULTS / "urdf_arm.md"
    if urdf_md.exists():  # three 7-joint derivations, ~1 min: refreshed by `python -m bench.urdf_arm`
        md += ["## Derive from URDF: a 7-joint arm, from `python -m bench.urdf_arm`", "", urdf_md.read_text(), ""]
    firmware_md = RESULTS / "firmware.md"
    if firmware_md.exists():  # QEMU-based, ~1 min: refreshed by `python -m bench.firmware`, not by every `make bench`
        md += ["## Firmware (Cortex-M4F under QEMU), from `python -m bench.firmware`", "", firmware_md.read_text(), ""]
    rotors_md = RESULTS / "rotors.md"
    if rotors_md.exists():  # refreshed by `python -m bench.rotors`
        md += ["## Rotors: the quadrotor-X variant, from `python -m bench.rotors`", "", rotors_md.read_text(), ""]
    envs_md = RESULTS / "envs.md"
    if envs_md.exists():  # this run's, or the last `python -m bench.envs`'s when skipped
        md += [ENVS_TITLE, "", envs_md.read_text(), ""]
    conditions_md = RESULTS / "conditions.md"
    if conditions_md.exists():  # ~1 min: refreshed by `python -m bench.conditions`
        md += ["## Real conditions: wind, drag, sensor noise, from `python -m bench.conditions`", "",
               conditions_md.read_text(), ""]
    pil_md = RESULTS / "pil.md"
    if pil_md.exists():  # two 20 s lockstep runs through QEMU, ~30 min: refreshed by `python -m bench.pil`
        md += [PIL_TITLE, "", pil_md.read_text(), ""]
    (ROOT / "BENCHMARKS.md").write_text("\n".join(md))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
