"""Forward-dynamics kernel in a plain C loop: time per call and instructions per call.

Variants, each derived in this run: payload input (the default build), fully
baked (``--no-payload``) and fully parametric (``--parametric-inertia``).
Time: ``clock_gettime`` around 200k calls with varying inputs, median of 7
runs. Instructions: ``valgrind --tool=callgrind`` of 10k vs 20k calls, the
difference / 10k (removes start-up), when valgrind is installed.
"""

from __future__ import annotations

import json
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "src" / "amv_codegen" / "models" / "pelican_2dof.toml"
# The runtime's own flags (amv_codegen.runtime.compiled), without those of a shared library.
sys.path.insert(0, str(ROOT / "src"))
from amv_codegen.runtime.compiled import host_cflags

CFLAGS = [f for f in host_cflags() if f not in ("-fPIC", "-shared")]
KERNELS = ("forward_dynamics", "fd_commands", "ff_forward_dynamics", "ff_fd_commands")

DRIVER = r"""#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "%(hdr)s"
%(defaults)s
int main(int argc, char** argv) {
  long n = atol(argv[1]);
  double chi[%(nq)d], dchi[%(nq)d], u[%(nq)d], pl[4] = {0.1, 0.01, 0.0, 0.02}, out[%(nq)d], par[%(npar)d], acc = 0;
  double q[%(nq)d + 1], quat[4] = {0.1, -0.2, 0.3, 0.9}, qn = sqrt(0.95); /* the free flyer's [p; unit quaternion; joints] */
  static double sc[1024][%(nsc)d];
  static const int idx[%(nsc2)d] = {%(idx)s};
  for (int i = 0; i < %(npar)d; ++i) par[i] = %(pardef)s;
  for (int i = 0; i < %(nq)d; ++i) { chi[i] = 0.1 * i; dchi[i] = 0.05 * i; u[i] = 0.3 * i; }
  for (int i = 0; i < 3; ++i) q[i] = chi[i];
  for (int i = 0; i < 4; ++i) q[3 + i] = quat[i] / qn;
  for (int i = 6; i < %(nq)d; ++i) q[i + 1] = chi[i];
  for (int k = 0; k < 1024; ++k) { /* sc of the varied chi, precomputed: the caller supplies it */
    for (int j = 0; j < %(nsc2)d; ++j) {
      double a = (idx[j] == 4) ? 1e-7 * (double)k : chi[idx[j]];
      sc[k][2 * j] = sin(a);
      sc[k][2 * j + 1] = cos(a);
    }
  }
  const double* arg[6] = {%(args)s};
  double* res[1] = {out};
  struct timespec t0, t1;
  clock_gettime(CLOCK_MONOTONIC, &t0);
  for (long k = 0; k < n; ++k) {
    %(vary)s
    %(set_sc)s
    %(fn)s(arg, res, 0, 0, 0);
    acc += out[0];
  }
  clock_gettime(CLOCK_MONOTONIC, &t1);
  printf("%%.6f %%g\n", ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / (double)n, acc);
  return 0;
}
"""

_ARG = {"chi": "chi", "dchi": "dchi", "u": "u", "c": "u", "payload": "pl", "inertial": "par", "sc": "sc[0]", "q": "q", "v": "dchi"}


def _build(tmp: Path, flag: list[str], tag: str) -> dict:
    """Derive one variant; a driver executable per kernel of KERNELS: ``{kernel: (exe, info)}``."""
    out = tmp / tag
    subprocess.run([sys.executable, "-m", "derive", str(MODEL), "--out", str(out), "--quiet", *flag], check=True, cwd=ROOT)
    d = out / "pelican_2dof"
    manifest = json.loads((d / "MANIFEST.json").read_text())
    defaults = manifest.get("inertial_defaults") or [0.0]
    idx = manifest["trig_index"]
    built = {}
    for kernel in KERNELS:
        f = next(x for x in manifest["functions"] if x["name"] == kernel)
        names = [i["name"] for i in f["inputs"]]
        npar = f["inputs"][-1]["shape"][0] if names[-1] == "inertial" else 1
        text = DRIVER % {
            "hdr": f["symbol"] + ".h", "nq": manifest["nq"], "npar": npar, "fn": f["symbol"],
            "pardef": "0.0" if npar == 1 else "defaults[i]",
            "defaults": "static const double defaults[] = {" + ", ".join(repr(x) for x in defaults) + "};" if npar > 1 else "",
            "nsc": 2 * len(idx), "nsc2": len(idx), "idx": ", ".join(map(str, idx)),
            "args": ", ".join(_ARG[nm] for nm in names),
            "set_sc": f"arg[{names.index('sc')}] = sc[k & 1023];" if "sc" in names else "",
            # vary the pitch (ZYX) or the last joint (the free flyer's M(q) depends on the joints only)
            "vary": f"q[{manifest['nq']}] = 1e-7 * (double)(k & 1023);" if names[0] == "q" else "chi[4] = 1e-7 * (double)(k & 1023);",
        }
        src = tmp / f"driver_{tag}_{kernel}.c"
        src.write_text(text)
        exe = tmp / f"{kernel}_{tag}"
        subprocess.run(["cc", *CFLAGS, "-I", str(d), "-o", str(exe), str(src), str(d / f"{f['symbol']}.c"), "-lm"], check=True)
        built[kernel] = (exe, {"ops": f["operations"]["total"], "trig": f["operations"]["trig"],
                               "instructions_casadi": f["instructions"]})
    return built


def _time(exe: Path, n: int = 200_000, reps: int = 7) -> list[float]:
    return [float(subprocess.run([str(exe), str(n)], check=True, capture_output=True, text=True).stdout.split()[0]) for _ in range(reps)]


def _callgrind(exe: Path, n: int) -> int | None:
    if not shutil.which("valgrind"):
        return None
    with tempfile.TemporaryDirectory() as tmp:
        res = subprocess.run(
            ["valgrind", "--tool=callgrind", f"--callgrind-out-file={tmp}/cg.out", str(exe), str(n)], capture_output=True, text=True
        )
        m = re.search(r"Collected : (\d+)", res.stderr)
        return int(m.group(1)) if m else None


def run(log=print) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        variants = (("baked", ["--no-payload"]), ("payload", []), ("parametric", ["--parametric-inertia"]))
        builds = {}
        for tag, flag in variants:
            for kernel, b in _build(tmp, flag, tag).items():
                builds[(kernel, tag)] = b
        times = {key: [] for key in builds}
        for _ in range(3):  # interleave the variants
            for key, (exe, _) in builds.items():
                times[key] += _time(exe, reps=3)
        for (kernel, tag), (exe, info) in builds.items():
            a, b = _callgrind(exe, 10_000), _callgrind(exe, 20_000)
            ins = None if a is None or b is None else (b - a) / 10_000
            t = times[(kernel, tag)]
            row = {"kernel": kernel, "variant": tag, **info, "ns_per_call_median": round(statistics.median(t), 1),
                   "ns_spread": [round(min(t), 1), round(max(t), 1)], "instructions_per_call": ins}
            log(json.dumps(row))
            rows.append(row)
    for r in rows:
        base = next(b for b in rows if b["variant"] == "baked" and b["kernel"] == r["kernel"])
        r["time_ratio_vs_baked"] = round(r["ns_per_call_median"] / base["ns_per_call_median"], 2)
    return rows


ANCHOR = {"aba_traced_instructions": 1130, "aba_traced_us": 0.24, "pin_cpp_aba_us": 2.5}


def markdown(rows: list[dict]) -> str:
    lines = [
        f"Plain C loop over the generated kernels (`cc {' '.join(CFLAGS)}`, the runtime's flags), 200k calls per run with "
        "varying inputs, median of 9 runs interleaved across variants; x86 instructions from callgrind (20k minus 10k calls). "
        "`forward_dynamics(chi, dchi, u)` computes its 10 sines and cosines (psi, theta, phi, 2 joints); `fd_commands(chi, sc, "
        "dchi, c)` is the closed loop's plant, which takes them as the input `sc` (the rollout gets them by angle addition). "
        "`ff_forward_dynamics(q, v, u)` and `ff_fd_commands(q, v, c)` are the free flyer's (Pinocchio's FreeFlyer coordinates, "
        "docs/conventions.md): a unit quaternion, no base trigonometry, the 4 sines and cosines of the 2 joints computed inside. "
        f"Fixed anchors quoted from issue 5 (not re-measured here): Pinocchio ABA traced into CasADi C ~{ANCHOR['aba_traced_instructions']} "
        f"instructions / ~{ANCHOR['aba_traced_us']} us (its free-flyer base is a quaternion: only the 2 joints need sin/cos); "
        f"Pinocchio C++ `aba` ~{ANCHOR['pin_cpp_aba_us']} us.",
        "",
        "| kernel | variant | ops (sin/cos) | CasADi instructions | ns per call (median [min, max]) | x86 instructions per call | time vs baked | CasADi instr. vs traced ABA | time vs traced ABA | time vs C++ aba |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        ins = "n/a" if r["instructions_per_call"] is None else f"{r['instructions_per_call']:.0f}"
        us = r["ns_per_call_median"] / 1000
        lines.append(
            f"| `{r['kernel']}` | {r['variant']} | {r['ops']} ({r['trig']}) | {r['instructions_casadi']} | {r['ns_per_call_median']} {r['ns_spread']} | {ins} | "
            f"{r['time_ratio_vs_baked']} | {r['instructions_casadi'] / ANCHOR['aba_traced_instructions']:.2f} | "
            f"{us / ANCHOR['aba_traced_us']:.2f} | {us / ANCHOR['pin_cpp_aba_us']:.2f} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    rows = run()
    print(markdown(rows))
