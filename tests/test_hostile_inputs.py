"""Hostile files and environments (issue 28): no write through a planted link, no allocation from a
file's own claims, input files that are regular and bounded, stores checked before they are continued.

Every hostile file is made here, in ``tmp_path``; whatever could allocate what it claims runs in a
subprocess whose address space is capped with ``resource.setrlimit(RLIMIT_AS, ...)``, so that a
regression fails the test instead of the machine.  A refusal is exactly one ``error:`` line of at
most 500 characters, exit status 2, nothing written and no user file changed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from amv_codegen.spec import files

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src"
MODELS = SRC / "amv_codegen" / "models"
#: Address-space cap of the subprocesses fed hostile files (the interpreter, numpy and the model fit in it).
MEMORY_CAP = 1536 * 2**20


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(SRC), str(REPO)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    env["MPLBACKEND"] = "Agg"
    return env


def _bounded(args, *, cwd: Path, cap: int = MEMORY_CAP, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python -m ...args`` with its address space capped at ``cap`` bytes."""
    code = textwrap.dedent(f"""
        import resource, runpy, sys
        resource.setrlimit(resource.RLIMIT_AS, ({cap}, {cap}))
        sys.argv = {['-m', *map(str, args[1:])]!r}
        runpy.run_module({str(args[0])!r}, run_name="__main__", alter_sys=True)
    """)
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, env=_env(), capture_output=True, text=True,
                          timeout=timeout)


def _cli(*args, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *map(str, args)], cwd=cwd, env=_env(), capture_output=True,
                          text=True, timeout=timeout)


def _refused(proc: subprocess.CompletedProcess, *words: str) -> str:
    """The one error line of a refusal (exit 2, no traceback), checked to name ``words``."""
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-3000:])
    assert len(lines) == 1, proc.stderr[-3000:]
    assert "error: " in lines[0] and len(lines[0]) <= 500, lines[0]
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def _tree(path: Path) -> dict:
    """Every entry under ``path`` with its type and content hash (what "nothing written" compares)."""
    out = {}
    for p in sorted(path.rglob("*")):
        if p.is_symlink():
            out[str(p.relative_to(path))] = ("link", os.readlink(p))
        elif p.is_file():
            out[str(p.relative_to(path))] = ("file", p.read_bytes())
        else:
            out[str(p.relative_to(path))] = ("dir",)
    return out


@pytest.fixture(scope="module")
def short_run():
    """Two seconds of the paper's scenario on the bundled benchmark."""
    from amv_codegen.sim import run

    return run(duration=2.0)


@pytest.fixture
def victim(tmp_path):
    """A user's file a planted link points at: it must keep its content."""
    v = tmp_path / "victim.txt"
    v.write_text("the user's own file\n")
    return v


# --------------------------------------------------------------------------- 1. planted links


def test_claim_removes_a_planted_link_and_never_writes_its_target(tmp_path, victim):
    tmp = tmp_path / ".partial-x"
    tmp.symlink_to(victim)
    files.claim(tmp)
    assert not tmp.is_symlink() and tmp.is_file() and tmp.stat().st_size == 0
    assert victim.read_text() == "the user's own file\n"


def test_write_atomic_replaces_a_link_at_the_destination_instead_of_writing_through_it(tmp_path, victim):
    dest = tmp_path / "out.txt"
    dest.symlink_to(victim)
    files.write_text(dest, "ours")
    assert not dest.is_symlink() and dest.read_text() == "ours"
    assert victim.read_text() == "the user's own file\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt", "victim.txt"]  # no temporary left


def test_write_atomic_leaves_nothing_when_the_writer_fails(tmp_path):
    def broken(path: Path) -> None:
        path.write_text("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        files.write_atomic(tmp_path / "a.txt", broken)
    assert list(tmp_path.iterdir()) == []


def test_replay_never_writes_through_a_link_planted_at_its_temporary_name(short_run, model, tmp_path, victim):
    from amv_codegen import replay
    from amv_codegen.sim import logfile, rundir

    run_dir = tmp_path / "run"
    rundir.write_run(short_run, run_dir)
    (run_dir / ".partial-replay.html").symlink_to(victim)
    replay.write_replay(run_dir, short_run, model=model)
    assert victim.read_text() == "the user's own file\n"
    page = run_dir / "replay.html"
    assert page.is_file() and not page.is_symlink() and replay.is_replay(page)
    assert not (run_dir / ".partial-replay.html").exists()
    # --out with a planted temporary beside it: the page is written under a fresh name, the link unused
    out_dir = tmp_path / "pages"
    out_dir.mkdir()
    (out_dir / ".partial-page.html").symlink_to(victim)
    proc = _cli("amv_codegen.replay", run_dir, "--out", out_dir / "page.html", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert victim.read_text() == "the user's own file\n"
    assert replay.is_replay(out_dir / "page.html")


def test_run_directory_files_are_never_written_through_planted_partial_links(short_run, tmp_path, victim):
    from amv_codegen.sim import logfile, rundir

    run_dir = tmp_path / "run"
    rundir.write_run(short_run, run_dir, csv=True)
    # a previous run of ours, with links planted at the partial names its record makes "ours"
    for name in ("log.npz", "summary.json", "log.csv", "RUN.json", "INCOMPLETE"):
        (run_dir / f".partial-{name}").symlink_to(victim)
    rundir.write_run(short_run, run_dir, csv=True)
    assert victim.read_text() == "the user's own file\n"
    assert not any(p.is_symlink() for p in run_dir.iterdir())
    arrays, meta = logfile.read_log(run_dir)
    assert np.array_equal(arrays["chi"], short_run.chi)


# --------------------------------------------------------------------------- 7. the log names its model


def test_replay_of_a_log_only_directory_refuses_another_model(short_run, tmp_path):
    from amv_codegen.runtime.model import default_model_dir
    from amv_codegen.sim import logfile, rundir

    run_dir = tmp_path / "run"
    rundir.write_run(short_run, run_dir)
    (run_dir / "summary.json").unlink()  # only log.npz says which model flew
    meta = logfile.read_log(run_dir)[1]
    assert meta["model"] == "pelican_2dof"
    before = _tree(run_dir)
    quadx = default_model_dir().parent / "pelican_2dof_quadx"
    proc = _cli("amv_codegen.replay", run_dir, "--model", quadx, cwd=tmp_path)
    _refused(proc, "'pelican_2dof' (log.npz)", "'pelican_2dof_quadx'")
    assert _tree(run_dir) == before


# --------------------------------------------------------------------------- 2. logs that claim more than they hold


def _npy_header(shape, dtype="<f8") -> bytes:
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": tuple(shape)})
    return buf.getvalue()


def _log_dir(tmp_path: Path, name: str) -> Path:
    d = tmp_path / name
    d.mkdir()
    return d


def test_npz_member_claiming_petabytes_is_refused_in_one_line(tmp_path):
    import zipfile

    run_dir = _log_dir(tmp_path, "claims")
    with zipfile.ZipFile(run_dir / "log.npz", "w") as zf:
        zf.writestr("t.npy", _npy_header((10**15,)) + b"\0" * 16)
    assert (run_dir / "log.npz").stat().st_size < 400
    before = _tree(tmp_path)
    proc = _bounded(["amv_codegen.replay", run_dir], cwd=tmp_path)
    _refused(proc, "log.npz", "'t'", "(1000000000000000,)")
    assert _tree(tmp_path) == before


def test_encoded_log_with_an_edited_shape_is_refused_before_allocating(short_run, tmp_path):
    import zipfile

    from amv_codegen.sim import logfile, rundir

    run_dir = tmp_path / "run"
    rundir.write_run(short_run, run_dir)
    log = run_dir / "log.npz"
    with zipfile.ZipFile(log) as zf:
        members = {i.filename: zf.read(i) for i in zf.infolist()}
    meta_member = logfile.LOG_METADATA_KEY + ".npy"
    import io

    meta = json.loads(str(np.load(io.BytesIO(members[meta_member]))))
    meta["storage"]["chi"]["shape"] = [10**9, meta["storage"]["chi"]["shape"][1]]
    buf = io.BytesIO()
    np.save(buf, np.array(json.dumps(meta)))
    members[meta_member] = buf.getvalue()
    with zipfile.ZipFile(log, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    before = _tree(tmp_path)
    proc = _bounded(["amv_codegen.replay", run_dir], cwd=tmp_path)
    _refused(proc, "log.npz", "'chi'", "1000000000")
    assert _tree(tmp_path) == before


def test_deflate_bomb_log_is_refused_without_inflating_it(tmp_path):
    import zipfile
    import zlib

    run_dir = _log_dir(tmp_path, "bomb")
    n = 2**28  # 2 GiB of float64 zeros, honestly declared, deflated to about 2 MB
    with zipfile.ZipFile(run_dir / "log.npz", "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        with zf.open("t.npy", "w", force_zip64=True) as fh:
            fh.write(_npy_header((n,)))
            zeros = bytes(1 << 24)
            for _ in range(n * 8 // len(zeros)):
                fh.write(zeros)
    assert (run_dir / "log.npz").stat().st_size < 64 * 2**20
    proc = _bounded(["amv_codegen.replay", run_dir], cwd=tmp_path, cap=1024 * 2**20)
    _refused(proc, "log.npz", "'t'", "decompression bomb")
    # the codec's own streams are inflated in bounded steps too: a column that inflates past its rows
    from amv_codegen.sim import logcodec

    data, info = logcodec.encode(np.zeros(1000))
    bomb = zlib.compress(bytes(8 * 10**6), 9)
    with pytest.raises(logcodec.CodecError, match="expected 8000"):
        logcodec.decode(bomb, {**info, "sizes": [len(bomb)]})


# --------------------------------------------------------------------------- 3. input files: regular and bounded


def test_read_input_refuses_devices_fifos_directories_and_oversized_files(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    big = tmp_path / "big.toml"
    with open(big, "wb") as fh:  # sparse: the size is checked before a byte is read
        fh.truncate(files.TEXT_FILE_LIMIT + 1)
    link = tmp_path / "zero.toml"
    link.symlink_to("/dev/zero")
    for path, problem in ((Path("/dev/zero"), "is a device"), (link, "is a device"), (fifo, "is a FIFO"),
                          (tmp_path, "is a directory"), (big, "more than the 16 MiB")):
        with pytest.raises(files.InputFileError, match=problem) as info:
            files.read_input(path, field="scenario", source="sweep.toml")
        assert str(info.value).startswith("sweep.toml: field 'scenario' = ")


def _sim(tmp_path, *args):
    return _bounded(["amv_codegen.sim", "--duration", "0.05", "--no-plots", "--no-replay", "--out", tmp_path / "out",
                     *args], cwd=tmp_path, timeout=600)


def test_sim_refuses_device_inputs_in_one_line_and_writes_nothing(tmp_path):
    (tmp_path / "wind.toml").write_text('[wind]\nkind = "file"\nfile = "/dev/zero"\n')
    zero_csv = tmp_path / "zero.csv"
    zero_csv.symlink_to("/dev/zero")
    (tmp_path / "traj.toml").write_text('[trajectory]\nkind = "file"\nfile = "zero.csv"\n')
    cases = [(("--conditions", "/dev/zero"), "/dev/zero"), (("--conditions", tmp_path / "wind.toml"), "is a device"),
             (("--trajectory", zero_csv), "not a file"), (("--trajectory", tmp_path / "traj.toml"), "is a device"),
             (("--scenario", "/dev/zero"), "/dev/zero"), (("--gains", "/dev/zero"), "/dev/zero")]
    for args, word in cases:
        before = _tree(tmp_path)
        _refused(_sim(tmp_path, *args), word)
        assert _tree(tmp_path) == before, args


def test_oversized_wind_file_is_refused_by_its_size(tmp_path):
    big = tmp_path / "wind.csv"
    with open(big, "wb") as fh:
        fh.truncate(files.TABLE_FILE_LIMIT + 1)
    (tmp_path / "wind.toml").write_text('[wind]\nkind = "file"\nfile = "wind.csv"\n')
    before = _tree(tmp_path)
    _refused(_sim(tmp_path, "--conditions", tmp_path / "wind.toml"), "wind.csv", "more than the 512 MiB")
    assert _tree(tmp_path) == before


def test_large_valid_tables_parse_in_c_to_the_same_values_as_line_by_line(tmp_path):
    from amv_codegen.spec.conditions import _wind_rows, read_wind_file
    from amv_codegen.spec.trajectory import load_csv

    rng = np.random.default_rng(7)
    n = 300_000  # several chunks at a small chunk size below
    rows = np.column_stack([np.arange(n) * 1e-3, rng.normal(size=(n, 3))])
    text = "t,wx,wy,wz\n# a comment\n" + "\n".join(",".join(map(repr, r)) for r in rows.tolist()) + "\n"
    (tmp_path / "wind.csv").write_text(text)
    t, w = read_wind_file(tmp_path / "wind.csv")
    assert np.array_equal(t, rows[:, 0]) and np.array_equal(w, rows[:, 1:])
    slow = _wind_rows(tmp_path / "wind.csv", 1, text.encode().split(b"\n"), header=True)
    assert np.array_equal(slow, rows)
    pose = np.column_stack([rows[:, 0], rng.uniform(-1, 1, size=(n, 6))])
    (tmp_path / "ref.csv").write_text("t,x,y,z,yaw,pitch,roll\n" + "\n".join(",".join(map(repr, r)) for r in pose.tolist()))
    tr = load_csv(tmp_path / "ref.csv")
    assert np.array_equal(tr.t, pose[:, 0]) and np.array_equal(tr.pose, pose[:, 1:])
    # a bad cell deep in the file is still named by its line
    bad = text.replace(repr(float(rows[200_000, 2])), "x", 1)
    (tmp_path / "bad.csv").write_text(bad)
    from amv_codegen.spec.validate import SpecError

    with pytest.raises(SpecError, match="line 200003"):
        read_wind_file(tmp_path / "bad.csv")


def test_chunks_split_at_line_ends_only():
    raw = b"".join(b"%d,%d\n" % (i, i) for i in range(1000))
    got = [(start, lines) for start, lines in files.line_chunks(raw, chunk_bytes=37)]
    assert [ln for _, lines in got for ln in lines] == raw.split(b"\n")[:-1]
    assert all(start == 1 + sum(len(x) for _, x in got[:k]) for k, (start, _) in enumerate(got))


@pytest.mark.tools("cc")
def test_derive_refuses_a_urdf_linked_to_dev_zero(tmp_path):
    link = tmp_path / "robot.urdf"
    link.symlink_to("/dev/zero")
    before = _tree(tmp_path)
    proc = _bounded(["derive", link, "--out", tmp_path / "gen"], cwd=REPO)
    _refused(proc, "robot.urdf", "is a device")
    assert _tree(tmp_path) == before


def test_sweep_refuses_a_scenario_that_is_a_device(tmp_path):
    spec = tmp_path / "sweep.toml"
    spec.write_text('[sweep]\nscenario = "/dev/zero"\nduration = 0.5\n[[parameter]]\npath = "gains.z.kp"\nvalues = [8.0]\n')
    before = _tree(tmp_path)
    proc = _bounded(["amv_codegen.sweep", spec, "--out", tmp_path / "out"], cwd=tmp_path)
    _refused(proc, "/dev/zero", "is a device")
    assert _tree(tmp_path) == before


# --------------------------------------------------------------------------- 5. --resume checks the store

TINY_SWEEP = """
[sweep]
name = "tiny"
duration = 0.2
chunk_size = 1
[[parameter]]
path = "gains.z.kp"
values = [8.0, 9.0, 10.0, 11.0]
[metrics]
keep = ["final_ee_pos_err"]
time_series = ["chi"]
every = 0.1
"""


def _sweep(spec: Path, out: Path, *args) -> subprocess.CompletedProcess:
    return _cli("amv_codegen.sweep", spec, "--out", out, "--no-plot", "--no-replays", "--quiet", "--workers", "1",
                *args, cwd=spec.parent, timeout=900)


def _table(out: Path) -> dict:
    from amv_codegen.sweep.store import read_metrics

    t = read_metrics(out).to_pydict()
    return {k: t[k] for k in ("run", "final_ee_pos_err", "ok")}


@pytest.mark.tools("cc")
def test_resume_reruns_missing_or_damaged_chunks_and_refuses_a_missing_zarr(tmp_path):
    pytest.importorskip("zarr")  # the sweep extra is installed by make test
    spec = tmp_path / "sweep.toml"
    spec.write_text(TINY_SWEEP)
    out = tmp_path / "out"
    proc = _sweep(spec, out, "--no-compact")
    assert proc.returncode == 0, proc.stderr
    full = _table(out)
    assert full["run"] == [0, 1, 2, 3]
    parts = out / "metrics.parquet"
    (parts / "part-000001.parquet").unlink()
    damaged = parts / "part-000002.parquet"
    damaged.write_bytes(damaged.read_bytes()[:40])
    proc = _sweep(spec, out, "--resume", "--no-compact")
    assert proc.returncode == 0, proc.stderr
    assert "chunk 1: its Parquet part is missing" in proc.stderr and "chunk 2: its Parquet part is damaged" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert _table(out) == full
    # a Zarr object a marker lists, gone: that chunk runs again
    obj = next(p for p in (out / "results.zarr" / "series.chi").rglob("*") if p.is_file() and p.name != "zarr.json")
    obj.unlink()
    proc = _sweep(spec, out, "--resume", "--no-compact")
    assert proc.returncode == 0 and "its Zarr object series.chi/" in proc.stderr, proc.stderr
    assert obj.is_file()
    # compacted, then damaged: every chunk in it runs again
    proc = _sweep(spec, out, "--resume")
    assert proc.returncode == 0, proc.stderr
    compacted = parts / "compacted.parquet"
    assert compacted.is_file() and not list(parts.glob("part-*"))
    compacted.write_bytes(compacted.read_bytes()[:-30] + bytes(30))
    proc = _sweep(spec, out, "--resume")
    assert proc.returncode == 0 and "compacted.parquet is damaged" in proc.stderr, proc.stderr
    assert _table(out) == full
    # results.zarr gone: refused, nothing changed
    import shutil

    shutil.rmtree(out / "results.zarr")
    before = _tree(tmp_path)
    _refused(_sweep(spec, out, "--resume"), "results.zarr is missing or damaged")
    assert _tree(tmp_path) == before


# --------------------------------------------------------------------------- 4. sweep memory and disk estimated first

HUGE_SWEEPS = {
    "long runs": ('[sweep]\nduration = 1e6\nruns = 2\ndesign = "random"\n[[parameter]]\npath = "gains.z.kp"\n'
                  'range = [8.0, 12.0]\n[metrics]\ntime_series = ["chi"]\nevery = 0.001\n', "sweep.duration"),
    "lhs 1e8": ('[sweep]\nruns = 100000000\ndesign = "lhs"\n[[parameter]]\npath = "gains.z.kp"\nrange = [8.0, 12.0]\n',
                "sweep.runs"),
    "normal 1e8": ('[sweep]\nruns = 100000000\ndesign = "random"\n[[parameter]]\npath = "gains.z.kp"\n'
                   'distribution = "normal"\nmean = 10.0\nstd = 1.0\n', "sweep.runs"),
    "grid 1e4 x 1e4": ('[sweep]\n[[parameter]]\npath = "gains.z.kp"\nrange = [8.0, 12.0]\nnum = 10000\n'
                       '[[parameter]]\npath = "gains.z.kd"\nrange = [1.0, 5.0]\nnum = 10000\n', "field 'parameter'"),
}


@pytest.mark.parametrize("case", sorted(HUGE_SWEEPS))
def test_sweeps_too_large_for_memory_are_refused_before_anything_is_written(tmp_path, case):
    text, field = HUGE_SWEEPS[case]
    spec = tmp_path / "sweep.toml"
    spec.write_text(text)
    before = _tree(tmp_path)
    proc = _bounded(["amv_codegen.sweep", spec, "--out", tmp_path / "out", "--no-plot", "--no-replays"], cwd=tmp_path)
    _refused(proc, field, "of memory", "allowed (half the memory)")
    assert _tree(tmp_path) == before  # no SWEEP.json, no spec.toml


def test_memory_budget_follows_the_address_space_limit():
    code = ("import resource; resource.setrlimit(resource.RLIMIT_AS, (2**31, 2**31)); "
            "from amv_codegen.spec import files; print(files.memory_budget())")
    out = subprocess.run([sys.executable, "-c", code], env=_env(), capture_output=True, text=True, check=True)
    assert int(out.stdout) == 2**30


# --------------------------------------------------------------------------- 6. inverted URDF joint limits

_LINK = ('<link name="{0}"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" '
         'iyz="0"/></inertial></link>')


def test_inverted_urdf_joint_limits_are_refused_like_the_model_files(tmp_path):
    urdf = tmp_path / "robot.urdf"
    urdf.write_text('<?xml version="1.0"?>\n<robot name="r">' + _LINK.format("b") + _LINK.format("l1")
                    + '<joint name="j1" type="revolute"><parent link="b"/><child link="l1"/><axis xyz="0 1 0"/>'
                    '<limit lower="2" upper="-2" effort="1" velocity="1"/></joint></robot>\n')
    before = _tree(tmp_path)
    proc = _cli("derive", urdf, "--out", tmp_path / "out", cwd=REPO)
    _refused(proc, str(urdf), "'joint[j1].limit'", "[2.0, -2.0]", "lower <= upper")
    assert _tree(tmp_path) == before


# --------------------------------------------------------------------------- 8. minor: warnings, numbers, signals


def test_waypoints_too_close_give_one_line_without_warnings_or_numpy_reprs(tmp_path):
    wp = tmp_path / "wp.toml"
    wp.write_text('[trajectory]\nkind = "waypoints"\n[[trajectory.waypoint]]\nt = 0.0\nposition = [0.7, 0.5, 1.4]\n'
                  'euler = [0.0, 0.0, 0.0]\n[[trajectory.waypoint]]\nt = 1e-300\nposition = [0.8, 0.5, 1.4]\n'
                  'euler = [0.0, 0.0, 0.0]\n')
    line = _refused(_sim(tmp_path, "--trajectory", wp), "wp.toml", "not a valid target")
    assert "np.float64" not in line and "RuntimeWarning" not in line


def test_spec_errors_print_numpy_values_as_numbers():
    from amv_codegen.spec.validate import SpecError

    text = str(SpecError("f.toml", "x", [np.float64(1.5), np.float64("nan")], "bad"))
    assert text == "f.toml: field 'x' = [1.5, nan]: bad"


def _signalled(tmp_path: Path, signum: int) -> tuple[subprocess.CompletedProcess, Path]:
    """amv-sim with figures, sent ``signum`` once its run directory is being written; then 3 s of quiet."""
    import signal  # noqa: F401 - the caller's constants
    import time

    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "amv_codegen.sim", "--duration", "20", "--no-replay", "--out", out],
                            cwd=tmp_path, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 600
    while not (out / "INCOMPLETE").exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    os.kill(proc.pid, signum)
    stdout, stderr = proc.communicate(timeout=600)
    time.sleep(3.0)  # a child that outlived the process would write meanwhile
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr), out


@pytest.mark.tools("cc")
@pytest.mark.parametrize("signame, status, word", [("SIGTERM", 143, "terminated"), ("SIGINT", 130, "interrupted")])
def test_a_signal_ends_the_sim_in_one_line_and_no_child_writes_afterwards(tmp_path, signame, status, word):
    import signal

    proc, out = _signalled(tmp_path, getattr(signal, signame))
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == status, proc.stderr[-2000:]
    assert len(lines) == 1 and f"error: {word}" in lines[0], proc.stderr[-2000:]
    assert (out / "INCOMPLETE").exists()
    assert not list(out.glob(".partial-*")), sorted(p.name for p in out.iterdir())
