"""Per-call cost of ``model.forward_dynamics`` from Python, same run, interleaved with ``pin.aba``.

Measured on the benchmark (pelican_2dof, nq = 8), repetitions interleaved:

* ``model.forward_dynamics(chi, dchi, u)``: the public API (``csrc/fastcall.c`` path);
* ``kernel(chi, dchi, u, payload)``: the bound extension call alone (no Model method);
* the plain ctypes binding (:class:`amv_codegen.runtime.compiled.CFunction`: buffer copies, 5 ctypes args);
* ``pin.aba(model, data, q, v, tau)`` from Python on the equivalent Pinocchio model;
* the generated function called from a C loop (``bench/timeloop.c``): the kernel alone.

Overhead = API call - C-loop kernel time.
"""

from __future__ import annotations

import ctypes
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def _per_call_us(fn, calls: int) -> float:
    t = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t) / calls * 1e6


def _stats(xs: list[float]) -> dict:
    return {"median": round(statistics.median(xs), 3), "min": round(min(xs), 3), "max": round(max(xs), 3),
            "raw": [round(x, 4) for x in xs]}


def run(reps: int = 7, calls: int = 20000, log=print) -> dict:
    import pinocchio as pin
    import pinocchio_ref as ref

    from amv_codegen.runtime.model import load_model
    from amv_codegen.runtime.compiled import CFunction, FastCFunction, compile_library, host_cflags

    model = load_model()
    rng = np.random.default_rng(0)
    chi, dchi, u = rng.normal(size=model.nq), rng.normal(size=model.nq), rng.normal(size=model.nq)
    model.forward_dynamics(chi, dchi, u)  # compile + bind
    fast_impl = model._f["forward_dynamics"]
    entry = next(f for f in model.manifest["functions"] if f["name"] == "forward_dynamics")
    lib_path = compile_library([model.directory / f"{entry['symbol']}.c"], tag=model.name)
    lib = ctypes.CDLL(str(lib_path))
    plain = CFunction(lib, entry["symbol"], [int(i["shape"][0]) for i in entry["inputs"]],
                      [tuple(o["shape"]) for o in entry["outputs"]])
    pm, _ = ref.build_pinocchio_model(model.spec)
    pd = pm.createData()
    q, v, tau = chi.copy(), dchi.copy(), u.copy()

    # the kernel alone, from C
    tl = ctypes.CDLL(str(compile_library([ROOT / "bench" / "timeloop.c"], tag="bench-timeloop")))
    tl.amv_bench_time_calls.restype = ctypes.c_double
    tl.amv_bench_time_calls.argtypes = [ctypes.c_void_p] * 5 + [ctypes.c_long]
    fn_addr = ctypes.cast(getattr(lib, entry["symbol"]), ctypes.c_void_p).value
    bufs = [chi.copy(), dchi.copy(), u.copy(), model.payload.copy()]
    out = np.zeros(model.nq)
    arg = (ctypes.c_void_p * 4)(*[b.ctypes.data for b in bufs])
    res = (ctypes.c_void_p * 1)(out.ctypes.data)
    iw = np.zeros(64, dtype=np.int64)
    w = np.zeros(4096)

    kernel = fast_impl.fast if isinstance(fast_impl, FastCFunction) else None
    p = model.payload
    fd = model.forward_dynamics
    series = {"api": [], "kernel_call": [], "ctypes_plain": [], "pin_aba": [], "c_loop": []}
    for _ in range(reps):  # interleaved
        series["api"].append(_per_call_us(lambda: fd(chi, dchi, u), calls))
        if kernel is not None:
            series["kernel_call"].append(_per_call_us(lambda: kernel(chi, dchi, u, p), calls))
        series["ctypes_plain"].append(_per_call_us(lambda: plain(chi, dchi, u, p), calls))
        series["pin_aba"].append(_per_call_us(lambda: pin.aba(pm, pd, q, v, tau), calls))
        n = calls * 10
        series["c_loop"].append(tl.amv_bench_time_calls(fn_addr, ctypes.addressof(arg), ctypes.addressof(res),
                                                        iw.ctypes.data, w.ctypes.data, n) / n * 1e6)
    assert np.allclose(fd(chi, dchi, u), plain(chi, dchi, u, p)[0], rtol=0, atol=0)
    out_stats = {k: _stats(v) for k, v in series.items() if v}
    med = {k: statistics.median(v) for k, v in series.items() if v}
    overheads = [a - c for a, c in zip(series["api"], series["c_loop"])]
    result = {
        "model": model.name,
        "nq": model.nq,
        "reps": reps,
        "calls_per_rep": calls,
        "cflags": " ".join(host_cflags()),
        "us_per_call": out_stats,
        "api_overhead_us": _stats(overheads),
        "ratio_api_over_pin_aba": round(med["api"] / med["pin_aba"], 3),
        "ratio_ctypes_plain_over_api": round(med["ctypes_plain"] / med["api"], 2),
        "ratios_per_rep_api_over_pin_aba": [round(a / b, 3) for a, b in zip(series["api"], series["pin_aba"])],
    }
    log(f"forward_dynamics from Python: {med['api']:.2f} us (overhead {statistics.median(overheads):.2f} us), "
        f"pin.aba {med['pin_aba']:.2f} us, ctypes {med['ctypes_plain']:.2f} us, C loop {med['c_loop']:.3f} us")
    return result


def markdown(r: dict) -> str:
    s = r["us_per_call"]

    def cell(k):
        return f"{s[k]['median']:.2f} [{s[k]['min']:.2f}, {s[k]['max']:.2f}]" if k in s else "n/a"

    o = r["api_overhead_us"]
    return "\n".join([
        f"`{r['model']}` (nq = {r['nq']}), {r['reps']} interleaved repetitions of {r['calls_per_rep']} calls; "
        f"kernels compiled with `{r['cflags']}`.",
        "",
        "| call | us per call, median [min, max] |",
        "| --- | --- |",
        f"| `model.forward_dynamics(chi, dchi, u)` (public API, `csrc/fastcall.c`) | {cell('api')} |",
        f"| bound kernel alone, `kernel(chi, dchi, u, payload)` | {cell('kernel_call')} |",
        f"| plain ctypes binding (buffer copies, ctypes argument conversion; the previous path) | {cell('ctypes_plain')} |",
        f"| `pin.aba(model, data, q, v, tau)` from Python | {cell('pin_aba')} |",
        f"| generated kernel from a C loop (no Python) | {cell('c_loop')} |",
        "",
        f"Overhead of the Python call (API - C loop): median {o['median']:.2f} us [{o['min']:.2f}, {o['max']:.2f}] "
        f"(target <= 2 us). Ratio API / `pin.aba` (same run): {r['ratio_api_over_pin_aba']}; "
        f"plain ctypes / API: {r['ratio_ctypes_plain_over_api']}.",
    ])


if __name__ == "__main__":
    import json

    r = run()
    print(json.dumps(r, indent=2))
    print(markdown(r))
