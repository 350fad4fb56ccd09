"""Tutorial "Sweeps on Dask": a Latin-hypercube study of the z gain and the payload, on a Dask LocalCluster.

Needs the `sweep` extra (pip install 'amv-codegen[sweep]').

    python examples/sweep_dask.py [--out DIR] [--quick]
"""

import shutil
import textwrap

import pyarrow.parquet as pq
from _common import report, setup

from amv_codegen.cli import sweep


def main() -> None:
    """The study; its worker processes import this file, hence the guard below."""
    out, quick = setup("sweep_dask", __doc__)
    # 90 s: the published gains bring the EE under 1 cm after ~63 s, so every run's time_to_1cm is defined
    study = textwrap.dedent(f"""
    [sweep]
    duration = 90.0
    design = "lhs"
    runs = 64
    seed = 1
    chunk_size = 16

    [[parameter]]
    path = "gains.z.kp"
    distribution = "log-uniform"
    low = 5.0
    high = 20.0
    [[parameter]]
    path = "payload.mass"
    range = [0.0, 0.3]

    [metrics]
    keep = ["final_ee_pos_err", "rms_ee_pos_err", "time_to_1cm", "peak_tilt", "saturated_fraction"]
    """)
    spec = out / "study.toml"
    spec.write_text(study)
    target = out / "study"
    shutil.rmtree(target, ignore_errors=True)  # a fresh sweep each time (--resume would continue one)
    # on a LocalCluster of 2 worker processes; the quick mode (the tests') runs the same study on threads, which
    # gives the same results bit for bit (a sweep's results do not depend on the backend) without the cluster's start-up
    backend = [] if quick else ["--dask", "local", "--workers", "2"]
    code = sweep.main([str(spec), "--out", str(target), "--no-replays", "--quiet", *backend])
    if code != 0:
        raise SystemExit(code)
    shutil.copy(target / "sweep.png", out / "sweep.png")

    table = pq.read_table(target / "metrics.parquet").to_pydict()
    t1 = [t for t in table["time_to_1cm"] if t is not None and t == t]  # None/NaN: never stayed within 1 cm
    report(out, {
        "runs": len(table["time_to_1cm"]),
        "runs_within_1cm": len(t1),
        "time_to_1cm_min_s": min(t1) if t1 else None,
        "time_to_1cm_max_s": max(t1) if t1 else None,
        "final_ee_pos_err_max_mm": 1e3 * max(table["final_ee_pos_err"]),
    }, quick=quick)


if __name__ == "__main__":
    main()
