"""Same-run comparison of this checkout against another commit's (``python -m bench.compare_commit OLD_TREE``).

``OLD_TREE`` is a work tree of the other commit (``git worktree add /tmp/old <commit>``); each figure is
measured in a fresh process per tree, the trees interleaved, with the same interpreter and packages:
the paper's 120 s scenario in C (median of 7), a batch of 1000 runs x 10 s (median of 2) and
``python -m amv_codegen.sim`` end to end (median of 3).  Prints one JSON object.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_MEASURE = r'''
import json, subprocess, sys, tempfile, time
import numpy as np
from amv_codegen import sim
sim.run(duration=1.0)
t = []
for _ in range(7):
    a = time.perf_counter(); sim.run(); t.append(time.perf_counter() - a)
rng = np.random.default_rng(0)
targets = [[0.7 + 0.2 * rng.random(), 0.5, 1.4] for _ in range(1000)]
sim.run_batch(targets=targets[:4], duration=1.0)
b = []
for _ in range(2):
    a = time.perf_counter(); sim.run_batch(targets=targets, duration=10.0); b.append(time.perf_counter() - a)
c = []
for _ in range(3):
    with tempfile.TemporaryDirectory() as d:
        a = time.perf_counter()
        subprocess.run([sys.executable, "-m", "amv_codegen.sim", "--quiet", "--out", d + "/run"], check=True,
                       stdout=subprocess.DEVNULL)
        c.append(time.perf_counter() - a)
print(json.dumps({"paper_120s_s": t, "batch_1000x10s_s": b, "sim_cli_s": c}))
'''


def measure(tree: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=f"{tree / 'src'}{os.pathsep}{tree}")
    out = subprocess.run([sys.executable, "-c", _MEASURE], check=True, capture_output=True, text=True, cwd=tree, env=env)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    old = Path((argv or sys.argv[1:])[0]).resolve()
    runs = {"old": [], "new": []}
    load0 = os.getloadavg()
    for _ in range(2):  # interleaved
        runs["old"].append(measure(old))
        runs["new"].append(measure(ROOT))
    out = {"load_start": load0, "load_end": os.getloadavg()}
    for key in ("paper_120s_s", "batch_1000x10s_s", "sim_cli_s"):
        o = statistics.median(x for r in runs["old"] for x in r[key])
        n = statistics.median(x for r in runs["new"] for x in r[key])
        out[key] = {"old": round(o, 4), "new": round(n, 4), "new/old": round(n / o, 3)}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
