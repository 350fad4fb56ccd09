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
CFLAGS = ["-O3", "-std=c99"]

DRIVER = r"""#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "%(hdr)s"
int main(int argc, char** argv) {
  long n = atol(argv[1]);
  double chi[%(nq)d], dchi[%(nq)d], u[%(nq)d], pl[4] = {0.1, 0.01, 0.0, 0.02}, out[%(nq)d], par[%(npar)d], acc = 0;
  for (int i = 0; i < %(npar)d; ++i) par[i] = %(pardef)s;
  for (int i = 0; i < %(nq)d; ++i) { chi[i] = 0.1 * i; dchi[i] = 0.05 * i; u[i] = 0.3 * i; }
  const double* arg[5] = {chi, dchi, u, pl, par};
  double* res[1] = {out};
  struct timespec t0, t1;
  clock_gettime(CLOCK_MONOTONIC, &t0);
  for (long k = 0; k < n; ++k) {
    chi[4] = 1e-7 * (double)(k & 1023);
    %(fn)s(arg, res, 0, 0, 0);
    acc += out[0];
  }
  clock_gettime(CLOCK_MONOTONIC, &t1);
  printf("%%.6f %%g\n", ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / (double)n, acc);
  return 0;
}
"""


def _build(tmp: Path, flag: list[str], tag: str) -> tuple[Path, dict]:
    out = tmp / tag
    subprocess.run([sys.executable, "-m", "derive", str(MODEL), "--out", str(out), "--quiet", *flag], check=True, cwd=ROOT)
    d = out / "pelican_2dof"
    manifest = json.loads((d / "MANIFEST.json").read_text())
    f = next(x for x in manifest["functions"] if x["name"] == "forward_dynamics")
    npar = f["inputs"][-1]["shape"][0] if f["inputs"][-1]["name"] == "inertial" else 1
    defaults = manifest.get("inertial_defaults") or [0.0]
    src = tmp / f"driver_{tag}.c"
    pardef = "0.0" if npar == 1 else "defaults[i]"
    text = DRIVER % {"hdr": f["symbol"] + ".h", "nq": manifest["nq"], "npar": npar, "fn": f["symbol"], "pardef": pardef}
    if npar > 1:
        text = text.replace("int main(", "static const double defaults[] = {" + ", ".join(repr(x) for x in defaults) + "};\nint main(")
    src.write_text(text)
    exe = tmp / f"fd_{tag}"
    subprocess.run(["cc", *CFLAGS, "-I", str(d), "-o", str(exe), str(src), str(d / f"{f['symbol']}.c"), "-lm"], check=True)
    return exe, {"ops": f["operations"]["total"], "instructions_casadi": f["instructions"]}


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
        builds = {tag: _build(tmp, flag, tag) for tag, flag in (("baked", ["--no-payload"]), ("payload", []), ("parametric", ["--parametric-inertia"]))}
        times = {tag: [] for tag in builds}
        for _ in range(3):  # interleave the variants
            for tag, (exe, _) in builds.items():
                times[tag] += _time(exe, reps=3)
        for tag, (exe, info) in builds.items():
            a, b = _callgrind(exe, 10_000), _callgrind(exe, 20_000)
            ins = None if a is None or b is None else (b - a) / 10_000
            row = {"variant": tag, **info, "ns_per_call_median": round(statistics.median(times[tag]), 1),
                   "ns_spread": [round(min(times[tag]), 1), round(max(times[tag]), 1)], "instructions_per_call": ins}
            log(json.dumps(row))
            rows.append(row)
    base = next(r for r in rows if r["variant"] == "baked")
    for r in rows:
        r["time_ratio_vs_baked"] = round(r["ns_per_call_median"] / base["ns_per_call_median"], 2)
    return rows


ANCHOR = {"aba_traced_instructions": 1130, "aba_traced_us": 0.24, "pin_cpp_aba_us": 2.5}


def markdown(rows: list[dict]) -> str:
    lines = [
        "Plain C loop over the generated `forward_dynamics` (`cc -O3 -std=c99`), 200k calls per run with varying inputs, "
        "median of 9 runs interleaved across variants; instructions from callgrind (20k minus 10k calls). "
        f"Fixed anchors quoted from issue 5 (not re-measured here): Pinocchio ABA traced into CasADi C ~{ANCHOR['aba_traced_instructions']} "
        f"instructions / ~{ANCHOR['aba_traced_us']} us; Pinocchio C++ `aba` ~{ANCHOR['pin_cpp_aba_us']} us.",
        "",
        "| variant | ops | CasADi instructions | ns per call (median [min, max]) | x86 instructions per call | time vs baked | CasADi instr. vs traced ABA | time vs C++ aba |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        ins = "n/a" if r["instructions_per_call"] is None else f"{r['instructions_per_call']:.0f}"
        lines.append(
            f"| {r['variant']} | {r['ops']} | {r['instructions_casadi']} | {r['ns_per_call_median']} {r['ns_spread']} | {ins} | "
            f"{r['time_ratio_vs_baked']} | {r['instructions_casadi'] / ANCHOR['aba_traced_instructions']:.2f} | "
            f"{r['ns_per_call_median'] / 1000 / ANCHOR['pin_cpp_aba_us']:.2f} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    rows = run()
    print(markdown(rows))
