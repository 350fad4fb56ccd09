"""Throughput of the reach environment (amv_codegen.envs, docs/rl.md): ``python -m bench.envs``.

Environment steps per second of :class:`~amv_codegen.envs.ReachVectorEnv` on the rotor plant
(pelican_2dof_quadx, ``actuation="rotors"``), one step = one 1 ms control period (``frame_skip=1``),
uniform random actions, for N = 1, 64, 1024, 4096 in the ``"thrust"`` mode (the controller off) and the
``"reference"`` mode (the paper's controller in the loop) with the model's RK4, and the thrust mode with
semi-implicit Euler (one forward-dynamics evaluation per period instead of four), threads as the environment's default (one below
256 environments, the CPU count from 256 on).  In the same run: RotorPy's Gymnasium environment
(``rotorpy.learning.quadrotor_environments.QuadrotorEnv``, RotorPy 1.x: NumPy and SciPy, one vehicle,
``cmd_motor_thrusts`` at ``sim_rate=1000``, the same random-action loop) and the ratio.  Every figure is the
median of ``--reps`` interleaved repetitions of ``--seconds`` each.  Beside the wall-clock figures, which a
busy machine slows: x86 instructions per environment step inside the C step (callgrind, unaffected by load).

Writes bench/results/envs.json and bench/results/envs.md (the BENCHMARKS.md section, which ``python -m
bench`` includes).  RotorPy is the ``bench`` extra's (``pip install -e '.[bench]'``); without it the
comparison is left out.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
MODEL, ACTUATION = "pelican_2dof_quadx", "rotors"
SIZES = (1, 64, 1024, 4096)
#: (action mode, integrator; None = the model's RK4)
MODES = (("thrust", None), ("reference", None), ("thrust", "semi_implicit_euler"))


def _steps_per_second(step, seconds: float) -> tuple[float, float]:
    """``(calls per second, calls per CPU second of the process)`` of ``step(i)``: at least 3 calls and
    ``seconds`` of them (the CPU time of every thread: on a busy machine it says what the cores would do)."""
    calls, t0, c0 = 0, time.perf_counter(), time.process_time()
    while calls < 3 or time.perf_counter() - t0 < seconds:
        step(calls)
        calls += 1
    return calls / (time.perf_counter() - t0), calls / (time.process_time() - c0)


def make_env(num_envs: int, mode: str, integrator: str | None = None):
    from amv_codegen.envs import ReachVectorEnv

    env = ReachVectorEnv(num_envs, model=MODEL, actuation=ACTUATION, frame_skip=1, action_mode=mode,
                         integrator=integrator)
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, (8, num_envs, env.single_action_space.shape[0]))
    env.step(actions[0])  # warm-up
    return env, actions


def measure_env(env, actions, seconds: float) -> tuple[float, float]:
    """Environment steps (vector steps x N) per second and per CPU second."""
    wall, cpu = _steps_per_second(lambda i: env.step(actions[i % 8]), seconds)
    return env.num_envs * wall, env.num_envs * cpu


def make_rotorpy():
    """RotorPy's Gymnasium environment and its random-action stepper, or None without RotorPy 1.x."""
    try:
        from rotorpy.learning.quadrotor_environments import QuadrotorEnv
    except ImportError:
        return None
    import rotorpy

    env = QuadrotorEnv(control_mode="cmd_motor_thrusts", sim_rate=1000, render_mode="None")
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, (8, env.action_space.shape[0]))

    def step(i):
        _, _, terminated, truncated, _ = env.step(actions[i % 8])
        if terminated or truncated:
            env.reset()

    step(0)
    return env, step, getattr(rotorpy, "__version__", None) or _dist_version("rotorpy")


def _dist_version(name: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return None


def _callgrind_child(mode: str, integrator: str, num_envs: int, steps: int) -> None:
    env, actions = make_env(num_envs, mode, None if integrator == "-" else integrator)
    for i in range(steps):
        env.step(actions[i % 8])


def callgrind_per_step(mode: str, integrator: str | None = None, num_envs: int = 64,
                       steps: tuple[int, int] = (5, 25)) -> float | None:
    """x86 instructions per environment step inside ``amv_env_step``'s chunks (callgrind; the difference of two step
    counts, so the reset and warm-up cancel).  None without valgrind."""
    if not (shutil.which("valgrind") and shutil.which("callgrind_annotate")):
        return None
    totals = []
    with tempfile.TemporaryDirectory() as tmp:
        for s in steps:
            out = os.path.join(tmp, f"cg.{s}")
            subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", "--toggle-collect=*amv_env_chunk*",
                            sys.executable, "-m", "bench.envs", "--callgrind-child", mode, integrator or "-", str(num_envs), str(s)],
                           check=True, capture_output=True, cwd=Path(__file__).resolve().parents[1])
            ann = subprocess.run(["callgrind_annotate", out], check=True, capture_output=True, text=True).stdout
            line = next(ln for ln in ann.splitlines() if "PROGRAM TOTALS" in ln)
            totals.append(int(line.split()[0].replace(",", "")))
    return (totals[1] - totals[0]) / ((steps[1] - steps[0]) * num_envs)


def run(*, reps: int = 5, seconds: float = 1.0, log=print, callgrind: bool = True) -> dict:
    """The benchmark's figures (see the module docstring)."""
    envs = {(mode, integ, n): make_env(n, mode, integ) for mode, integ in MODES for n in SIZES}
    rp = make_rotorpy()
    samples = {key: [] for key in envs}
    rp_samples = []
    load0 = os.getloadavg()
    for r in range(reps):  # interleaved: every case once per repetition
        for key, (env, actions) in envs.items():
            samples[key].append(measure_env(env, actions, seconds))
        if rp is not None:
            rp_samples.append(_steps_per_second(rp[1], seconds)[0])
        log(f"repetition {r + 1}/{reps} done")
    rows = []
    for (mode, integ, n), (env, _) in envs.items():
        s = [w for w, _ in samples[(mode, integ, n)]]
        c = [c for _, c in samples[(mode, integ, n)]]
        rows.append({"mode": mode, "integrator": env.spec_run.scenario.integrator, "num_envs": n, "threads": env.threads, "median": statistics.median(s),
                     "min": min(s), "max": max(s), "samples": s, "per_cpu_second": statistics.median(c)})
        env.close()
    res = {"model": MODEL, "actuation": ACTUATION, "frame_skip": 1, "control_period_s": 0.001, "reps": reps,
           "seconds": seconds, "cpu_count": os.cpu_count(), "loadavg_start": [round(x, 2) for x in load0],
           "loadavg_end": [round(x, 2) for x in os.getloadavg()], "rows": rows}
    if rp is not None:
        res["rotorpy"] = {"version": rp[2], "median": statistics.median(rp_samples), "min": min(rp_samples),
                          "max": max(rp_samples), "samples": rp_samples}
    if callgrind:
        log("callgrind, instructions per environment step ...")
        res["callgrind"] = [{"mode": m, "integrator": i or "rk4", "instructions": callgrind_per_step(m, i)} for m, i in MODES]
    return index(res)


def index(res: dict) -> dict:
    """``res`` with ``cases``: ``"<mode>_<integrator>_<N>"`` -> its row, and ``instructions``:
    ``"<mode>_<integrator>"`` -> callgrind's figure (the paths the docs quote, ``envs/cases/...`` in bench.json)."""
    res["cases"] = {f"{r['mode']}_{r['integrator']}_{r['num_envs']}": r for r in res["rows"]}
    res["instructions"] = {f"{c['mode']}_{c['integrator']}": c["instructions"] for c in res.get("callgrind") or ()}
    return res


def markdown(res: dict) -> str:
    rp = res.get("rotorpy")
    head = ("`python -m bench.envs` (in `make bench`): `ReachVectorEnv` on the rotor plant of "
            f"`{res['model']}`, one step = one 1 ms control period (`frame_skip=1`), uniform random actions, "
            f"median [min, max] of {res['reps']} interleaved repetitions of {res['seconds']:g} s; threads: the "
            f"environment's default (1 below 256 environments, {res['cpu_count']} from 256 on). Load average "
            f"(1, 5, 15 min) {res['loadavg_start']} at start, {res['loadavg_end']} at end, on {res['cpu_count']} cores.")
    lines = [head, ""]
    if rp:
        lines += [f"RotorPy {rp['version']}'s Gymnasium environment (`QuadrotorEnv`, NumPy/SciPy, one vehicle, "
                  f"`cmd_motor_thrusts`, `sim_rate=1000`), measured in the same run: {rp['median']:,.0f} steps/s "
                  f"[{rp['min']:,.0f}, {rp['max']:,.0f}].", ""]
    lines += ["| action mode | integrator | N | threads | env steps/s | [min, max] |" + (" vs RotorPy |" if rp else "")
              + " env steps per CPU second |",
              "| --- | --- | --- | --- | --- | --- |" + (" --- |" if rp else "") + " --- |"]
    for r in res["rows"]:
        ratio = f" {r['median'] / rp['median']:,.0f}x |" if rp else ""
        lines.append(f"| {r['mode']} | {r['integrator']} | {r['num_envs']} | {r['threads']} | {r['median']:,.0f} | "
                     f"[{r['min']:,.0f}, {r['max']:,.0f}] |{ratio} {r['per_cpu_second']:,.0f} |")
    lines += ["", "Env steps per CPU second: the steps over the CPU time of every thread of the process, "
                  "what one core does when it is not shared (on a busy machine the wall-clock figures fall, "
                  "this one less); two idle cores do about twice it once N is large."]
    cg = [c for c in res.get("callgrind") or () if c["instructions"] is not None]
    if cg:
        parts = ", ".join(f"{c['mode']} ({c['integrator']}) {c['instructions']:,.0f}" for c in cg)
        lines += ["", f"x86 instructions per environment step inside the C step (`amv_env_step`, callgrind, N = 64, "
                      f"unaffected by load): {parts}. The forward dynamics (`fd_commands`) take about 1,700 per "
                      "evaluation: four per RK4 period, one per semi-implicit Euler period."]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.envs", description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--no-callgrind", action="store_true")
    ap.add_argument("--callgrind-child", nargs=4, metavar=("MODE", "INTEGRATOR", "N", "STEPS"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.callgrind_child:
        mode, integ, n, steps = args.callgrind_child
        _callgrind_child(mode, integ, int(n), int(steps))
        return 0
    res = run(reps=args.reps, seconds=args.seconds, callgrind=not args.no_callgrind,
              log=lambda s: print(s, file=sys.stderr))
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "envs.json").write_text(json.dumps(res, indent=1) + "\n")
    md = markdown(res)
    (RESULTS / "envs.md").write_text(md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
