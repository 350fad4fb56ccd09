"""Same-run comparison with MuJoCo: the paper's 120 s at 1 kHz, ours (closed loop in C) vs MuJoCo dynamics only.

MuJoCo gets an MJCF model of the same vehicle written from the model file
(free-floating base with the base's mass and inertia, the arm's hinge joints,
link masses, CoMs and inertias; no geoms, contacts off), ``integrator="RK4"``,
``timestep = 1 ms``, a constant upward force equal to the total weight on the
base, and is stepped 120 000 times: with ``mujoco.rollout`` (a C loop) when
available, and from a Python loop of ``mj_step``.  Ours is ``sim.run()``
(hierarchical controller + RK4 + log, all in C).  Repetitions interleaved.
"""

from __future__ import annotations

import statistics
import time

import numpy as np


def _quat_from_rpy(rpy) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll) (URDF rpy)."""
    r, p, y = (0.5 * float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def mjcf(spec, *, dt: float = 1e-3, z0: float = 2.0) -> str:
    """An MJCF string of ``spec`` (a :class:`amv_codegen.spec.model.ModelSpec`)."""

    def f(v):
        return " ".join(repr(float(x)) for x in v)

    links = {lk.name: lk for lk in spec.links}
    kids: dict[str, list] = {}
    for j in spec.joints:
        kids.setdefault(j.parent, []).append(j)

    def body(j, indent):
        lk = links[j.child]
        pad = " " * indent
        kind = "hinge" if j.type == "revolute" else "slide"
        out = [f'{pad}<body name="{j.child}" pos="{f(j.origin_xyz)}" quat="{f(_quat_from_rpy(j.origin_rpy))}">',
               f'{pad}  <joint name="{j.name}" type="{kind}" axis="{f(j.axis)}"/>',
               f'{pad}  <inertial pos="{f(lk.com)}" mass="{lk.mass!r}" fullinertia="{f(lk.inertia)}"/>']
        for c in kids.get(j.child, []):
            out += body(c, indent + 2)
        out.append(f"{pad}</body>")
        return out

    b = spec.base
    lines = [f'<mujoco model="{spec.name}">',
             f'  <option timestep="{dt!r}" integrator="RK4" gravity="0 0 {-float(spec.gravity)!r}">',
             '    <flag contact="disable"/>',
             "  </option>",
             "  <worldbody>",
             f'    <body name="base" pos="0 0 {z0!r}">',
             "      <freejoint/>",
             f'      <inertial pos="0 0 0" mass="{b.mass!r}" fullinertia="{f(b.inertia)}"/>']
    for c in kids.get("base", []):
        lines += body(c, 6)
    lines += ["    </body>", "  </worldbody>", "</mujoco>"]
    return "\n".join(lines)


def run(reps: int = 5, duration: float = 120.0, log=print) -> dict:
    import mujoco

    from amv_codegen.runtime.model import load_model
    from amv_codegen import sim

    model = load_model()
    xml = mjcf(model.spec)
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    steps = int(round(duration / m.opt.timestep))
    base_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "base")
    weight = float(np.sum(m.body_mass)) * float(spec_g(model))

    def reset():
        mujoco.mj_resetData(m, d)
        d.xfrc_applied[base_id, 2] = weight

    try:
        from mujoco import rollout as mj_rollout
    except ImportError:  # pragma: no cover - old mujoco
        mj_rollout = None

    def mj_c_loop():
        reset()
        state0 = np.empty((1, mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)))
        mujoco.mj_getState(m, d, state0[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        t = time.perf_counter()
        mj_rollout.rollout(m, d, state0, nstep=steps, skip_checks=False)
        return time.perf_counter() - t

    def mj_py_loop():
        reset()
        step = mujoco.mj_step
        t = time.perf_counter()
        for _ in range(steps):
            step(m, d)
        return time.perf_counter() - t

    def ours():
        t = time.perf_counter()
        r = sim.run(model=model, duration=duration)
        assert r.status == "ok"
        return time.perf_counter() - t

    series = {"ours_closed_loop_c": [], "mujoco_rollout_c": [], "mujoco_python_loop": []}
    use_rollout = mj_rollout is not None
    for _ in range(reps):
        series["ours_closed_loop_c"].append(ours())
        if use_rollout:
            try:
                series["mujoco_rollout_c"].append(mj_c_loop())
            except Exception as exc:  # pragma: no cover - API differences between versions
                log(f"mujoco.rollout unavailable ({exc}); Python loop only")
                use_rollout = False
        series["mujoco_python_loop"].append(mj_py_loop())
    series = {k: v for k, v in series.items() if v}
    med = {k: statistics.median(v) for k, v in series.items()}
    ref_key = "mujoco_rollout_c" if "mujoco_rollout_c" in med else "mujoco_python_loop"
    res = {
        "mujoco_version": mujoco.__version__,
        "duration_s": duration,
        "steps": steps,
        "reps": reps,
        "wall_s": {k: {"median": round(med[k], 4), "min": round(min(v), 4), "max": round(max(v), 4),
                       "raw": [round(x, 4) for x in v]} for k, v in series.items()},
        "mujoco_us_per_step": {k: round(med[k] / steps * 1e6, 3) for k in med if k.startswith("mujoco")},
        "ratio_ours_over_mujoco": round(med["ours_closed_loop_c"] / med[ref_key], 3),
        "ratio_reference": ref_key,
        "ratios_per_rep": [round(a / b, 3) for a, b in zip(series["ours_closed_loop_c"], series[ref_key])],
        "mjcf": xml,
    }
    log(f"{duration:g} s: ours {med['ours_closed_loop_c']:.3f} s, MuJoCo " +
        ", ".join(f"{k} {med[k]:.3f} s" for k in med if k.startswith("mujoco")))
    return res


def spec_g(model) -> float:
    return float(model.gravity_accel)


def markdown(r: dict) -> str:
    w = r["wall_s"]
    names = {"ours_closed_loop_c": "ours: `sim.run()` (controller + RK4 + log, in C)",
             "mujoco_rollout_c": "MuJoCo `rollout.rollout` (C loop), dynamics only, RK4",
             "mujoco_python_loop": "MuJoCo `mj_step` from a Python loop, dynamics only, RK4"}
    lines = [f"MuJoCo {r['mujoco_version']}, same vehicle as MJCF (in `bench/results/bench.json`), {r['steps']} steps of 1 ms, "
             f"{r['reps']} interleaved repetitions.", "",
             "| run | wall s, median [min, max] | us per step |", "| --- | --- | --- |"]
    for k, v in w.items():
        per = v["median"] / r["steps"] * 1e6
        lines.append(f"| {names.get(k, k)} | {v['median']:.3f} [{v['min']:.3f}, {v['max']:.3f}] | {per:.2f} |")
    lines += ["", f"Ratio ours / {r['ratio_reference']} (same run): {r['ratio_ours_over_mujoco']} (target <= 0.3)."]
    return "\n".join(lines)


if __name__ == "__main__":
    r = run(reps=3)
    print(markdown(r))
