"""``python -m bench.rotors``: the paper's 120 s scenario on the quadrotor-X variant, flown on its rotors.

Writes bench/results/rotors.json and bench/results/rotors.md (a section for BENCHMARKS.md).

* Wall time of ``sim.run`` on ``generated/pelican_2dof_quadx`` (backend ``"c"``): with
  ``actuation="rotors"`` (allocation, desaturation, motor lag as integrator states; the target
  is 0.30 s) and ``actuation="ideal"`` (the paper's wrench, as the benchmark model); median of
  ``--reps`` runs each, model loading and compilation excluded (one warm-up run first).
* x86 instructions per control period of the C rollout, rotors against ideal, from callgrind
  (the library's entry point only, 3,000 minus 1,000 periods, portable build): a figure that
  contention does not change, when valgrind exists.
* Instructions of one ``ctrl_step_rotors`` (controller + allocation) on the Cortex-M4F under QEMU
  (float, as tests/test_firmware_rotors.py counts them; budget 8,000), when the ARM tools exist.

The machine may be shared: the timings say how loaded it was only through their spread.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
MODEL = ROOT / "generated" / "pelican_2dof_quadx"


def sim_times(reps: int) -> dict:
    from amv_codegen import sim
    from amv_codegen.runtime.model import load_model

    model = load_model(MODEL)
    out = {}
    for actuation in ("rotors", "ideal"):
        res = sim.run(model=model, actuation=actuation)  # warm-up: compiles and loads the library
        times = []
        for _ in range(reps):
            t = time.perf_counter()
            res = sim.run(model=model, actuation=actuation)
            times.append(time.perf_counter() - t)
        s = res.summary()
        out[actuation] = {"times_s": times, "median_s": statistics.median(times), "status": s["status"],
                          "final_ee_pos_err_norm_m": s["final_ee_pos_err_norm_m"],
                          "rotor_saturated_periods": s.get("rotor_saturated_periods")}
    return out


def _rollout_child(kind: str, periods: int) -> None:
    """Run ``periods`` periods of the C rollout (``kind`` "rotors" or "ideal") and nothing else (under callgrind)."""
    from amv_codegen.runtime.loop import pack_target
    from amv_codegen.runtime.model import load_model
    from amv_codegen.sim import compiled_loop
    from amv_codegen.sim.core import _initial_state, _override, _resolve_config, _target

    model = load_model(MODEL)
    loop = compiled_loop.load_loop(model)
    cfg = _resolve_config(model, None, None, None, None)
    scn = _override(cfg.scenario, duration=periods * cfg.scenario.control_period)
    chi, dchi = _initial_state(scn, model.n_joints, None)
    target = pack_target(_target(scn, None))
    params, config, sim, n = compiled_loop.prepare_run(loop, model, cfg.gains, scn, chi, dchi, limits=cfg.limits,
                                                      options=cfg.options, plant=kind)
    loop.rollout(params, config, target, sim, loop.new_log(n, kind), n)


def loop_instructions(argv: list[str], periods: tuple[int, int] = (1000, 3000)) -> float | None:
    """x86 instructions per control period inside the compiled loop library, from callgrind.

    ``argv`` (run with ``python -m``, then a period count appended) flies that many periods; the
    inclusive cost of the library's entry point (the costliest function of ``libamv_model.so``) is
    read with ``callgrind_annotate``, so the Python around the call (imports, allocation, the
    garbage collector) does not enter, and the difference of two run lengths removes the per-call
    set-up.  The library is built portable (``AMV_CODEGEN_NATIVE=0``): valgrind cannot decode the
    AVX-512 of a ``-march=native`` build.  None without valgrind.
    """
    import os
    import re
    import subprocess

    if not (shutil.which("valgrind") and shutil.which("callgrind_annotate")):
        return None
    env = {**os.environ, "AMV_CODEGEN_NATIVE": "0"}
    costs = []
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, "-m", *argv, "10"], capture_output=True, check=True, cwd=ROOT, env=env)
        for n in periods:  # (the build above is outside valgrind)
            out = f"{tmp}/cg.{n}"
            subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", sys.executable, "-m",
                            *argv, str(n)], capture_output=True, text=True, check=True, cwd=ROOT, env=env)
            ann = subprocess.run(["callgrind_annotate", "--inclusive=yes", "--threshold=100", out],
                                 capture_output=True, text=True, check=True).stdout
            hits = [int(m.group(1).replace(",", "")) for m in
                    re.finditer(r"^\s*([\d,]+) \([^)]*\)\s+\S*:\S+ \[\S*libamv_model\.so\]", ann, re.M)]
            if not hits:
                raise RuntimeError("callgrind saw no call into libamv_model.so")
            costs.append(max(hits))
    return (costs[1] - costs[0]) / (periods[1] - periods[0])


def callgrind_per_period() -> dict | None:
    """Instructions per control period (callgrind, 3,000 minus 1,000 periods) of each actuation, in the C loop only."""
    out = {}
    for kind in ("rotors", "ideal"):
        n = loop_instructions(["bench.rotors", "--child", kind])
        if n is None:
            return None
        out[kind] = n
    out["ratio"] = out["rotors"] / out["ideal"]
    return out


def cm4_instructions() -> dict | None:
    from derive import firmware_check as fc

    if not (shutil.which(fc.ARM_CC) and shutil.which("qemu-system-arm")):
        return None
    sys.path.insert(0, str(ROOT / "tests"))
    import test_firmware_rotors as tr
    from amv_codegen import sim
    from amv_codegen.runtime.model import load_model

    from bench.firmware import instructions_per_step

    model = load_model(MODEL)
    res = sim.run(model=model, duration=0.01)
    with tempfile.TemporaryDirectory() as tmp:
        elf = tr._build_cm4_rotor_program(model, Path(tmp), res.target, res.chi[:10], res.dchi[:10])
        log = Path(tmp) / "exec.log"
        status, _, err = tr.run_qemu(elf, "-singlestep", "-d", "exec,nochain", "-D", str(log))
        if status != 0:
            raise RuntimeError(err[-2000:])
        by_function: dict = {}
        counts = instructions_per_step(log, by_function)
    alloc = sum(v for k, v in by_function.items() if "rotor" in k) / len(counts)
    return {"per_step": counts, "max": max(counts), "allocation_mean": alloc, "budget": tr.ROTOR_STEP_BUDGET}


def markdown(res: dict) -> str:
    lines = ["The paper's 120 s scenario (dt = 1 ms, RK4) on `pelican_2dof_quadx`, backend `c`, in process "
             "(model loaded and compiled beforehand):", ""]
    for actuation, r in res["sim"].items():
        ts = r["times_s"]
        lines.append(f"- `actuation=\"{actuation}\"`: median {r['median_s']:.3f} s wall [{min(ts):.3f}, {max(ts):.3f}] "
                     f"over {len(ts)} runs; final EE error {r['final_ee_pos_err_norm_m'] * 1e3:.2f} mm"
                     + (f", {r['rotor_saturated_periods']} saturated periods" if r["rotor_saturated_periods"] is not None
                        else ""))
    cg = res.get("callgrind")
    if cg:
        lines += ["", f"x86 instructions per control period inside the C rollout (callgrind on the loop library's "
                  f"entry point, portable build, unaffected by load): rotors {cg['rotors']:.0f}, ideal "
                  f"{cg['ideal']:.0f}, ratio {cg['ratio']:.3f}. The extra cost is one forward-dynamics evaluation "
                  "per step (the ideal rollout reuses the controller's ddchi for the first RK4 stage; under lagged "
                  "thrusts it is not the plant's), the allocation and the rotor wrench at each stage."]
    cm4 = res.get("cm4")
    if cm4:
        lines += ["", f"Cortex-M4F (float, QEMU): `ctrl_step_rotors` takes at most {cm4['max']} instructions per step "
                  f"(budget {cm4['budget']}), of which the allocation about {cm4['allocation_mean']:.0f}."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.rotors", description=__doc__.splitlines()[0])
    p.add_argument("--reps", type=int, default=5, help="timed runs per actuation (default 5)")
    p.add_argument("--child", nargs=2, metavar=("KIND", "PERIODS"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        _rollout_child(args.child[0], int(args.child[1]))
        return 0
    res = {"sim": sim_times(args.reps), "callgrind": callgrind_per_period(), "cm4": cm4_instructions()}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "rotors.json").write_text(json.dumps(res, indent=2) + "\n")
    md = markdown(res)
    (RESULTS / "rotors.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
