"""Bit-identity check of the closed loop across a refactoring: ``python -m bench.seam_baseline record|compare FILE``.

``record`` flies a matrix of cases (the ideal plant on pelican_2dof, the rotor plant on pelican_2dof_quadx
and borinot; with and without real conditions (wind + drag + sensing noise + faults), a trajectory, payload
events; the C and the Python loop; short batches) and stores every array of every result in an ``.npz``.
``compare`` flies the same matrix and reports each array that is not ``np.array_equal`` to the stored one
(exit status 1 if any).  Not a test: the stored file is a snapshot of one build on one machine.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from amv_codegen import sim
from amv_codegen.runtime.model import default_model_dir, load_model

CENTER = (0.77587, 0.5, 1.3816)
CIRCLE = {"kind": "circle", "center": list(CENTER), "radius": 0.1, "period": 4.0, "start": 0.2}
EVENTS = [{"t": 0.6, "payload_mass": 0.3, "payload_com": [0.0, 0.0, 0.05]}, {"t": 1.2, "payload_mass": 0.0}]
CONDITIONS = {
    "wind": {"kind": "dryden", "velocity": [3.0, 1.0, 0.0], "intensity": [1.0, 0.8, 0.5], "altitude": 10.0, "seed": 3},
    "drag": {"coefficients": [0.1, 0.1, 0.2], "links": 0.05},
    "sensing": {"position": 0.001, "attitude": 0.001, "velocity": 0.01, "angular_rate": 0.01, "seed": 5,
                "quantum": {"position": 1e-4}},
    "fault": [{"kind": "impulse", "t": 0.5, "impulse": [0.5, 0.0, 0.0]},
              {"kind": "force", "t": 0.9, "duration": 0.3, "force": [0.0, 1.0, 0.0], "moment": [0.0, 0.0, 0.1]},
              {"kind": "force", "at": "end_effector", "t": 0.7, "duration": 0.2, "force": [0.0, 0.0, -1.0]},
              {"kind": "joint_lock", "t": 1.4, "joint": 2},
              {"kind": "joint_torque_limit", "t": 0.2, "joint": 1, "limit": 0.5}],
}
ROTOR_CONDITIONS = {
    "wind": {"kind": "dryden", "velocity": [2.0, 1.0, 0.0], "intensity": [0.8, 0.6, 0.4], "altitude": 10.0, "seed": 7},
    "drag": {"coefficients": [0.1, 0.1, 0.2], "rotor": 0.01},
    "sensing": {"position": 0.001, "velocity": 0.01, "seed": 8},
    "fault": [{"kind": "rotor", "t": 0.8, "rotor": 1, "effectiveness": 0.8},
              {"kind": "force", "t": 0.3, "duration": 0.2, "force": [0.5, 0.0, 0.0]},
              {"kind": "joint_lock", "t": 1.4, "joint": 2}],
}


def _variants(cond):
    return {"plain": {}, "cond": {"conditions": cond}, "traj": {"trajectory": CIRCLE}, "events": {"events": EVENTS},
            "all": {"conditions": cond, "trajectory": CIRCLE, "events": EVENTS}}


def _arrays(prefix, res, out):
    for name, v in vars(res).items():
        if isinstance(v, np.ndarray):
            out[f"{prefix}/{name}"] = v
        elif isinstance(v, tuple) and v and all(isinstance(a, np.ndarray) for a in v):
            for i, a in enumerate(v):
                out[f"{prefix}/{name}.{i}"] = a
    out[f"{prefix}/status"] = np.array(str(getattr(res, "status", "")))


def cases(backends=("c", "python")) -> dict:
    gen = default_model_dir().parent
    ideal = load_model()
    quadx = load_model(gen / "pelican_2dof_quadx")
    borinot = load_model(gen / "borinot")
    out: dict = {}
    for mname, m, cond, kw0 in (("ideal", ideal, CONDITIONS, {}), ("quadx", quadx, ROTOR_CONDITIONS, {}),
                                ("quadx_ideal", quadx, CONDITIONS, {"actuation": "ideal"})):
        for vname, kw in _variants(cond).items():
            for backend in backends:
                res = sim.run(model=m, duration=2.0, backend=backend, **kw0, **kw)
                _arrays(f"{mname}/{vname}/{backend}", res, out)
        if "c" in backends:
            res = sim.run(model=m, duration=2.0, progress=lambda f: None, **kw0, **_variants(cond)["all"])
            _arrays(f"{mname}/all/c_split", res, out)
    for backend in backends:
        res = sim.run(model=borinot, duration=1.0, backend=backend)
        _arrays(f"borinot/plain/{backend}", res, out)
        res = sim.run(model=borinot, duration=1.0, backend=backend, trajectory=CIRCLE)
        _arrays(f"borinot/traj/{backend}", res, out)
    targets = [CENTER, (0.8, 0.5, 1.4), (0.7, 0.45, 1.35)]
    for mname, m, cond in (("ideal", ideal, CONDITIONS), ("quadx", quadx, ROTOR_CONDITIONS))[:2 if "c" in backends else 0]:
        b = sim.run_batch(model=m, targets=targets, duration=1.0, threads=2, log=("chi", "dchi", "thrust", "ee_pos_err"))
        _batch(f"batch/{mname}/plain", b, out)
        b = sim.run_batch(model=m, targets=[None, None, CENTER], duration=1.0, threads=2,
                          trajectories=[CIRCLE, CIRCLE, None], conditions=[cond, None, cond],
                          log=("chi", "chi_measured", "thrust"))
        _batch(f"batch/{mname}/general", b, out)
    return out


def _batch(prefix, b, out):
    for name, v in vars(b).items():
        if isinstance(v, np.ndarray):
            out[f"{prefix}/{name}"] = v
    for name, v in b.logs.items():
        out[f"{prefix}/logs.{name}"] = v
    out[f"{prefix}/status"] = np.array(b.status)
    out[f"{prefix}/stop_reason"] = np.array(b.stop_reason)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) not in (2, 3) or argv[0] not in ("record", "compare") or argv[2:] not in ([], ["c"], ["python"]):
        print("usage: python -m bench.seam_baseline record|compare FILE.npz [c|python]  (c, python: that backend only)",
              file=sys.stderr)
        return 2
    mode, path = argv[0], Path(argv[1])
    t0 = time.perf_counter()
    now = cases(tuple(argv[2:]) or ("c", "python"))
    if mode == "record":
        np.savez_compressed(path, **now)
        print(f"recorded {len(now)} arrays in {path} ({time.perf_counter() - t0:.1f} s)")
        return 0
    old = dict(np.load(path))
    if argv[2:]:  # one backend: the stored cases of the other are not flown
        def backend(key):
            parts = key.split("/")
            return "c" if parts[0] == "batch" or parts[2] == "c_split" else parts[2]
        old = {k: v for k, v in old.items() if backend(k) == argv[2]}
    bad = [k for k in sorted(set(old) | set(now))
           if k not in old or k not in now or old[k].shape != now[k].shape or not np.array_equal(old[k], now[k])]
    for k in bad[:40]:
        print("differs:", k, "(missing)" if k not in old or k not in now else "")
    print(f"{len(now)} arrays, {len(bad)} differ ({time.perf_counter() - t0:.1f} s)")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
