"""The simulator's command line and output layer.

* ``amv_codegen.sim.rundir`` (and logfile, reports) on a real short run of the benchmark, and on a
  :class:`~amv_codegen.sim.result.Result` built by ``make_result`` from
  synthetic logs (decaying sinusoid errors, any number of joints);
  ``amv_codegen.sim.plots`` on the latter.
* ``amv_codegen.cli.sim`` helpers (progress bar, summary table) and
  ``amv_codegen.cli.common`` (exit statuses, the one-line error) in process.
* ``python -m amv_codegen.sim`` end to end in a subprocess, into ``tmp_path``:
  the files of a run directory, exit status 2 on bad input, 3 on divergence.
"""

from __future__ import annotations

import copy
import dataclasses
import datetime as dt
import io as _io
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np
import pytest

from amv_codegen.cli import common
from amv_codegen.contract import layouts
from amv_codegen.cli import sim as cli
from amv_codegen.laws import Target
from amv_codegen.sim import plots
from amv_codegen.sim import figures, logfile, reports, rundir, runfiles
from amv_codegen.sim.result import Result, make_result, settling_time
from amv_codegen.spec.config import Scenario, SimConfig

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: Every array of a run's log.npz.
ARRAY_NAMES = (
    "t", "chi", "dchi", "gamma_r", "thrust", "body_moment", "joint_torque",
    "ee_pos", "ee_euler", "ee_pos_ref", "ee_euler_ref", "ee_pos_err", "ee_euler_err", "dls_active", "saturated",
    "integrals",
    "chi_measured", "dchi_measured",
)
#: ... in the order of the registry (read_log's order).
ARRAY_NAMES_IN_ORDER = tuple(a.name for a in layouts.LOG_ARRAYS)
#: The paper's EE target.
TARGET = (0.77587, 0.5, 1.3816)


# --------------------------------------------------------------------------- results


def synthetic_result(n_rows: int = 501, n_joints: int = 2, dt_s: float = 0.01, *, status: str = "ok",
                     divergence: str | None = None, wall_time: float = 0.25) -> Result:
    """A :class:`Result` (``make_result``, as both backends build theirs) of synthetic logs.

    The EE position error is ``0.5 exp(-t / 0.6)``-shaped per axis, the
    attitude error a few mrad, the state a slow drift; no model is needed, so
    any number of joints works.
    """
    t = np.arange(n_rows) * dt_s
    nq = 6 + n_joints
    decay = np.exp(-t / 0.6)
    pos_err = np.column_stack([0.5 * decay * np.cos(3 * t), 0.5 * decay * np.cos(3 * t + 0.3), -0.5 * decay])
    eul_err = np.column_stack([1e-5 * decay * np.sin(7 * t), -2.9e-3 * (1 - decay), 1e-4 * decay * np.sin(20 * t)])
    chi = np.zeros((n_rows, nq))
    chi[:, 0:3] = [0.0, 0.0, 2.0] + np.outer(1 - decay, [0.5, 0.5, -0.5])
    chi[:, 4] = 0.01 * decay * np.sin(5 * t)
    chi[:, 5] = -0.01 * decay * np.sin(5 * t)
    for j in range(n_joints):
        chi[:, 6 + j] = 0.005 * (j + 1) * decay * np.sin((j + 2) * t)
    rng = np.random.default_rng(3)
    scn = Scenario(name="synthetic", duration=max((n_rows - 1) * dt_s, dt_s), dt=dt_s, ee_position_desired=TARGET)
    tgt = Target(TARGET, (0.0, 0.0, 0.0))
    dchi = np.gradient(chi, dt_s, axis=0) if n_rows > 1 else np.zeros_like(chi)
    logs = {
        "t": t, "chi": chi, "dchi": dchi, "gamma_r": np.column_stack([chi[:, 0:4], chi[:, 6:]]),
        "thrust": 20.06 + np.sin(t) / 3.0, "body_moment": rng.standard_normal((n_rows, 3)) * 1e-3,
        "joint_torque": rng.standard_normal((n_rows, n_joints)) * 1e-2,
        "ee_pos": np.asarray(TARGET) - pos_err, "ee_euler": -eul_err,
        "dls_active": (np.arange(n_rows) % 7 == 0), "saturation": (np.arange(n_rows) % 11 == 0).astype(np.uint64),
        "integrals": np.cumsum(pos_err[:, [0, 1, 2, 2]], axis=0) * dt_s,
    }
    res = make_result(None, SimConfig(scenario=scn), scn, tgt, logs=logs, rows=n_rows, status=status,
                      divergence=divergence, final_state=None)
    res.wall_time = wall_time
    return res


@pytest.fixture(scope="module")
def real_run():
    """The paper's scenario for 0.2 s on the bundled benchmark (201 control periods); copy before changing it."""
    from amv_codegen.sim import run

    return run(duration=0.2)


# --------------------------------------------------------------------------- io


def test_write_run_writes_the_log_and_summary_and_csv_only_on_request(real_run, tmp_path):
    assert set(rundir.write_run(real_run, tmp_path / "plain")) == {"log.npz", "summary.json"}
    assert not (tmp_path / "plain" / "log.csv").exists()
    paths = rundir.write_run(real_run, tmp_path / "a" / "b", csv=True)
    assert set(paths) == {"log.npz", "log.csv", "summary.json"}
    for p in paths.values():
        assert p.is_file() and p.stat().st_size > 0
    assert paths["log.npz"].parent == tmp_path / "a" / "b"


def test_npz_has_exact_names_shapes_and_values(real_run, tmp_path):
    res = real_run
    n = res.t.size
    assert n == 201
    rundir.write_run(res, tmp_path)
    z = logfile.read_log(tmp_path / "log.npz")[0]
    assert set(z) == set(ARRAY_NAMES)
    assert z["t"].shape == (n,)
    assert z["chi"].shape == (n, 8) and z["dchi"].shape == (n, 8)
    assert z["gamma_r"].shape == (n, 6)
    assert z["thrust"].shape == (n,)
    assert z["body_moment"].shape == (n, 3)
    assert z["joint_torque"].shape == (n, 2)
    assert z["integrals"].shape == (n, 4)
    for name in ("ee_pos", "ee_euler", "ee_pos_ref", "ee_euler_ref", "ee_pos_err", "ee_euler_err"):
        assert z[name].shape == (n, 3)
    assert z["dls_active"].dtype == bool and z["saturated"].dtype == bool
    for name in ARRAY_NAMES:
        np.testing.assert_array_equal(z[name], np.asarray(getattr(res, name)))


def test_csv_header_and_exact_round_trip(real_run, tmp_path):
    res = copy.deepcopy(real_run)
    n = res.t.size
    res.thrust[3] = 0.1 + 0.2  # needs all 17 digits
    res.body_moment[4, 1] = 1e-300
    res.dls_active[5] = res.saturated[6] = True  # both flags take both values
    rundir.write_run(res, tmp_path, csv=True)
    lines = (tmp_path / "log.csv").read_text().splitlines()
    header = lines[0].split(",")
    expected = (
        ["t"] + [f"chi_{i}" for i in range(8)] + [f"dchi_{i}" for i in range(8)] + [f"gamma_r_{i}" for i in range(6)]
        + ["thrust"] + [f"body_moment_{i}" for i in range(3)] + [f"joint_torque_{i}" for i in range(2)]
        + [f"ee_pos_{i}" for i in range(3)] + [f"ee_euler_{i}" for i in range(3)]
        + [f"ee_pos_ref_{i}" for i in range(3)] + [f"ee_euler_ref_{i}" for i in range(3)]
        + [f"ee_pos_err_{i}" for i in range(3)] + [f"ee_euler_err_{i}" for i in range(3)]
        + [f"integrals_{i}" for i in range(4)] + [f"chi_measured_{i}" for i in range(8)]
        + [f"dchi_measured_{i}" for i in range(8)] + ["dls_active", "saturated"]
    )
    assert header == expected
    assert len(lines) == 1 + n
    table = np.loadtxt(tmp_path / "log.csv", delimiter=",", skiprows=1)
    assert table.shape == (n, len(expected))
    col = {name: i for i, name in enumerate(header)}
    np.testing.assert_array_equal(table[:, col["t"]], res.t)
    np.testing.assert_array_equal(table[:, col["chi_0"]:col["chi_7"] + 1], res.chi)
    np.testing.assert_array_equal(table[:, col["thrust"]], res.thrust)
    assert table[3, col["thrust"]] == 0.1 + 0.2
    assert table[4, col["body_moment_1"]] == 1e-300
    np.testing.assert_array_equal(table[:, col["ee_euler_err_0"]:col["ee_euler_err_2"] + 1], res.ee_euler_err)
    np.testing.assert_array_equal(table[:, col["integrals_0"]:col["integrals_3"] + 1], res.integrals)
    np.testing.assert_array_equal(table[:, col["dls_active"]], res.dls_active.astype(float))
    np.testing.assert_array_equal(table[:, col["saturated"]], res.saturated.astype(float))
    assert set(lines[1].split(",")[-2:]) <= {"0", "1"}


def test_csv_without_arm_joints(tmp_path):
    res = synthetic_result(n_rows=10, n_joints=0)
    rundir.write_run(res, tmp_path, csv=True)
    header = (tmp_path / "log.csv").read_text().splitlines()[0].split(",")
    assert not any(h.startswith("joint_torque") for h in header)
    assert "chi_5" in header and "chi_6" not in header
    z = logfile.read_log(tmp_path / "log.npz")[0]
    assert z["joint_torque"].shape == (10, 0)


def test_summary_json_is_the_strict_json_of_the_summary(real_run, tmp_path):
    res = copy.deepcopy(real_run)
    res.ee_pos_err[-1, 0] = np.nan  # a non-finite figure becomes null
    rundir.write_run(res, tmp_path)
    text = (tmp_path / "summary.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    data = json.loads(text)
    assert data == reports.json_safe(res.summary())
    assert data["status"] == "ok" and data["divergence"] is None
    assert data["final_ee_pos_err_norm_m"] is None and data["final_ee_pos_err_m"][0] is None
    assert data["time_below_1cm_s"] is None
    assert data["peak_abs_q"] == pytest.approx(np.abs(res.chi[:, 6:]).max(axis=0).tolist())
    assert data["joint_units"] == ["rad", "rad"]
    assert data["wall_time_s"] == res.wall_time > 0
    assert data["duration_s"] == 0.2 and data["integrator"] == "rk4"
    # 0.2 s into the run the error is the transient: the arm's sag explains nothing yet
    assert not any("gravity compensation" in note for note in data["notes"])


def test_json_safe_nested():
    out = reports.json_safe({1: [np.arange(3), {"a": np.float64(-np.inf)}], "b": (None, "s"),
                           "path": Path("/x/y"), "pair": (np.float32(1.5), np.inf), "flag": np.bool_(True),
                           "n": np.int64(7), "arr": np.array([1.0, np.nan])})
    assert out == {"1": [[0, 1, 2], {"a": None}], "b": [None, "s"], "path": "/x/y", "pair": [1.5, None],
                   "flag": True, "n": 7, "arr": [1.0, None]}
    assert type(out["n"]) is int and type(out["flag"]) is bool
    json.dumps(out, allow_nan=False)


def test_log_arrays_rejects_mismatched_rows():
    res = synthetic_result(n_rows=20)
    res.thrust = res.thrust[:-1]
    with pytest.raises(ValueError, match="thrust"):
        logfile.log_arrays(res)


def test_log_arrays_rejects_missing_array(tmp_path):
    res = synthetic_result(n_rows=5)
    del res.saturated
    with pytest.raises(ValueError, match="saturated"):
        rundir.write_run(res, tmp_path / "never")
    assert not (tmp_path / "never").exists()


def _repr_csv(res) -> bytes:
    """The text of log.csv written the straightforward way: ``repr`` of every float, 0/1 flags, row by row."""
    arrays = logfile.log_arrays(res)
    lines = [",".join(logfile.csv_columns(arrays))]
    for i in range(res.t.size):
        cells = [repr(float(v)) for k in logfile.FLOAT_ARRAYS for v in np.atleast_1d(arrays[k][i])]
        cells += [str(int(arrays[k][i])) for k in logfile.BOOL_ARRAYS]
        lines.append(",".join(cells))
    return ("\n".join(lines) + "\n").encode("ascii")


def test_csv_bytes_are_the_repr_formatting_of_a_real_run(real_run, tmp_path):
    res = copy.deepcopy(real_run)
    # every layout repr has: 17 digits, tiny and huge exponents, the positional/scientific switches, -0, non-finite
    res.thrust[:9] = [0.1 + 0.2, 1e-300, 1e16, 1e-5, 1e-4, 123456789012345.6, -0.0, np.nan, -np.inf]
    res.dls_active[5] = res.saturated[6] = True
    rundir.write_run(res, tmp_path, csv=True)
    assert (tmp_path / "log.csv").read_bytes() == _repr_csv(res)


def test_csv_every_nth_row_is_the_full_csv_format_of_those_rows(real_run, tmp_path):
    for every in (1, 3, 200, 500):  # every row, a stride, the last row on the stride (200), only the first row
        rundir.write_run(real_run, tmp_path / str(every), csv=True, csv_every=every)
        rows = np.arange(0, real_run.t.size, every)
        thinned = copy.deepcopy(real_run)
        for name in logfile.LOG_ARRAYS:
            if name not in ("ee_pos_ref", "ee_euler_ref"):  # properties: the target repeated for the rows of t
                setattr(thinned, name, getattr(real_run, name)[rows])
        text = (tmp_path / str(every) / "log.csv").read_bytes()
        assert text == _repr_csv(thinned), every
        table = np.loadtxt(tmp_path / str(every) / "log.csv", delimiter=",", skiprows=1, ndmin=2)
        np.testing.assert_array_equal(table[:, 0], real_run.t[::every])
        # the binary log keeps every row whatever the CSV's stride
        z = logfile.read_log(tmp_path / str(every) / "log.npz")[0]
        assert z["t"].shape == real_run.t.shape
    for bad in (0, -2, 1.5, True):
        with pytest.raises(ValueError, match="csv_every"):
            rundir.write_run(real_run, tmp_path / "never", csv=True, csv_every=bad)
    assert not (tmp_path / "never").exists()


def test_figures_drawn_in_child_processes_are_the_serial_ones(real_run, tmp_path, monkeypatch):
    monkeypatch.setattr(figures.os, "cpu_count", lambda: 4)  # the parallel path, also on a one-core machine
    assert figures._can_fork(), "the parallel figure path needs POSIX fork (not macOS) and no other thread"
    rundir.write_run(real_run, tmp_path / "forked", figures=True)
    serial = plots.write_plots(real_run, tmp_path / "serial")
    for name, path in serial.items():
        assert (tmp_path / "forked" / name).read_bytes() == path.read_bytes(), name
    assert sorted(p.name for p in (tmp_path / "forked").iterdir()) == sorted(
        ["RUN.json", *runfiles.RUN_FILES, *plots.FIGURE_FILES])
    # a child that fails: the figure is drawn again in the caller, whose error (if any) is the one raised
    parent = os.getpid()
    real = plots.FIGURE_MAKERS["fig4_ee_position_error.png"]

    def fails_in_a_child(result, path):
        if os.getpid() != parent:
            raise RuntimeError("child")
        return real(result, path)

    monkeypatch.setitem(plots.FIGURE_MAKERS, "fig4_ee_position_error.png", fails_in_a_child)
    rundir.write_run(real_run, tmp_path / "redrawn", figures=True)
    assert (tmp_path / "redrawn" / "fig4_ee_position_error.png").read_bytes() == serial[
        "fig4_ee_position_error.png"].read_bytes()

    def always_fails(result, path):
        raise RuntimeError("cannot draw")

    monkeypatch.setitem(plots.FIGURE_MAKERS, "fig4_ee_position_error.png", always_fails)
    with pytest.raises(RuntimeError, match="cannot draw"):
        rundir.write_run(real_run, tmp_path / "failed", figures=True)
    left = sorted(p.name for p in (tmp_path / "failed").iterdir())
    assert "INCOMPLETE" in left and "RUN.json" not in left and not any(n.startswith(".partial-") for n in left)


def test_figures_drawn_by_a_figure_worker_are_the_serial_ones(real_run, tmp_path, monkeypatch):
    monkeypatch.setattr(figures.os, "cpu_count", lambda: 4)  # the parallel path, also on a one-core machine
    serial = plots.write_plots(real_run, tmp_path / "serial")
    payloads = set(Path(tempfile.gettempdir()).glob("amv-figures-*"))
    worker = figures.FigureWorker()
    assert worker.alive, "the figure worker needs POSIX fork (not macOS) and no other thread"
    run_dir = tmp_path / "worker"
    run_dir.mkdir()
    assert worker.submit(real_run, {n: run_dir / n for n in plots.FIGURE_FILES})
    assert worker.wait() == {n: True for n in plots.FIGURE_FILES}  # every figure drawn by the worker, none here
    worker.close()
    assert not worker.alive and set(Path(tempfile.gettempdir()).glob("amv-figures-*")) == payloads  # removed
    for name, path in serial.items():
        assert (run_dir / name).read_bytes() == path.read_bytes(), name
    # through write_run: the same files; a worker that died before the run: drawn here instead
    rundir.write_run(real_run, tmp_path / "a", figures=True, figure_worker=figures.FigureWorker())
    dead = figures.FigureWorker()
    os.kill(dead.pid, 9)
    rundir.write_run(real_run, tmp_path / "b", figures=True, figure_worker=dead)
    assert not dead.alive  # closed (and reaped) by write_run
    for d in ("a", "b"):
        for name, path in serial.items():
            assert (tmp_path / d / name).read_bytes() == path.read_bytes(), (d, name)
        assert sorted(p.name for p in (tmp_path / d).iterdir()) == sorted(["RUN.json", *runfiles.RUN_FILES, *plots.FIGURE_FILES])
    # a figure the worker fails is drawn again here, whose error is the one raised; no partial file stays
    def always_fails(result, path):
        raise RuntimeError("cannot draw")

    monkeypatch.setitem(plots.FIGURE_MAKERS, "fig5_ee_attitude_error.png", always_fails)
    with pytest.raises(RuntimeError, match="cannot draw"):
        rundir.write_run(real_run, tmp_path / "failed", figures=True, figure_worker=figures.FigureWorker())
    left = sorted(p.name for p in (tmp_path / "failed").iterdir())
    assert "INCOMPLETE" in left and "RUN.json" not in left and not any(n.startswith(".partial-") for n in left)


def test_read_log_returns_the_result_arrays_and_their_metadata(real_run, tmp_path):
    rundir.write_run(real_run, tmp_path)
    arrays, meta = logfile.read_log(tmp_path)  # the run directory or the file
    assert list(arrays) == list(logfile.LOG_ARRAYS)
    for name, value in arrays.items():
        want = getattr(real_run, name)
        assert value.dtype == want.dtype and np.array_equal(value, want), name
    assert meta["format"] == "amv-codegen log" and meta["rows"] == real_run.t.size
    assert meta["model"] == "pelican_2dof" and meta["scenario"] == "paper"
    assert meta["control_period_s"] == real_run.scenario.control_period
    assert meta["target"] == real_run.target.tolist() and meta["joint_units"] == ["rad", "rad"]
    # every array described from the registry, with its CSV columns
    assert set(meta["arrays"]) == set(logfile.LOG_ARRAYS)
    for a in layouts.LOG_ARRAYS:
        assert meta["arrays"][a.name]["unit"] == a.unit and meta["arrays"][a.name]["doc"] == a.doc
    assert meta["arrays"]["chi"]["columns"] == [f"chi_{i}" for i in range(8)]
    assert sum(len(d["columns"]) for d in meta["arrays"].values()) == len(logfile.csv_columns(arrays))
    # np.load alone reads it without pickles
    with np.load(tmp_path / "log.npz", allow_pickle=False) as z:
        assert json.loads(str(z[logfile.LOG_METADATA_KEY])) == meta


def test_prismatic_joint_is_reported_in_metres():
    from types import SimpleNamespace

    joints = (SimpleNamespace(type="revolute"), SimpleNamespace(type="prismatic"))
    model = SimpleNamespace(name="arm", spec=SimpleNamespace(joints=joints))
    res = synthetic_result()
    logs = {a.field: getattr(res, a.name) for a in layouts.LOG_ARRAYS if not a.derived}
    logs["saturation"] = res.saturated.astype(np.uint64)
    res = make_result(model, SimConfig(scenario=res.scenario), res.scenario, Target(TARGET, (0.0, 0.0, 0.0)),
                      logs=logs, rows=res.t.size, status="ok", divergence=None, final_state=None)
    assert res.joint_types == ("revolute", "prismatic") and res.joint_units == ("rad", "m")
    s = res.summary()
    assert s["joint_units"] == ["rad", "m"]
    row = dict(cli.summary_rows(res))["peak |joint coordinate|"]
    assert re.fullmatch(r"q1 [0-9.e-]+ rad, q2 [0-9.e-]+ m", row), row
    axq = plots.figure_base_and_joints(res).axes[2]
    assert axq.get_ylabel() == "joint coordinate [rad, m]"
    assert [line.get_label() for line in axq.get_lines()] == ["q₁ [rad]", "q₂ [m]"]
    # a result that does not know its joints takes them as revolute, as before
    assert synthetic_result().joint_units == ("rad", "rad")


@pytest.mark.tools("cc")
def test_run_and_run_batch_accept_a_model_path(real_run):
    from amv_codegen.sim import run, run_batch

    directory = REPO / "generated" / "pelican_2dof"
    for given in (directory, str(directory)):
        res = run(model=given, duration=0.2)
        assert res.model_name == "pelican_2dof" and np.array_equal(res.chi, real_run.chi)
    assert np.array_equal(run_batch(targets=[TARGET], model=str(directory), duration=0.2).chi[0], real_run.chi[-1])


def test_simulation_page_lists_exactly_the_log_arrays_of_the_registry():
    readme = (REPO / "docs" / "simulation.md").read_text()
    assert reports.readme_with_log_table(readme) == readme, "docs/simulation.md's log table is stale: run `make docs`"
    begin, end = reports.README_TABLE_MARKERS
    table = readme[readme.index(begin) + len(begin): readme.index(end)]
    listed = re.findall(r"^\| `([a-z_]+)` \|", table, flags=re.M)
    assert listed == list(logfile.LOG_ARRAYS) == [a.name for a in layouts.LOG_ARRAYS]
    assert "dls_active" in listed and "saturated" in listed
    with pytest.raises(ValueError, match="markers"):
        reports.readme_with_log_table("no table here")


def test_only_sim_rundir_names_run_directories():
    """One naming rule (new_run_dir): no other module formats a time stamp or builds a runs/ path itself."""
    for path in (SRC / "amv_codegen").rglob("*.py"):
        if path.name == "rundir.py" and path.parent.name == "sim":
            continue
        text = path.read_text()
        assert "strftime" not in text and "datetime" not in text, path


def test_csv_written_in_chunks_is_the_same_text(real_run, tmp_path):
    arrays = logfile.log_arrays(real_run)
    assert arrays["t"].size == 201
    whole = logfile.write_csv(arrays, tmp_path / "whole.csv", chunk_rows=1000).read_bytes()
    assert whole == _repr_csv(real_run)
    for chunk_rows in (1, 7, 200, 201):  # many chunks, a short last one, exactly one
        assert logfile.write_csv(arrays, tmp_path / f"c{chunk_rows}.csv", chunk_rows=chunk_rows).read_bytes() == whole
    with pytest.raises(ValueError, match="chunk_rows"):
        logfile.write_csv(arrays, tmp_path / "never.csv", chunk_rows=0)


def test_failed_write_leaves_the_incomplete_marker_and_no_partial_file(real_run, tmp_path, monkeypatch):
    out = tmp_path / "run"
    real_write_csv = logfile.write_csv

    def disk_full_midway(arrays, path, **kw):
        real_write_csv({k: v[:10] for k, v in arrays.items()}, path, **kw)  # part of the file is on disk
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(rundir, "write_csv", disk_full_midway)
    with pytest.raises(OSError, match="No space"):
        rundir.write_run(real_run, out, figures=True, csv=True)
    # no log.csv, no RUN.json, no partial file (log.npz, written by a child meanwhile, may or may not be there)
    left = sorted(p.name for p in out.iterdir())
    assert left in (["INCOMPLETE", "log.npz", "summary.json"], ["INCOMPLETE", "summary.json"]), left
    monkeypatch.undo()
    # the interrupted directory is this tool's: a new run replaces it and completes it
    rundir.write_run(real_run, out, csv=True)
    assert sorted(p.name for p in out.iterdir()) == ["RUN.json", "log.csv", "log.npz", "summary.json"]
    assert (out / "log.csv").read_bytes() == _repr_csv(real_run)


def test_reused_run_directory_keeps_no_file_of_the_previous_run(real_run, tmp_path):
    out = tmp_path / "run"
    rundir.write_run(real_run, out, figures=True, csv=True)
    assert set(json.loads((out / "RUN.json").read_text())["files"]) == {*runfiles.RUN_FILES, runfiles.CSV_FILE,
                                                                         *plots.FIGURE_FILES}
    rundir.write_run(real_run, out)  # no figures and no CSV this time: the old ones must go
    assert sorted(p.name for p in out.iterdir()) == ["RUN.json", "log.npz", "summary.json"]
    assert json.loads((out / "RUN.json").read_text()) == {"tool": "amv-codegen", "files": list(runfiles.RUN_FILES)}


@pytest.mark.parametrize("user_files", [
    {"notes.txt": "mine"},
    {"log.csv": "my own table", "summary.json": "{}"},  # the run's names, but no record of this tool
    {"RUN.json": '{"tool": "someone-else", "files": ["data.bin"]}', "data.bin": "x"},
])
def test_directory_with_user_files_is_refused_untouched(real_run, tmp_path, user_files):
    out = tmp_path / "mine"
    out.mkdir()
    for name, text in user_files.items():
        (out / name).write_text(text)
    with pytest.raises(rundir.RunDirError, match="not a run directory of this tool"):
        rundir.write_run(real_run, out)
    assert {p.name: p.read_text() for p in out.iterdir()} == user_files


def test_subdirectory_under_a_recorded_name_is_refused_untouched(real_run, tmp_path):
    out = tmp_path / "run"
    rundir.write_run(real_run, out, csv=True)
    (out / "log.csv").unlink()
    (out / "log.csv").mkdir()
    (out / "log.csv" / "mine.txt").write_text("keep")
    with pytest.raises(rundir.RunDirError, match="log.csv"):
        rundir.write_run(real_run, out)
    assert (out / "log.csv" / "mine.txt").read_text() == "keep" and (out / "log.npz").is_file()


def test_run_record_never_names_a_file_outside_the_directory(real_run, tmp_path):
    out, outside = tmp_path / "run", tmp_path / "precious.txt"
    outside.write_text("keep")
    out.mkdir()
    (out / "RUN.json").write_text(json.dumps({"tool": "amv-codegen", "files": ["../precious.txt", "log.csv"]}))
    rundir.write_run(real_run, out)
    assert outside.read_text() == "keep"


def test_new_run_dir_name_and_collision(tmp_path):
    now = dt.datetime(2025, 3, 4, 5, 6, 7)
    root = tmp_path / "runs"
    p = rundir.new_run_dir("paper", root=root, now=now)
    assert p == root / "paper-20250304-050607"
    assert p.is_dir() and not any(p.iterdir())  # created, empty
    (p / "log.npz").write_text("x")
    q = rundir.new_run_dir("paper", root=root, now=now)  # the same second: a new directory, the first untouched
    assert q == root / "paper-20250304-050607-2" and q.is_dir()
    assert rundir.new_run_dir("paper", root=root, now=now).name == "paper-20250304-050607-3"
    assert (p / "log.npz").read_text() == "x"
    assert rundir.new_run_dir("my scen/ario", root=root, now=now).name == "my_scen_ario-20250304-050607"


def test_new_run_dir_defaults_to_runs_in_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    default = rundir.new_run_dir("paper")
    assert default.parent == Path("runs") and default.is_dir()
    assert re.fullmatch(r"paper-\d{8}-\d{6}(-\d+)?", default.name)


def test_new_run_dir_is_distinct_for_concurrent_callers(tmp_path):
    now = dt.datetime(2025, 3, 4, 5, 6, 7)
    got, barrier = [], threading.Barrier(8)

    def make():
        barrier.wait()
        got.append(rundir.new_run_dir("tune", root=tmp_path, now=now))

    threads = [threading.Thread(target=make) for _ in range(8)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert len(set(got)) == 8
    assert sorted(p.name for p in got) == sorted(["tune-20250304-050607"] + [f"tune-20250304-050607-{k}" for k in range(2, 9)])


# --------------------------------------------------------------------------- plots


def _is_png(path: Path) -> bool:
    return path.is_file() and path.read_bytes()[:8] == PNG_MAGIC and path.stat().st_size > 5000


def test_write_plots_files(tmp_path):
    paths = plots.write_plots(synthetic_result(), tmp_path / "figs")
    assert set(paths) == {"fig4_ee_position_error.png", "fig5_ee_attitude_error.png", "base_and_joints.png"}
    for p in paths.values():
        assert _is_png(p), p


def test_plot_labels_titles_and_units():
    res = synthetic_result()
    f4 = plots.figure_ee_position_error(res)
    ax4 = f4.axes
    assert "Figure 4" in ax4[0].get_title()
    assert "[m]" in ax4[0].get_ylabel() and "[m]" in ax4[1].get_ylabel()
    assert ax4[1].get_yscale() == "log"
    assert ax4[-1].get_xlabel() == "time t [s]"
    assert [line.get_label() for line in ax4[0].get_lines()] == ["$e_x$", "$e_y$", "$e_z$", r"$\|e_p\|$"]

    f5 = plots.figure_ee_attitude_error(res)
    ax5, zoom, log5 = f5.axes
    assert "Figure 5" in ax5.get_title()
    assert "[mrad]" in ax5.get_ylabel()  # errors of a few mrad are drawn in mrad
    labels = [line.get_label() for line in ax5.get_lines()]
    assert len(labels) == 3 and "yaw" in labels[0] and "pitch" in labels[1] and "roll" in labels[2]
    # the pitch curve is the error scaled to mrad
    y = ax5.get_lines()[1].get_ydata()
    assert np.min(y) == pytest.approx(1e3 * res.ee_euler_err[:, 1].min())
    # yaw and roll can lie on each other: yaw is dashed, above a wider solid roll
    yaw, roll = ax5.get_lines()[0], ax5.get_lines()[2]
    assert yaw.get_linestyle() != "-" and roll.get_linestyle() == "-"
    assert roll.get_linewidth() > yaw.get_linewidth() and yaw.get_zorder() > roll.get_zorder()
    # the transient panel shows the first TRANSIENT_WINDOW seconds, the third the magnitudes on a log scale
    assert zoom.get_xlim() == pytest.approx((0.0, plots.TRANSIENT_WINDOW))
    assert zoom.get_lines()[1].get_xdata().max() <= plots.TRANSIENT_WINDOW
    assert log5.get_yscale() == "log"
    # log tick labels are plain text (no mathtext to parse), as matplotlib would write them
    labels = [log5.yaxis.get_major_formatter()(v) for v in (1e-3, 1.0, 100.0)]
    assert labels == ["10\u207b\u00b3", "10\u2070", "10\u00b2"]
    magnitude = 1e3 * np.abs(res.ee_euler_err[:, 0])  # zero has no logarithm: a gap
    np.testing.assert_allclose(log5.get_lines()[0].get_ydata(), np.where(magnitude > 0, magnitude, np.nan))

    fb = plots.figure_base_and_joints(res)
    axp, axa, axq = fb.axes
    assert "[m]" in axp.get_ylabel() and "rad" in axa.get_ylabel() and "[rad]" in axq.get_ylabel()
    assert len(axq.get_lines()) == 2


def test_figures_of_a_trajectory_run_show_desired_and_actual_and_set_points_keep_theirs():
    res = synthetic_result()
    n = res.t.size
    assert len(plots.figure_ee_position_error(res).axes) == 2  # a set point: the error panels only
    assert len(plots.figure_ee_attitude_error(res).axes) == 3
    # the same run against a moving reference: p_ed(t), phi_ed(t), the errors against them
    ref = np.tile(res.target, (n, 1))
    ref[:, 1] += 0.1 * np.sin(res.t)
    ref[:, 3] += 0.2 * res.t / res.t[-1]
    res = dataclasses.replace(res, reference=ref, ee_pos_err=ref[:, :3] - res.ee_pos, ee_euler_err=ref[:, 3:] - res.ee_euler)
    top, err, log = plots.figure_ee_position_error(res).axes
    assert "desired" in top.get_title() and "Figure 4" in top.get_title() and log.get_yscale() == "log"
    lines = {line.get_label(): line for line in top.get_lines()}
    assert set(lines) == {f"{a} {w}" for a in "xyz" for w in ("desired", "actual")}
    np.testing.assert_array_equal(lines["y desired"].get_ydata(), ref[:, 1])  # 501 rows: drawn undecimated
    np.testing.assert_array_equal(lines["z actual"].get_ydata(), res.ee_pos[:, 2])
    assert lines["y desired"].get_color() == lines["y actual"].get_color()
    np.testing.assert_array_equal(err.get_lines()[1].get_ydata(), res.ee_pos_err[:, 1])
    top5, err5, zoom, log5 = plots.figure_ee_attitude_error(res).axes
    assert "desired" in top5.get_title() and "Figure 5" in top5.get_title() and "[rad]" in top5.get_ylabel()
    lines = {line.get_label(): line for line in top5.get_lines()}
    assert {"yaw ψ desired", "yaw ψ actual", "roll φ desired"} <= set(lines)
    np.testing.assert_array_equal(lines["yaw ψ desired"].get_ydata(), ref[:, 3])
    np.testing.assert_array_equal(lines["pitch θ actual"].get_ydata(), res.ee_euler[:, 1])
    assert log5.get_yscale() == "log" and zoom.get_xlim() == pytest.approx((0.0, plots.TRANSIENT_WINDOW))


def test_attitude_figure_switches_to_rad_for_large_errors():
    res = synthetic_result()
    res.ee_euler_err = res.ee_euler_err + np.array([0.0, 0.0, 0.5])
    axes = plots.figure_ee_attitude_error(res).axes
    assert all("[rad]" in ax.get_ylabel() for ax in axes)


def test_plots_of_a_diverged_run_without_joints(tmp_path):
    res = synthetic_result(n_rows=50, n_joints=0, status="diverged", divergence="t = 0.5 s: tilt 95 deg >= 90 deg")
    res.ee_pos_err[-1] = [1e3, -1e3, 0.0]
    paths = plots.write_plots(res, tmp_path)
    assert all(_is_png(p) for p in paths.values())
    fig = plots.figure_base_and_joints(res)
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert "no arm joints" in texts
    assert any("diverged" in t for t in texts)


def test_decimation_keeps_envelope_and_ends():
    t = np.arange(100_001) * 1e-3
    y = np.sin(2 * np.pi * 40 * t) * np.exp(-t / 30)  # 40 Hz: far faster than the kept spacing
    tk, yk = plots._decimate(t, y, 2000)
    assert tk.size <= 2000 + 2
    assert tk[0] == t[0] and tk[-1] == t[-1]
    assert np.all(np.diff(tk) > 0)
    assert yk.max() == y.max() and yk.min() == y.min()
    # the amplitude late in the run survives too (a plain stride would alias it)
    late = tk > 90
    assert yk[late].max() == pytest.approx(y[t > 90].max(), rel=1e-3)
    t2, y2 = plots._decimate(t[:50], y[:50], 2000)
    np.testing.assert_array_equal(t2, t[:50])
    np.testing.assert_array_equal(y2, y[:50])


# --------------------------------------------------------------------------- cli helpers


def test_progress_bar_silent_before_delay_and_by_deciles():
    quiet = _io.StringIO()
    bar = cli.ProgressBar(10.0, quiet, delay=3600.0)
    for k in range(101):
        bar(k / 100)
    bar.close()
    assert quiet.getvalue() == ""

    out = _io.StringIO()
    bar = cli.ProgressBar(10.0, out, delay=0.0)
    for k in range(201):
        bar(k / 200)
    bar.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 11  # 0 %, 10 %, ..., 100 % on a non-terminal
    assert lines[-1].startswith("[" + "#" * 30 + "]") and "100.0%" in lines[-1]
    assert "t =   10.00 / 10.00 s" in lines[-1]
    assert "5.00 / 10.00" in lines[5]


class _FakeTerminal(_io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bar_redraws_in_place_on_a_terminal():
    term = _FakeTerminal()
    bar = cli.ProgressBar(120.0, term, delay=0.0, interval=3600.0)
    for k in range(1001):
        bar(k / 1000)
    bar.close()
    text = term.getvalue()
    # first draw, then (interval not elapsed) only the final 100 % draw, then the newline
    assert text.count("\r") == 2
    assert text.endswith("\n") and text.count("\n") == 1
    assert "100.0%" in text.split("\r")[-1]


def test_settle_time():
    t = np.arange(6.0)
    assert settling_time(t, np.array([5, 4, 0.5, 2, 0.5, 0.1]), 1.0) == 4.0
    assert settling_time(t, np.array([5, 4, 0.5, 2, 0.5, 3.0]), 1.0) is None
    assert settling_time(t, np.full(6, 0.1), 1.0) == 0.0
    assert settling_time(t, np.array([0.1, np.nan, 0.1, 0.1, 0.1, 0.1]), 1.0) == 2.0


def test_summary_table_from_arrays():
    res = synthetic_result()
    text = cli.format_summary(res)
    norm = np.linalg.norm(res.ee_pos_err, axis=1)
    t1cm = res.t[np.flatnonzero(norm >= 0.01)[-1] + 1]
    t1mm = res.t[np.flatnonzero(norm >= 0.001)[-1] + 1]
    assert f"EE error stays < 1 cm from : {t1cm:.2f} s" in text
    assert f"EE error stays < 1 mm from : {t1mm:.2f} s" in text
    assert f"{norm[-1]:.3e} m" in text
    assert f"pitch {1e3 * res.ee_euler_err[-1, 1]:+.3f}" in text
    peak_tilt = np.arccos(np.cos(res.chi[:, 4]) * np.cos(res.chi[:, 5])).max()
    assert "peak tilt" in text and f"{peak_tilt:.4g} rad" in text
    assert "q1 " in text and "q2 " in text
    rtf = res.t[-1] / res.wall_time
    assert f"{rtf:.1f}x" in text and "0.250 s" in text
    # the run converged: its final error is partly the arm's sag, and the note says so, with its numbers
    assert res.converged()
    assert f"note: part of the final EE error ({1e3 * norm[-1]:.2g} mm" in text
    assert "no gravity compensation" in text and "--gravity-compensation" in text


def test_summary_table_of_a_run_that_does_not_settle(real_run):
    rows = dict(cli.summary_rows(real_run))
    s = real_run.summary()
    assert s["time_below_1cm_s"] is None  # 0.2 s into a ~100 s convergence
    assert rows["EE error stays < 1 cm from"] == rows["EE error stays < 1 mm from"] == "not reached"
    assert rows["peak tilt"].startswith(f"{s['peak_tilt_rad']:.4g} rad")
    assert rows["real-time factor"].startswith(f"{s['real_time_factor']:.1f}x")
    assert rows["simulated time"] == "0.2 s (201 control periods)"
    assert rows["status"] == "ok"


def test_summary_table_without_joints_or_rows():
    rows = dict(cli.summary_rows(synthetic_result(n_rows=30, n_joints=0, wall_time=0.0)))
    assert "peak |joint angle|" not in rows and "wall time" not in rows and "real-time factor" not in rows
    empty = synthetic_result(n_rows=0)
    assert cli.summary_rows(empty) == [("status", "ok"), ("periods", "0")]


def test_exit_statuses_are_the_common_ones():
    assert (common.EXIT_OK, common.EXIT_FAILURE, common.EXIT_BAD_INPUT, common.EXIT_DIVERGED) == (0, 1, 2, 3)
    assert (cli.EXIT_OK, cli.EXIT_FAILURE, cli.EXIT_BAD_INPUT, cli.EXIT_DIVERGED) == (0, 1, 2, 3)
    assert cli.BadInput is common.BadInput


def test_error_line_is_one_bounded_line():
    assert common.error_line("--dt '-1': must be > 0") == "error: --dt '-1': must be > 0"
    assert common.error_line("bad", prog="python -m amv_codegen.sim") == "python -m amv_codegen.sim: error: bad"
    assert common.error_line("two\nlines") == "error: two lines"
    huge = f"g.toml: field 'gains.xy.kp' = {list(range(2_000_000))!r}: expected a list of 2 numbers"
    line = common.error_line(huge)
    assert len(line) <= common.MAX_ERROR_CHARS and "\n" not in line
    assert line.startswith("error: g.toml: field 'gains.xy.kp' = [0, 1, 2")
    assert line.endswith("]: expected a list of 2 numbers")  # what is wrong survives the cut
    omitted = int(re.search(r"\[(\d+) characters omitted\]", line).group(1))
    marker = re.search(r" \.\.\. \[\d+ characters omitted\] \.\.\. ", line).group()
    assert len(line) - len(marker) + omitted == len("error: ") + len(huge)
    err = _io.StringIO()
    common.print_error(ValueError(huge), stream=err)
    assert err.getvalue().count("\n") == 1 and len(err.getvalue()) <= common.MAX_ERROR_CHARS + 1


def test_help_lists_every_option(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    for opt in ("--model", "--scenario", "--duration", "--dt", "--integrator", "--target", "--gains",
                "--out", "--no-plots", "--quiet", "--gravity-compensation"):
        assert opt in out
    assert "rk4" in out and "semi_implicit_euler" in out and "0.001 s" in out


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--integrator", "bogus"], "--integrator"),
        (["--target", "1", "2", "3", "4"], "--target"),
        (["--dt", "-0.001"], "--dt"),
        (["--duration", "abc"], "--duration"),
        (["--frobnicate"], "--frobnicate"),
        (["--model", "/nonexistent/model-dir"], "--model"),
    ],
)
def test_main_bad_arguments_in_process(argv, needle, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert needle in err and "Traceback" not in err


# --------------------------------------------------------------------------- end to end


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(SRC) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["MPLBACKEND"] = "Agg"
    return env


def sim(*args, cwd: Path, timeout: float = 300.0) -> subprocess.CompletedProcess:
    """Run ``python -m amv_codegen.sim ARGS`` in ``cwd``."""
    return subprocess.run(
        [sys.executable, "-m", "amv_codegen.sim", *map(str, args)],
        cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout,
    )


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """The paper's scenario for 1 s (1001 control periods at 1 ms)."""
    base = tmp_path_factory.mktemp("short")
    out = base / "run"
    proc = sim("--duration", "1", "--out", out, cwd=base)
    return proc, out


def test_short_run_exit_and_files(short_run):
    proc, out = short_run
    assert proc.returncode == 0, proc.stderr
    for name in ("log.npz", "summary.json", *plots.FIGURE_FILES):
        assert (out / name).is_file(), name
    assert not (out / "log.csv").exists()  # only with --csv
    for name in plots.FIGURE_FILES:
        assert _is_png(out / name), name
    assert "Traceback" not in proc.stderr


def test_short_run_log_arrays(short_run):
    _, out = short_run
    n = 1001
    z = logfile.read_log(out / "log.npz")[0]
    assert set(z) == set(ARRAY_NAMES)
    shapes = {k: z[k].shape for k in ARRAY_NAMES}
    t = z["t"]
    chi, err, ee_pos = z["chi"], z["ee_pos_err"], z["ee_pos"]
    eul_err = z["ee_euler_err"]
    assert shapes == {
        "t": (n,), "chi": (n, 8), "dchi": (n, 8), "gamma_r": (n, 6), "thrust": (n,),
        "body_moment": (n, 3), "joint_torque": (n, 2), "ee_pos": (n, 3), "ee_euler": (n, 3),
        "ee_pos_ref": (n, 3), "ee_euler_ref": (n, 3), "ee_pos_err": (n, 3), "ee_euler_err": (n, 3), "dls_active": (n,), "saturated": (n,),
        "integrals": (n, 4), "chi_measured": (n, 8), "dchi_measured": (n, 8),
    }
    np.testing.assert_allclose(t, np.arange(n) * 1e-3, atol=1e-12)
    # the paper's task: start in hover at (0, 0, 2), EE target (0.77587, 0.5, 1.3816)
    np.testing.assert_allclose(chi[0], [0, 0, 2, 0, 0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(err + ee_pos, np.tile([0.77587, 0.5, 1.3816], (n, 1)), atol=1e-12)
    np.testing.assert_allclose(err[0], [0.5, 0.5, -0.5], atol=1e-9)
    assert np.all(np.abs(eul_err) <= math.pi)
    norm = np.linalg.norm(err, axis=1)
    assert norm[-1] < norm[0]  # moving towards the target


def test_short_run_summary_and_table(short_run):
    proc, out = short_run
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "ok"
    assert s["gravity_compensation"] is False
    assert s["final_ee_pos_err_norm_m"] > 0.1  # 1 s into a ~100 s convergence
    assert s["time_below_1cm_s"] is None
    # 1 s in, the error is the transient's: the note on the arm's sag would explain nothing
    assert not any("gravity compensation" in note for note in s["notes"])
    text = proc.stdout
    for label in ("final EE position error", "final EE attitude error", "EE error stays < 1 cm from",
                  "EE error stays < 1 mm from", "peak tilt", "peak |joint angle|", "wall time", "real-time factor"):
        assert label in text, label
    assert "gravity compensation" not in text
    assert f"{s['final_ee_pos_err_norm_m']:.3e} m" in text


def test_cli_log_format_plain_is_np_load_s_and_encoded_the_default(tmp_path):
    proc = sim("--duration", "0.05", "--no-plots", "--no-replay", "--quiet", "--log-format", "plain",
               "--out", tmp_path / "plain", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    proc = sim("--duration", "0.05", "--no-plots", "--no-replay", "--quiet", "--out", tmp_path / "enc", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    with np.load(tmp_path / "plain" / "log.npz") as z:
        plain = {k: z[k] for k in z.files if k != logfile.LOG_METADATA_KEY}
    encoded, meta = logfile.read_log(tmp_path / "enc")
    assert meta["version"] == 2 and list(plain) == list(encoded) == list(ARRAY_NAMES_IN_ORDER)
    for name in ARRAY_NAMES:
        np.testing.assert_array_equal(encoded[name], plain[name])
    for bad in (("--log-format", "parquet"), ("--batch", tmp_path / "t.txt", "--log-format", "plain")):
        (tmp_path / "t.txt").write_text("0.5 0.2 1.9\n")
        proc = sim("--duration", "0.05", "--quiet", *bad, "--out", tmp_path / "never", cwd=tmp_path)
        assert proc.returncode == 2 and "--log-format" in proc.stderr and len(proc.stderr.splitlines()) == 1, proc.stderr
    assert not (tmp_path / "never").exists()


def test_cli_csv_on_request_and_every_nth_row(tmp_path):
    out = tmp_path / "r"
    proc = sim("--duration", "0.2", "--csv-every", "4", "--no-plots", "--quiet", "--out", out, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["RUN.json", "log.csv", "log.npz", "replay.html", "summary.json"]
    table = np.loadtxt(out / "log.csv", delimiter=",", skiprows=1)
    z = logfile.read_log(out / "log.npz")[0]
    t, chi = z["t"], z["chi"]
    assert t.size == 201 and table.shape[0] == 51
    np.testing.assert_array_equal(table[:, 0], t[::4])
    np.testing.assert_array_equal(table[:, 1:9], chi[::4])
    proc = sim("--duration", "0.05", "--csv", "--no-plots", "--quiet", "--out", out, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert len((out / "log.csv").read_text().splitlines()) == 1 + 51
    for bad in (("--csv-every", "0"), ("--csv-every", "x")):
        proc = sim("--duration", "0.05", *bad, "--out", tmp_path / "never", cwd=tmp_path)
        assert proc.returncode == 2 and "--csv-every" in proc.stderr and len(proc.stderr.splitlines()) == 1
    targets = tmp_path / "t.txt"
    targets.write_text("0.77587 0.5 1.3816\n")
    proc = sim("--batch", targets, "--csv", "--out", tmp_path / "never", cwd=tmp_path)
    assert proc.returncode == 2 and "--csv" in proc.stderr
    assert not (tmp_path / "never").exists()


def test_options_reach_the_run(tmp_path):
    out = tmp_path / "r"
    proc = sim(
        "--duration", "0.2", "--integrator", "euler", "--target", "0.5", "0.2", "1.9", "0.1", "0", "0",
        "--gravity-compensation", "--no-plots", "--quiet", "--out", out, cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "" and proc.stderr == ""
    assert not any((out / name).exists() for name in plots.FIGURE_FILES)
    s = json.loads((out / "summary.json").read_text())
    assert s["gravity_compensation"] is True
    assert s["integrator"] == "euler"
    assert s["duration_s"] == 0.2
    assert not any("no gravity compensation" in note for note in s["notes"])
    z = logfile.read_log(out / "log.npz")[0]
    assert z["t"].shape == (201,)
    np.testing.assert_allclose(z["ee_pos_err"] + z["ee_pos"], np.tile([0.5, 0.2, 1.9], (201, 1)), atol=1e-12)
    np.testing.assert_allclose(z["ee_euler_err"][0], [0.1, 0.0, 0.0], atol=1e-9)


def test_scenario_file_and_default_run_dir(tmp_path):
    scen = tmp_path / "hover.toml"
    scen.write_text(
        '[scenario]\nname = "hover"\nduration = 0.1\nbase_position0 = [0.0, 0.0, 2.0]\n'
        "ee_position_desired = [0.27587, 0.0, 1.8816]\n"
    )
    proc = sim("--scenario", scen, "--no-plots", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    dirs = list((tmp_path / "runs").iterdir())
    assert len(dirs) == 1 and re.fullmatch(r"hover-\d{8}-\d{6}(-\d+)?", dirs[0].name)
    assert str(dirs[0].name) in proc.stdout
    z = logfile.read_log(dirs[0] / "log.npz")[0]
    assert z["t"].shape == (101,)
    np.testing.assert_allclose(z["ee_pos_err"][0], 0.0, atol=1e-12)  # the file's target is the start
    # hover at the target stays put (within the arm's ~1 mm sag: no gravity compensation by default)
    assert np.abs(z["ee_pos_err"]).max() < 3e-3
    assert np.abs(z["chi"][:, :3] - [0.0, 0.0, 2.0]).max() < 1e-3


@pytest.fixture()
def bad_files(tmp_path):
    unknown = tmp_path / "unknown_key.toml"
    unknown.write_text("[gains.xy]\nkp = [10.0, -10.0]\nkq = 3.0\n")
    bad_value = tmp_path / "bad_scenario.toml"
    bad_value.write_text("[scenario]\nintegrator = \"leapfrog\"\n")
    return {"unknown": unknown, "bad_value": bad_value}


@pytest.mark.parametrize(
    "args, needles",
    [
        (["--integrator", "bogus"], ["--integrator", "bogus"]),
        (["--target", "1", "2", "3", "4"], ["--target", "4"]),
        (["--dt", "-0.001"], ["--dt", "-0.001"]),
        (["--duration", "0"], ["--duration"]),
        (["--model", "does/not/exist"], ["--model", "does/not/exist"]),
        (["--gains", "{unknown}"], ["gains.xy.kq", "unknown key"]),
        (["--scenario", "{bad_value}"], ["scenario.integrator", "leapfrog"]),
        (["--gains", "missing.toml"], ["--gains", "missing.toml"]),
        (["--dt", "0.5", "--duration", "0.1"], ["--dt", "0.5"]),
    ],
)
def test_bad_input_exit_2(tmp_path, bad_files, args, needles):
    args = [a.format(**bad_files) for a in args]
    out = tmp_path / "never"
    proc = sim(*args, "--out", out, cwd=tmp_path, timeout=120)
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    err = proc.stderr.strip()
    assert "Traceback" not in err
    assert len(err.splitlines()) == 1, err
    for needle in needles:
        assert needle in err, (needle, err)
    assert not out.exists()


def test_bad_input_leaves_no_default_run_directory(tmp_path):
    proc = sim("--dt", "0.5", "--duration", "0.1", cwd=tmp_path, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert not (tmp_path / "runs").exists()


def test_divergence_exit_3_still_writes_log(tmp_path):
    # a 5 ms step destabilises the sampled wrist loop (CONVENTIONS.md: 2 ms already does)
    out = tmp_path / "div"
    proc = sim("--dt", "0.005", "--duration", "1", "--out", out, cwd=tmp_path)
    assert proc.returncode == 3, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    assert "diverged" in proc.stderr and "t = " in proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "diverged" and s["divergence"]
    assert s["divergence"] in proc.stderr
    z = logfile.read_log(out / "log.npz")[0]
    n = z["t"].shape[0]
    assert 1 <= n < 201  # stopped early, rows up to the divergence
    assert set(z) == set(ARRAY_NAMES)
    assert z["chi"].shape == (n, 8)
    assert np.all(np.isfinite(z["chi"]))
    for name in plots.FIGURE_FILES:
        assert _is_png(out / name), name


def test_cli_reused_out_drops_an_earlier_batch(tmp_path, capsys):
    out = tmp_path / "run"
    targets = tmp_path / "t.txt"
    targets.write_text("0.77587 0.5 1.3816\n")
    assert cli.main(["--batch", str(targets), "--duration", "0.05", "--quiet", "--out", str(out)]) == 0
    assert (out / "batch.npz").is_file()
    assert cli.main(["--duration", "0.05", "--quiet", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(["RUN.json", *runfiles.RUN_FILES, *plots.FIGURE_FILES, "replay.html"])
    assert capsys.readouterr().err == ""


def test_cli_out_with_user_files_exit_2_one_line_nothing_run(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("\\documentclass{article}")
    proc = sim("--duration", "0.05", "--out", out, cwd=tmp_path, timeout=120)
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "--out" in err and str(out) in err and "thesis.tex" in err
    assert [p.name for p in out.iterdir()] == ["thesis.tex"]
    assert proc.stdout == ""  # refused before the run: no summary table


def test_cli_unwritable_out_exit_2_one_line(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    out = blocker / "run"  # mkdir fails as it does on a read-only or missing parent, also as root
    proc = sim("--duration", "0.05", "--quiet", "--out", out, cwd=tmp_path, timeout=120)
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "cannot write the run directory" in err and str(out) in err


def test_cli_disk_full_while_writing_exit_2_leaves_incomplete(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"

    def disk_full(result, path):
        Path(path).write_bytes(PNG_MAGIC)  # a figure half on disk
        raise OSError(28, "No space left on device")

    monkeypatch.setitem(plots.FIGURE_MAKERS, plots.FIGURE_FILES[-1], disk_full)
    assert cli.main(["--duration", "0.05", "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "No space left on device" in err and str(out) in err
    names = {p.name for p in out.iterdir()}
    assert "INCOMPLETE" in names and "RUN.json" not in names and plots.FIGURE_FILES[-1] not in names
    assert not any(n.startswith(".") for n in names)


def test_cli_errors_found_against_the_model_name_the_scenario_file(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[scenario]\nq0 = [0.1]\n")
    proc = subprocess.run([sys.executable, "-m", "amv_codegen.sim", "--scenario", str(f), "--duration", "0.01",
                           "--out", str(tmp_path / "run")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().endswith(f"error: {f}: field 'scenario.q0' = [0.1]: expected 2 joint values "
                                        "(the model has 2 joints)")


def test_cli_reports_a_too_long_run_under_its_option(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "amv_codegen.sim", "--duration", "1e9", "--out", str(tmp_path / "r")],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "error: --duration 1000000000.0: the run's log would take" in proc.stderr
    assert not (tmp_path / "r").exists()


def test_cli_model_option_takes_a_bundled_models_name(tmp_path):
    res = sim("--model", "pelican_2dof_quadx", "--duration", "0.2", "--no-plots", "--no-replay", "--out", "run",
              cwd=tmp_path)  # tmp_path has no generated/: the name resolves inside the package
    assert res.returncode == 0, res.stderr
    assert "on model 'pelican_2dof_quadx'" in res.stdout
    bad = sim("--model", "nope", "--duration", "0.2", cwd=tmp_path)
    assert bad.returncode == 2
    (line,) = bad.stderr.strip().splitlines()
    assert line.endswith("error: --model 'nope': nope: no such directory and no bundled model of that name "
                         "(bundled: borinot, pelican_2dof, pelican_2dof_quadx)"), line
