"""``amv_codegen.sweep``: specifications, designs, chunked execution (threads and a real Dask LocalCluster), Zarr/Parquet
storage, resume after ``kill -9``, and the ``amv-sweep`` command line.

Small sweeps (1-2 s runs, 8-60 runs, chunks of 2-4) keep this module within about a minute; the
throughput of the two backends is measured by ``python -m bench.sweep``, not here.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from amv_codegen import sim
from amv_codegen.spec.config import ConfigError
from amv_codegen.sweep.chunk import run_inputs, run_metrics, run_series, series_rows
from amv_codegen.sweep.design import Parameter, design_values, unit_samples
from amv_codegen.sweep.execute import run_sweep
from amv_codegen.sweep.plan import plan_sweep
from amv_codegen.sweep.spec import SCALAR_METRICS, load_sweep_spec
from amv_codegen.sweep.store import DONE, OutputDirError, open_results, read_metrics

pytestmark = pytest.mark.tools("cc")

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"

GRID = """
[sweep]
name = "grid"
duration = 1.5
chunk_size = {chunk}

[[parameter]]
path = "gains.z.kp"
values = [8.0, 12.0]
[[parameter]]
path = "payload.mass"
range = [0.0, 0.2]
num = 2
[[parameter]]
path = "scenario.ee_position_desired[0]"
values = [0.70, 0.80]

[metrics]
keep = ["final_ee_pos_err", "peak_ee_pos_err", "rms_ee_pos_err", "time_to_1cm", "peak_tilt", "saturated_fraction",
        "final_chi", "final_dchi"]
time_series = ["ee_pos_err_norm", "tilt", "chi"]
every = 0.25
"""

LHS = """
[sweep]
name = "lhs"
duration = {duration}
design = "lhs"
runs = {runs}
seed = 7
chunk_size = {chunk}

[[parameter]]
path = "gains.xy.kp[0]"
distribution = "log-uniform"
low = 6.0
high = 14.0
[[parameter]]
path = "scenario.base_position0[2]"
distribution = "normal"
mean = 2.0
std = 0.05
low = 1.9
high = 2.1
[[parameter]]
path = "gains.joint.kp1[1]"
range = [40.0, 60.0]

[metrics]
time_series = ["ee_pos_err_norm"]
every = 0.5
"""


def _spec(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(SRC) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _cli(*args, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "amv_codegen.sweep", *map(str, args)], capture_output=True, text=True,
                          env=_env(), timeout=300, **kw)


def _same_outputs(a: Path, b: Path) -> None:
    """The Zarr stores (every variable, coordinate and attribute) and the Parquet tables of two outputs are equal."""
    import xarray as xr

    za, zb = open_results(a).load(), open_results(b).load()
    xr.testing.assert_identical(za, zb)
    ta, tb = read_metrics(a), read_metrics(b)
    assert ta.num_rows == za.sizes["run"] and ta.equals(tb)
    assert ta.column("run").to_pylist() == list(range(ta.num_rows))  # each run once


# --------------------------------------------------------------------------- designs


def test_latin_hypercube_puts_one_point_in_each_stratum_of_every_parameter():
    u = unit_samples("lhs", 50, 3, seed=11)
    assert u.shape == (50, 3) and np.all((u >= 0) & (u < 1))
    for j in range(3):
        assert sorted(np.floor(u[:, j] * 50).astype(int).tolist()) == list(range(50))
    assert np.array_equal(u, unit_samples("lhs", 50, 3, seed=11))
    assert not np.array_equal(u, unit_samples("lhs", 50, 3, seed=12))


def test_distributions_map_the_unit_interval_onto_their_support():
    u = np.linspace(0.0, 1.0 - 1e-12, 1001)
    lu = Parameter("x", "log-uniform", low=0.1, high=10.0).quantile(u)
    assert lu[0] == pytest.approx(0.1) and lu[-1] == pytest.approx(10.0) and np.all(np.diff(lu) > 0)
    assert lu[500] == pytest.approx(1.0, rel=1e-2)  # the geometric middle
    tn = Parameter("x", "normal", mean=1.0, std=2.0, low=0.0, high=1.5).quantile(u)
    assert np.all((tn >= 0.0) & (tn <= 1.5)) and np.all(np.diff(tn) > 0)
    n = Parameter("x", "normal", mean=1.0, std=2.0).quantile(np.array([0.5, 0.0]))
    assert n[0] == pytest.approx(1.0) and np.isfinite(n[1])
    v = Parameter("x", "values", values=(1.0, 2.0, 3.0)).quantile(np.array([0.0, 0.34, 0.99]))
    assert v.tolist() == [1.0, 2.0, 3.0]


def test_grid_is_the_full_product_first_parameter_slowest():
    params = (Parameter("a", "values", values=(1.0, 2.0)), Parameter("b", "range", low=0.0, high=1.0, num=3))
    n, (a, b) = design_values("grid", params, runs=None, seed=0)
    assert n == 6 and a.tolist() == [1, 1, 1, 2, 2, 2] and b.tolist() == [0, 0.5, 1, 0, 0.5, 1]


def test_random_design_is_seeded():
    params = (Parameter("a", "uniform", low=-1.0, high=1.0),)
    _, (x,) = design_values("random", params, runs=100, seed=3)
    _, (y,) = design_values("random", params, runs=100, seed=3)
    assert np.array_equal(x, y) and np.all(np.abs(x) <= 1.0) and x.std() > 0.4


# --------------------------------------------------------------------------- specification errors


@pytest.mark.parametrize("body, field, value", [
    ('[sweep]\n[[parameter]]\npath = "gains.z.kq"\nvalues = [1.0]\n', "parameter[0].path", "'gains.z.kq'"),
    ('[sweep]\n[[parameter]]\npath = "payload.mass"\nvalues = []\n', "parameter[0].values", "[]"),
    ('[sweep]\n[[parameter]]\npath = "payload.mass"\nrange = [1.0, 0.0]\nnum = 2\n', "parameter[0].range", "[1.0, 0.0]"),
    ('[sweep]\n[[parameter]]\npath = "payload.mass"\ndistribution = "uniform"\nlow = 0.0\nhigh = 1.0\n',
     "parameter[0].distribution", "'uniform'"),
    ('[sweep]\ndesign = "sobol"\n[[parameter]]\npath = "payload.mass"\nvalues = [0.0]\n', "sweep.design", "'sobol'"),
    ('[sweep]\ndesign = "lhs"\n[[parameter]]\npath = "payload.mass"\nvalues = [0.0]\n', "sweep.runs", "None"),
    ('[sweep]\nchunk_size = 0\n[[parameter]]\npath = "payload.mass"\nvalues = [0.0]\n', "sweep.chunk_size", "0"),
    ('[sweep]\n[[parameter]]\npath = "payload.mass"\nvalues = [0.0]\n[metrics]\nkeep = ["final_err"]\n',
     "metrics.keep[0]", "'final_err'"),
    ('[sweep]\n[[parameter]]\npath = "payload.mass"\nvalues = [0.0]\n[metrics]\ntime_series = ["tilt"]\nevery = 0.0015\n',
     "metrics.every", "0.0015"),
    ('[sweep]\n[[parameter]]\npath = "payload.mass"\nvalues = [0.0, -0.5]\n', "parameter[0].values", "-0.5"),
    ('[sweep]\n[[parameter]]\npath = "gains.clik.k[1]"\nvalues = [1.0, 0.0]\n', "parameter[0].values", "0.0"),
    ('[sweep]\n[[parameter]]\npath = "scenario.q0[2]"\nvalues = [0.1]\n', "parameter[0].path", "'scenario.q0[2]'"),
    ('[sweep]\n[[parameter]]\npath = "scenario.base_euler0[1]"\nvalues = [0.0, 1.6]\n', "parameter[0].values", "1.6"),
    ('[sweep]\n[[parameter]]\npath = "scenario.ee_position_desired"\nvalues = [0.7]\n', "parameter[0].path",
     "'scenario.ee_position_desired'"),
    ('[sweep]\nduration = 1.0\nbogus = 1\n[[parameter]]\npath = "payload.mass"\nvalues = [0.0]\n', "sweep.bogus", "1"),
])
def test_bad_specification_is_one_line_naming_file_key_and_value(tmp_path, capsys, body, field, value):
    spec = _spec(tmp_path, body)
    with pytest.raises(ConfigError) as exc:
        plan_sweep(load_sweep_spec(spec))
    assert exc.value.field == field
    msg = str(exc.value)
    assert msg.startswith(f"{spec}: field '{field}' = ") and value in msg
    from amv_codegen.cli.sweep import main

    out = tmp_path / "out"
    assert main([str(spec), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0] and not out.exists()


# --------------------------------------------------------------------------- results


def test_thread_sweep_equals_single_runs_bit_for_bit(tmp_path, model):
    plan = plan_sweep(load_sweep_spec(_spec(tmp_path, GRID.format(chunk=3))))
    assert plan.n_runs == 8 and plan.n_chunks == 3
    summary = run_sweep(plan, tmp_path / "out", workers=2)
    assert summary["runs"] == summary["runs_stored"] == 8 and summary["ok"] == 8
    ds = open_results(tmp_path / "out").load()
    table = read_metrics(tmp_path / "out").to_pydict()
    keep = series_rows(plan.n_periods, plan.every_rows)
    assert ds["time"].values.tolist() == pytest.approx(keep * 1e-3)
    for i in range(plan.n_runs):
        kw = run_inputs(plan.config, plan.bindings, plan.values, i)
        m = model.with_payload(kw["payload"][0], kw["payload"][1:])
        r = sim.run(kw["scenario"], model=m, target=kw.get("target"))
        assert r.status == "ok" and bool(ds["ok"][i]) and int(ds["rows"][i]) == r.t.size
        want = run_metrics(r.t, r.ee_pos, r.target, r.chi, r.saturated)
        for name in SCALAR_METRICS:
            got = float(ds[name][i])
            assert got == want[name] or (np.isnan(got) and np.isnan(want[name])), name
            assert table[name][i] == (None if np.isnan(want[name]) else want[name]), name
        assert np.array_equal(ds["final_chi"][i].values, r.chi[-1]) and np.array_equal(ds["final_dchi"][i].values, r.dchi[-1])
        for name in ("ee_pos_err_norm", "tilt", "chi"):
            assert np.array_equal(ds[f"series.{name}"][i].values, run_series(name, keep, r.ee_pos, r.target, r.chi))
        # the parameters are the coordinates and the Parquet columns
        assert table["gains.z.kp"][i] == float(ds["gains.z.kp"][i]) == r.gains.z.kp
        assert table["payload.mass"][i] == kw["payload"][0]
        assert float(ds["scenario.ee_position_desired[0]"][i]) == r.target[0]
    # the grid moved every parameter: the runs differ
    assert len(set(table["final_ee_pos_err"])) == 8


def test_results_do_not_depend_on_the_chunking(tmp_path):
    a = plan_sweep(load_sweep_spec(_spec(tmp_path, LHS.format(duration=1.0, runs=12, chunk=5), "a.toml")))
    b = plan_sweep(load_sweep_spec(_spec(tmp_path, LHS.format(duration=1.0, runs=12, chunk=2), "b.toml")))
    assert a.spec_hash != b.spec_hash  # the chunk size is part of the layout
    run_sweep(a, tmp_path / "a", workers=2)
    run_sweep(b, tmp_path / "b", workers=1)
    ta, tb = read_metrics(tmp_path / "a"), read_metrics(tmp_path / "b")
    assert ta.equals(tb)
    za, zb = open_results(tmp_path / "a").load(), open_results(tmp_path / "b").load()
    assert np.array_equal(za["series.ee_pos_err_norm"].values, zb["series.ee_pos_err_norm"].values)


@pytest.fixture(scope="module")
def dask_client():
    """A real LocalCluster: 2 worker processes (one thread each) on localhost."""
    import distributed

    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, silence_logs=40)
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()


def test_local_cluster_of_two_processes_equals_the_thread_backend(tmp_path, dask_client):
    plan = plan_sweep(load_sweep_spec(_spec(tmp_path, LHS.format(duration=1.5, runs=24, chunk=4))))
    pids = set(dask_client.run(os.getpid).values())
    assert len(pids) == 2 and os.getpid() not in pids  # separate processes
    run_sweep(plan, tmp_path / "threads", workers=2)
    s = run_sweep(plan, tmp_path / "dask", backend="dask", client=dask_client)
    assert "dask" in s["backend"] and s["chunks_run_this_session"] == plan.n_chunks
    _same_outputs(tmp_path / "threads", tmp_path / "dask")
    # the same cluster by its address, from another process: amv-sweep --scheduler
    addr = dask_client.scheduler.address
    p = _cli(plan.spec.source, "--out", tmp_path / "addr", "--scheduler", addr, "--no-plot")
    assert p.returncode == 0, p.stderr
    assert f"dask {addr} (2 workers)" in p.stdout
    _same_outputs(tmp_path / "threads", tmp_path / "addr")


def test_unreachable_scheduler_is_one_line_and_leaves_no_output(tmp_path):
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    spec = _spec(tmp_path, LHS.format(duration=0.5, runs=4, chunk=2))
    p = _cli(spec, "--out", tmp_path / "o", "--scheduler", f"tcp://127.0.0.1:{port}")
    assert p.returncode == 1 and "cannot connect" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_cli_dask_local_workers_and_resume_of_a_finished_sweep(tmp_path):
    spec = _spec(tmp_path, LHS.format(duration=1.0, runs=8, chunk=4))
    p = _cli(spec, "--out", tmp_path / "d", "--dask", "local", "--workers", "2")
    assert p.returncode == 0, p.stderr
    assert "8 runs, 8 ok" in p.stdout and "(2 workers)" in p.stdout and "8/8 runs (100%)" in p.stderr
    summary = json.loads((tmp_path / "d" / "summary.json").read_text())
    assert summary["ok"] == 8 and len(summary["worst"]) == 5 and summary["figure"] == "sweep.png"
    assert (tmp_path / "d" / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "sweep.png" in (tmp_path / "d" / "report.md").read_text()
    p = _cli(spec, "--out", tmp_path / "t", "--quiet", "--no-plot")
    assert p.returncode == 0 and p.stdout == "" and p.stderr == ""
    _same_outputs(tmp_path / "d", tmp_path / "t")
    again = _cli(spec, "--out", tmp_path / "t", "--resume")
    assert again.returncode == 0 and "0 chunks run" in again.stdout
    _same_outputs(tmp_path / "d", tmp_path / "t")


def test_kill_9_mid_sweep_then_resume_equals_an_uninterrupted_sweep(tmp_path):
    spec = _spec(tmp_path, LHS.format(duration=2.0, runs=60, chunk=2))
    n_chunks = 30
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "amv_codegen.sweep", str(spec), "--out", str(out), "--workers", "1",
                             "--quiet"], env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    done = 0
    while time.monotonic() < deadline and proc.poll() is None:
        done = len(list((out / DONE).glob("chunk-*.json"))) if (out / DONE).is_dir() else 0
        if done >= 3:
            break
        time.sleep(0.002)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read()
    at_kill = len(list((out / DONE).glob("chunk-*.json")))
    assert 3 <= at_kill < n_chunks, at_kill
    assert not (out / "summary.json").exists()
    refused = _cli(spec, "--out", out)  # without --resume: refused, nothing changed
    assert refused.returncode == 2 and "pass --resume" in refused.stderr
    assert len(list((out / DONE).glob("chunk-*.json"))) == at_kill
    resumed = _cli(spec, "--out", out, "--resume", "--workers", "2")
    assert resumed.returncode == 0, resumed.stderr
    assert f"{n_chunks - at_kill} chunks run" in resumed.stdout
    assert _cli(spec, "--out", tmp_path / "whole", "--quiet").returncode == 0
    _same_outputs(out, tmp_path / "whole")


def test_worker_killed_mid_task_is_retried_without_duplicates(tmp_path):
    """kill -9 of a worker process while it runs a chunk: the scheduler reruns the task, each run is stored once."""
    import distributed
    import threading

    plan = plan_sweep(load_sweep_spec(_spec(tmp_path, LHS.format(duration=10.0, runs=8, chunk=2))))
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, silence_logs=50)
    client = distributed.Client(cluster)
    killed = []
    try:
        pids = client.run(os.getpid)  # worker address -> pid

        def killer():
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and not killed:
                busy = {w: ts for w, ts in client.processing().items() if ts}
                if busy:
                    w = sorted(busy)[0]
                    os.kill(pids[w], signal.SIGKILL)
                    killed.append(w)
                    return
                time.sleep(0.01)

        t = threading.Thread(target=killer)
        t.start()
        s = run_sweep(plan, tmp_path / "dask", backend="dask", client=client)
        t.join()
    finally:
        client.close()
        cluster.close()
    assert killed and s["runs_stored"] == plan.n_runs == 8 and s["ok"] == 8
    run_sweep(plan, tmp_path / "threads", workers=2)
    _same_outputs(tmp_path / "dask", tmp_path / "threads")


# --------------------------------------------------------------------------- the output directory


def test_output_directory_is_never_taken_from_its_owner(tmp_path):
    spec = _spec(tmp_path, LHS.format(duration=0.5, runs=4, chunk=2))
    plan = plan_sweep(load_sweep_spec(spec))
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(OutputDirError, match="not a sweep output"):
        run_sweep(plan, foreign, resume=True)
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(OutputDirError, match="not a directory"):
        run_sweep(plan, afile)
    run_sweep(plan, tmp_path / "out")
    before = {p: p.stat().st_mtime_ns for p in (tmp_path / "out").rglob("*")}
    other = plan_sweep(load_sweep_spec(_spec(tmp_path, LHS.format(duration=0.6, runs=4, chunk=2), "other.toml")))
    with pytest.raises(OutputDirError, match="another specification"):
        run_sweep(other, tmp_path / "out", resume=True)
    with pytest.raises(OutputDirError, match="pass --resume"):
        run_sweep(plan, tmp_path / "out")
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "out").rglob("*")} == before
    p = _cli(other.spec.source, "--out", tmp_path / "out", "--resume")
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "another specification" in p.stderr


def test_cli_only_reruns_one_run_alone(tmp_path):
    spec = _spec(tmp_path, GRID.format(chunk=4))
    out = tmp_path / "sweep"
    assert _cli(spec, "--out", out, "--quiet").returncode == 0
    p = _cli(spec, "--only", 5, "--out", tmp_path / "run5")
    assert p.returncode == 0, p.stderr
    s = json.loads((tmp_path / "run5" / "summary.json").read_text())
    ds = open_results(out)
    assert s["final_ee_pos_err_norm_m"] == float(ds["final_ee_pos_err"][5])
    assert s["target"][0] == float(ds["scenario.ee_position_desired[0]"][5])
    bad = _cli(spec, "--only", 99, "--out", tmp_path / "run99")
    assert bad.returncode == 2 and "runs 0 .. 7" in bad.stderr and not (tmp_path / "run99").exists()


@pytest.mark.parametrize("argv, match", [
    (["--workers", "0"], "--workers must be >= 1"),
    (["--scheduler", "tcp://127.0.0.1:1", "--dask", "local"], "do not combine"),
    (["--dask", "remote"], "invalid choice"),
])
def test_cli_bad_options(tmp_path, capsys, argv, match):
    from amv_codegen.cli.sweep import main

    spec = _spec(tmp_path, LHS.format(duration=0.5, runs=4, chunk=2))
    assert main([str(spec), "--out", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err
    assert match in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "o").exists()


ROOTS = """
[sweep]
duration = 0.6
chunk_size = 3
[[parameter]]
path = "limits.tilt"
values = [0.002, 0.5]
[[parameter]]
path = "scenario.q0[0]"
values = [0.0, 0.2]
[[parameter]]
path = "scenario.ee_euler_desired[0]"
values = [0.0, 0.3]
[[parameter]]
path = "payload.com[2]"
values = [0.05]
[[parameter]]
path = "payload.mass"
values = [0.2]
[metrics]
keep = ["final_chi", "saturated_fraction"]
"""


def test_every_kind_of_path_reaches_the_simulation(tmp_path, model):
    from amv_codegen.sweep.chunk import run_chunk

    plan = plan_sweep(load_sweep_spec(_spec(tmp_path, ROOTS)))
    assert plan.n_runs == 8
    out = {k: np.concatenate([run_chunk(plan.job(c))[k] for c in range(plan.n_chunks)]) for k in ("final_chi", "saturated_fraction")}
    for i in range(plan.n_runs):
        kw = run_inputs(plan.config, plan.bindings, plan.values, i)
        assert kw["scenario"].limits.tilt == plan.values[0][i] and kw["scenario"].scenario.q0[0] == plan.values[1][i]
        assert kw["payload"] == [0.2, 0.0, 0.0, 0.05]
        r = sim.run(kw["scenario"], model=model.with_payload(0.2, [0.0, 0.0, 0.05]), target=kw.get("target"))
        assert np.array_equal(out["final_chi"][i], r.chi[-1])
        assert out["saturated_fraction"][i] == np.count_nonzero(r.saturated) / r.t.size
    assert len({tuple(c) for c in out["final_chi"]}) == 8  # every parameter changed the trajectory
    sat = out["saturated_fraction"]
    assert sat[:4].min() > sat[4:].max()  # the 0.002 rad tilt bound (runs 0-3) binds more than 0.5 rad


def test_sweeps_page_example_specification_is_valid(tmp_path):
    import re

    text = (ROOT / "docs" / "sweeps.md").read_text()
    body = re.search(r"```toml\n(.*?)```", text, re.S).group(1)
    plan = plan_sweep(load_sweep_spec(_spec(tmp_path, body)))
    assert plan.n_runs == 1000 and plan.n_chunks == 16 and plan.every_rows == 100
    kp, mass = plan.values
    assert 5.0 <= kp.min() and kp.max() <= 20.0 and 0.0 <= mass.min() and mass.max() <= 0.3


# --------------------------------------------------------------------------- inertial parameters (--parametric-inertia)

INERTIA = """
[sweep]
model = "{model}"
duration = 1.0
design = "lhs"
runs = 6
seed = 3
chunk_size = 4
[[parameter]]
path = "inertia.upper_arm.mass"
range = [0.05, 0.09]
[[parameter]]
path = "inertia.base.inertia[2]"
distribution = "uniform"
low = 2.0
high = 2.48
[[parameter]]
path = "inertia.gripper.com[0]"
range = [0.04, 0.07]
[[parameter]]
path = "inertia.base.mass"
distribution = "normal"
mean = 2.0
std = 0.1
low = 1.8
high = 2.2
[[parameter]]
path = "payload.mass"
range = [0.0, 0.1]
[metrics]
keep = ["final_ee_pos_err", "peak_ee_pos_err", "rms_ee_pos_err", "time_to_1cm", "peak_tilt", "saturated_fraction",
        "final_chi", "final_dchi"]
"""


def test_inertia_sweep_equals_single_runs_of_the_parametric_model_bit_for_bit(tmp_path, parametric_model, dask_client):
    from amv_codegen.sweep.chunk import run_model

    spec = _spec(tmp_path, INERTIA.format(model=parametric_model.directory))
    plan = plan_sweep(load_sweep_spec(spec))
    run_sweep(plan, tmp_path / "threads", workers=2)
    ds = open_results(tmp_path / "threads").load()
    table = read_metrics(tmp_path / "threads").to_pydict()
    defaults = np.asarray(parametric_model.manifest["inertial_defaults"])
    for i in range(plan.n_runs):
        kw = run_inputs(plan.config, plan.bindings, plan.values, i)
        # offsets in the inertial vector: base [m, I6] (0..6), upper_arm [m, com3, I6] (7..16), gripper (17..26)
        want = defaults.copy()
        want[[7, 3, 18, 0]] = [plan.values[j][i] for j in range(4)]
        assert np.array_equal(kw["inertial"], want)
        m = parametric_model.with_payload(float(plan.values[4][i])).with_inertial(want)
        r = sim.run(kw["scenario"], model=m, target=kw.get("target"))
        assert run_model(parametric_model, kw).total_mass == m.total_mass
        metrics = run_metrics(r.t, r.ee_pos, r.target, r.chi, r.saturated)
        for name in SCALAR_METRICS:
            got = float(ds[name][i])
            assert got == metrics[name] or (np.isnan(got) and np.isnan(metrics[name])), name
        assert np.array_equal(ds["final_chi"][i].values, r.chi[-1]) and np.array_equal(ds["final_dchi"][i].values, r.dchi[-1])
        assert table["inertia.upper_arm.mass"][i] == float(ds["inertia.upper_arm.mass"][i]) == want[7]
    assert len({tuple(c) for c in ds["final_chi"].values}) == plan.n_runs  # the inertial parameters moved every run
    run_sweep(plan, tmp_path / "dask", backend="dask", client=dask_client)
    _same_outputs(tmp_path / "threads", tmp_path / "dask")


def test_inertia_path_on_a_model_with_baked_inertia_is_one_line_naming_the_key(tmp_path, capsys):
    from amv_codegen.cli.sweep import main

    spec = _spec(tmp_path, '[sweep]\nduration = 0.5\n[[parameter]]\npath = "inertia.upper_arm.mass"\nvalues = [0.05, 0.08]\n')
    out = tmp_path / "out"
    assert main([str(spec), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and not out.exists()
    assert f"{spec}: field 'parameter[0].path' = 'inertia.upper_arm.mass'" in err[0]
    assert "baked inertial parameters" in err[0] and "--parametric-inertia" in err[0]


@pytest.mark.parametrize("parameter, field, words", [
    ('path = "inertia.forearm.mass"\nvalues = [0.05]', "parameter[0].path", "unknown body 'forearm' (allowed: base, upper_arm, gripper)"),
    ('path = "inertia.base.com"\nvalues = [[0.0, 0.0, 0.0]]', "parameter[0].path", "inertia.base.<mass|inertia>"),
    ('path = "inertia.gripper.mass"\nvalues = [0.04, 0.0]', "parameter[0].values", "gives inertia.gripper.mass = 0.0"),
    ('path = "inertia.base.inertia[2]"\nrange = [2.0, 3.0]\nnum = 2', "parameter[0].range", "triangle inequality"),
    ('path = "inertia.upper_arm.inertia"\nvalues = [[5e-6, 1.8e-4, 1.8e-4, 1e-3, 0.0, 0.0]]', "parameter[0].values",
     "positive definite"),
])
def test_bad_inertial_parameter_is_one_line_naming_the_key(tmp_path, parametric_model, parameter, field, words):
    spec = _spec(tmp_path, f'[sweep]\nmodel = "{parametric_model.directory}"\nduration = 0.5\n[[parameter]]\n{parameter}\n')
    with pytest.raises(ConfigError) as exc:
        plan_sweep(load_sweep_spec(spec))
    assert exc.value.field == field and words in str(exc.value) and len(str(exc.value).splitlines()) == 1


def test_run_batch_inertial_per_run_refused_for_a_baked_model(model):
    with pytest.raises(ConfigError, match=r"runs\[0\]\.inertial.*baked inertial parameters"):
        sim.run_batch([{"inertial": [1.0] * 27}], model=model, duration=0.01)


# --------------------------------------------------------------------------- Parquet compaction


def _parquet_files(out: Path) -> list:
    return sorted(p.name for p in (out / "metrics.parquet").iterdir())


def test_compaction_merges_the_parts_into_one_file_with_the_same_rows(tmp_path):
    import pyarrow.parquet as pq

    plan = plan_sweep(load_sweep_spec(_spec(tmp_path, LHS.format(duration=0.5, runs=12, chunk=3))))
    s_parts = run_sweep(plan, tmp_path / "parts", workers=2, compact=False)
    s_one = run_sweep(plan, tmp_path / "one", workers=2)
    assert _parquet_files(tmp_path / "parts") == [f"part-{k:06d}.parquet" for k in range(4)] and s_parts["parquet_files"] == 4
    assert _parquet_files(tmp_path / "one") == ["compacted.parquet"] and s_one["parquet_files"] == 1
    _same_outputs(tmp_path / "parts", tmp_path / "one")
    raw = pq.read_table(tmp_path / "one" / "metrics.parquet")  # as a reader of the directory sees it: sorted, once each
    assert raw.column("run").to_pylist() == list(range(12))


class _Killed(Exception):
    pass


@pytest.mark.parametrize("step", [1, 2, 3, 4])
def test_sweep_killed_during_a_compaction_is_repaired_by_resume_without_duplicates(tmp_path, monkeypatch, step):
    """Killed before the k-th rename of the compaction (4: after the last one, before the old directory is removed)."""
    import shutil

    from amv_codegen.sweep import store as store_mod

    plan = plan_sweep(load_sweep_spec(_spec(tmp_path, LHS.format(duration=0.5, runs=12, chunk=3))))
    run_sweep(plan, tmp_path / "ref", workers=2, compact=False)
    out = tmp_path / "out"
    shutil.copytree(tmp_path / "ref", out)
    (out / "done" / "chunk-000001.json").unlink()  # chunk 1 killed after its part, before its marker
    real, calls = os.replace, []

    def replace(a, b):
        calls.append(a)
        if len(calls) == step:
            raise _Killed
        real(a, b)
        if step == 4 and len(calls) == 3:
            raise _Killed

    st = store_mod.SweepStore.open(out, plan, resume=True)
    monkeypatch.setattr(store_mod.os, "replace", replace)
    with pytest.raises(_Killed):
        st.compact()
    monkeypatch.undo()
    hidden = {1: ".metrics.parquet.tmp", 2: ".metrics.parquet.new", 3: ".metrics.parquet.old", 4: ".metrics.parquet.old"}
    assert (out / hidden[step]).exists() and (out / "metrics.parquet").exists() == (step != 3)
    s = run_sweep(plan, out, workers=2, resume=True)
    assert s["chunks_run_this_session"] == 1 and s["runs_stored"] == 12
    assert _parquet_files(out) == ["compacted.parquet"]
    assert not any(p.name.startswith(".metrics") for p in out.iterdir())
    _same_outputs(tmp_path / "ref", out)


# --------------------------------------------------------------------------- real conditions (wind, drag, noise)

WINDY = """
[wind]
kind = "dryden"
velocity = [2.0, 0.0, 0.0]
intensity = [0.5, 0.5, 0.3]
[drag]
coefficients = [0.3, 0.3, 0.5]
[sensing]
seed = 4
"""

CONDITIONS = """
[sweep]
scenario = "windy.toml"
duration = 1.0
chunk_size = 5
[[parameter]]
path = "conditions.wind.seed"
range = [0, 2]
num = 3
[[parameter]]
path = "conditions.sensing.position"
values = [0.0, 0.002]
[[parameter]]
path = "conditions.sensing.seed"
values = [4, 9]
[[parameter]]
path = "conditions.wind.velocity[0]"
values = [1.0, 3.0]
[metrics]
keep = ["final_ee_pos_err", "peak_ee_pos_err", "rms_ee_pos_err", "time_to_1cm", "peak_tilt", "saturated_fraction",
        "final_chi", "final_dchi"]
"""


def test_conditions_sweep_equals_single_runs_with_those_conditions_bit_for_bit(tmp_path, model, dask_client):
    (tmp_path / "windy.toml").write_text(WINDY)
    plan = plan_sweep(load_sweep_spec(_spec(tmp_path, CONDITIONS)))
    assert plan.n_runs == 24
    run_sweep(plan, tmp_path / "threads", workers=2)
    ds = open_results(tmp_path / "threads").load()
    table = read_metrics(tmp_path / "threads").to_pydict()
    for i in range(plan.n_runs):
        kw = run_inputs(plan.config, plan.bindings, plan.values, i)
        c = kw["conditions"]
        assert (c.wind.seed, c.sensing.position, c.sensing.seed, c.wind.velocity) == \
            (int(plan.values[0][i]), plan.values[1][i], int(plan.values[2][i]), (plan.values[3][i], 0.0, 0.0))
        assert c.wind.kind == "dryden" and c.drag.coefficients == (0.3, 0.3, 0.5)  # the scenario's, not swept
        r = sim.run(kw["scenario"], model=model, target=kw.get("target"), conditions=c)
        want = run_metrics(r.t, r.ee_pos, r.target, r.chi, r.saturated)
        for name in SCALAR_METRICS:
            got = float(ds[name][i])
            assert got == want[name] or (np.isnan(got) and np.isnan(want[name])), name
        assert np.array_equal(ds["final_chi"][i].values, r.chi[-1]) and np.array_equal(ds["final_dchi"][i].values, r.dchi[-1])
        assert table["conditions.wind.seed"][i] == plan.values[0][i]
    # every parameter changes the flight, the sensing seed only where there is noise (position std > 0)
    chi = {tuple(c) for c, sd in zip(ds["final_chi"].values, plan.values[1]) if sd > 0}
    assert len(chi) == 12 and len({tuple(c) for c in ds["final_chi"].values}) == 18
    run_sweep(plan, tmp_path / "dask", backend="dask", client=dask_client)
    _same_outputs(tmp_path / "threads", tmp_path / "dask")


@pytest.mark.parametrize("parameter, field, words", [
    ('path = "conditions.wind.seed"\nrange = [0, 10]\nnum = 4', "parameter[0].range", "= 3.33"),
    ('path = "conditions.sensing.delay"\nvalues = [0, 2.5]', "parameter[0].values", "expected integers"),
    ('path = "conditions.wind.intensity[1]"\nvalues = [0.1, -0.2]', "parameter[0].values", "gives conditions.wind.intensity[1] = -0.2"),
    ('path = "conditions.wind.kind"\nvalues = [1.0]', "parameter[0].path", "unknown condition"),
    ('path = "conditions.sensing.joint"\nvalues = [[0.1, 0.1, 0.1]]', "parameter[0].path", "has 2 components"),
    ('path = "conditions.sensing.seed[0]"\nvalues = [1]', "parameter[0].path", "is a number: no [index]"),
])
def test_bad_conditions_parameter_is_one_line_naming_the_key(tmp_path, parameter, field, words):
    (tmp_path / "windy.toml").write_text(WINDY)
    spec = _spec(tmp_path, f'[sweep]\nscenario = "windy.toml"\nduration = 0.5\n[[parameter]]\n{parameter}\n')
    with pytest.raises(ConfigError) as exc:
        plan_sweep(load_sweep_spec(spec))
    assert exc.value.field == field and words in str(exc.value) and len(str(exc.value).splitlines()) == 1
