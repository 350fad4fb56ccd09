"""Derivation time, generated operation counts and per-call time for arms of 0..7 joints.

Same run, interleaved: ``model.forward_dynamics`` (generated C through ctypes)
against ``pin.aba`` from Python on the equivalent Pinocchio chain.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .arms import chain_toml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def per_call_us(fn, calls: int = 2000, reps: int = 7) -> list[float]:
    out = []
    for _ in range(reps):
        t = time.perf_counter()
        for _ in range(calls):
            fn()
        out.append((time.perf_counter() - t) / calls * 1e6)
    return out


def run(max_joints: int = 7, log=print) -> list[dict]:
    import pinocchio as pin
    import pinocchio_ref as ref

    from amv_codegen.runtime.model import load_model
    from amv_codegen.spec.model import load_model_spec

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # a fresh compile cache, so the first call really compiles
        import os

        old_cache = os.environ.get("AMV_CODEGEN_CACHE")
        os.environ["AMV_CODEGEN_CACHE"] = str(tmp / "cache")
        for n in range(max_joints + 1):
            toml = tmp / f"chain{n}.toml"
            toml.write_text(chain_toml(n))
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "derive", str(toml), "--out", str(tmp / "out"), "--quiet"], check=True, cwd=ROOT)
            t_derive = time.perf_counter() - t
            d = tmp / "out" / f"chain{n}"
            manifest = json.loads((d / "MANIFEST.json").read_text())
            ops = {f["name"]: f["operations"]["total"] for f in manifest["functions"]}
            model = load_model(d)
            rng = np.random.default_rng(n)
            chi, dchi, u = rng.normal(size=model.nq), rng.normal(size=model.nq), rng.normal(size=model.nq)
            t = time.perf_counter()
            model.forward_dynamics(chi, dchi, u)  # compiles on first call
            t_compile = time.perf_counter() - t
            pm, _ = ref.build_pinocchio_model(load_model_spec(toml))
            pd = pm.createData()
            ours, theirs = [], []
            for _ in range(5):  # interleave A/B
                ours += per_call_us(lambda: model.forward_dynamics(chi, dchi, u), reps=1)
                theirs += per_call_us(lambda: pin.aba(pm, pd, chi, dchi, u), reps=1)
            row = {
                "joints": n,
                "nq": model.nq,
                "derive_s": round(t_derive, 2),
                "compile_fd_s": round(t_compile, 2),
                "ops_forward_dynamics": ops["forward_dynamics"],
                "ops_mass_matrix": ops["mass_matrix"],
                "ops_bias": ops["bias"],
                "ops_coriolis_matrix": ops["coriolis_matrix"],
                "ops_fd_derivatives": ops["fd_derivatives"],
                "fd_call_us_median": round(statistics.median(ours), 2),
                "fd_call_us_spread": [round(min(ours), 2), round(max(ours), 2)],
                "pin_aba_call_us_median": round(statistics.median(theirs), 2),
                "ratio_fd_over_pin_aba": round(statistics.median(ours) / statistics.median(theirs), 2),
            }
            log(json.dumps(row))
            rows.append(row)
        if old_cache is None:
            os.environ.pop("AMV_CODEGEN_CACHE", None)
        else:
            os.environ["AMV_CODEGEN_CACHE"] = old_cache
    return rows


def markdown(rows: list[dict]) -> str:
    lines = [
        "| joints | nq | derive (s) | first fd call incl. compile (s) | ops fd | ops A | ops h (RNEA) | ops B (Christoffel) | ops d(fd) | fd call from Python (us, median [min, max]) | pin.aba from Python (us) | ratio |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['joints']} | {r['nq']} | {r['derive_s']} | {r['compile_fd_s']} | {r['ops_forward_dynamics']} | {r['ops_mass_matrix']} | "
            f"{r['ops_bias']} | {r['ops_coriolis_matrix']} | {r['ops_fd_derivatives']} | {r['fd_call_us_median']} {r['fd_call_us_spread']} | "
            f"{r['pin_aba_call_us_median']} | {r['ratio_fd_over_pin_aba']} |"
        )
    return "\n".join(lines)
