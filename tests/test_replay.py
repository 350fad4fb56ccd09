"""The replay page (``amv_codegen.replay``): kinematics, data, run directories, command line, and a real browser.

* The frames it draws: numpy forward kinematics of the model file against the
  generated ``ee_pose`` and against a prismatic joint's definition; the
  quaternions; a model that is not the run's is refused.
* The page's data: frames at the requested rate (the last row kept), poses
  equal to the kinematics, plot envelopes that hold the full-rate extremes,
  summary and gains, a rotor model's rotors and their thrusts, empty and
  diverged logs; the 120 s paper run's page under 5 MB.
* Run directories: ``log.npz`` and ``log.csv`` read alike; ``replay.html``
  recorded in ``RUN.json`` so the directory can be reused; user files never
  overwritten; ``python -m amv_codegen.replay`` and ``amv-sim --no-replay``.
* In Debian's ``chromium`` (headless, software WebGL): the page loads from
  ``file://`` with no console message, no error and no request (its CSP
  blocks any; a page with a request shows that the check sees it); a
  screenshot shows the vehicle's colours; two times give two pictures; the
  time (``#t=``) moves the plots' cursors linearly.
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from amv_codegen import replay
from amv_codegen.replay import kinematics, page
from amv_codegen.replay.run import RunReadError, read_run
from amv_codegen.sim import rundir
from amv_codegen.spec.model import load_model_spec, parse_model_spec

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src"
MODEL_FILE = SRC / "amv_codegen" / "models" / "pelican_2dof.toml"
VENDOR = SRC / "amv_codegen" / "replay" / "vendor" / "three"


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(SRC), str(REPO)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    env["MPLBACKEND"] = "Agg"
    return env


def _cli(module: str, *args, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *map(str, args)], cwd=cwd, env=_env(),
                          capture_output=True, text=True, timeout=600)


def _payload(text: str) -> dict:
    m = re.search(r'<script type="application/json" id="replay-data">(.*?)</script>', text, re.S)
    assert m, "no replay-data element"
    return json.loads(m.group(1))


def _f32(b64: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(b64), dtype="<f4").astype(float)


@pytest.fixture(scope="module")
def run20():
    """The paper's scenario for 20 s on the bundled benchmark (C backend)."""
    from amv_codegen.sim import run

    return run(duration=20.0)


@pytest.fixture(scope="module")
def run_dir20(run20, model, tmp_path_factory):
    """``run20`` written as a run directory (log.npz, log.csv, summary.json) with its replay.html."""
    out = tmp_path_factory.mktemp("replay") / "run20"
    rundir.write_run(run20, out, csv=True)
    replay.write_replay(out, run20, model=model)
    return out


# --------------------------------------------------------------------------- kinematics


def test_forward_kinematics_is_the_generated_ee_pose(model):
    rng = np.random.default_rng(18)
    chi = np.column_stack([rng.uniform(-2, 2, (40, 3)), rng.uniform(-1.4, 1.4, (40, 3)), rng.uniform(-3, 3, (40, 2))])
    frames = kinematics.vehicle_frames(model.spec, chi)
    for i in range(chi.shape[0]):
        p, R = model.ee_pose(chi[i])
        np.testing.assert_allclose(frames.ee_p[i], p, atol=1e-13)
        np.testing.assert_allclose(frames.ee_R[i], R, atol=1e-13)
    # the shoulder's origin is fixed in B, the wrist's moves with the shoulder angle only
    np.testing.assert_allclose(frames.joint_p[:, 0], chi[:, :3] + frames.base_R @ np.array([0, 0, -0.1184]), atol=1e-13)
    r = np.linalg.norm(frames.joint_p[:, 1] - frames.joint_p[:, 0], axis=1)
    np.testing.assert_allclose(r, 0.17587, atol=1e-13)


def test_prismatic_joint_slides_its_link_along_the_world_axis():
    text = MODEL_FILE.read_text().replace('type = "revolute"\nparent = "upper_arm"', 'type = "prismatic"\nparent = "upper_arm"')
    assert "prismatic" in text
    import tomllib

    spec = parse_model_spec(tomllib.loads(text), source="prismatic.toml", default_name="slider")
    chi0 = np.array([[0.3, -0.2, 1.0, 0.4, 0.1, -0.2, 0.5, 0.0]])
    chi1 = chi0.copy()
    chi1[0, 7] = 0.05  # m
    f0, f1 = kinematics.vehicle_frames(spec, chi0), kinematics.vehicle_frames(spec, chi1)
    np.testing.assert_allclose(f1.ee_p - f0.ee_p, 0.05 * f0.joint_axis[:, 1], atol=1e-14)
    np.testing.assert_allclose(f1.link_R, f0.link_R, atol=1e-15)


@pytest.mark.parametrize("angle", [0.0, 0.3, math.pi / 2, math.pi - 1e-9, math.pi])
def test_quaternions_round_trip_every_pivot(angle):
    axes = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]]) / np.array([[1], [1], [1], [math.sqrt(3)]])
    R = np.concatenate([kinematics.axis_rotations(a, np.array([angle, -angle])) for a in axes])
    q = kinematics.matrices_to_quaternions(R)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-14)
    assert np.all(q[:, 3] >= 0)
    np.testing.assert_allclose(kinematics.quaternions_to_matrices(q), R, atol=1e-12)


def test_another_models_kinematics_is_refused(run20):
    spec = load_model_spec(MODEL_FILE)
    import tomllib

    longer = tomllib.loads(MODEL_FILE.read_text())
    longer["end_effector"]["origin_xyz"] = [0.12, 0.0, 0.0]
    other = parse_model_spec(longer, source="longer.toml", default_name="longer")
    kinematics.check_against_log(kinematics.vehicle_frames(spec, run20.chi), run20.ee_pos, model_name=spec.name)
    with pytest.raises(ValueError, match=r"model 'longer' .* 0\.02 m away from the logged ee_pos"):
        replay.replay_payload(run20, other)


# --------------------------------------------------------------------------- the data


def test_frame_indices_rate_last_row_and_bound():
    t = np.arange(12001) * 1e-3
    idx = page.frame_indices(t, frame_rate=50.0)
    assert idx[0] == 0 and idx[-1] == 12000 and np.all(np.diff(idx) == 20)
    t = np.arange(1005) * 1e-3
    idx = page.frame_indices(t, frame_rate=50.0)
    assert idx[-1] == 1004 and np.all(np.diff(idx)[:-1] == 20) and np.diff(idx)[-1] == 4
    idx = page.frame_indices(np.arange(120001) * 1e-3, frame_rate=1000.0, max_frames=5000)
    assert idx.size <= 5000 and idx[-1] == 120000
    assert page.frame_indices(np.array([0.0]), frame_rate=50.0).tolist() == [0]
    with pytest.raises(ValueError, match="frame_rate"):
        page.frame_indices(t, frame_rate=0.0)


def test_payload_frames_are_the_kinematics_at_the_kept_rows(run20, model):
    data = replay.replay_payload(run20, model, frame_rate=25.0)
    fr = data["frames"]
    idx = page.frame_indices(run20.t, frame_rate=25.0)
    assert fr["n"] == idx.size == 501
    frames = kinematics.vehicle_frames(model.spec, run20.chi[idx])
    np.testing.assert_allclose(_f32(fr["t"]), run20.t[idx], atol=1e-5)
    np.testing.assert_allclose(_f32(fr["base_p"]).reshape(-1, 3), frames.base_p, atol=1e-6)
    np.testing.assert_allclose(_f32(fr["ee_p"]).reshape(-1, 3), run20.ee_pos[idx], atol=1e-6)
    np.testing.assert_allclose(_f32(fr["link_p"]).reshape(-1, 2, 3), frames.link_p, atol=1e-6)
    R = kinematics.quaternions_to_matrices(_f32(fr["link_q"]).reshape(-1, 2, 4))
    np.testing.assert_allclose(R, frames.link_R, atol=1e-6)
    np.testing.assert_allclose(_f32(fr["thrust"]), run20.thrust[idx], rtol=1e-6)
    assert [lk["joint"] for lk in data["geometry"]["links"]] == ["shoulder_pitch", "wrist_roll"]
    np.testing.assert_allclose(data["target"]["p"], [0.77587, 0.5, 1.3816])


def test_plot_envelopes_hold_the_full_rate_extremes(run20, model):
    data = replay.replay_payload(run20, model, frame_rate=5.0)
    idx = page.frame_indices(run20.t, frame_rate=5.0)
    plot = {p["id"]: p for p in data["plots"]}
    assert list(plot)[:3] == ["ee_pos_err", "ee_pos_err_norm", "ee_euler_err"]
    assert {"base_position", "base_attitude", "joints", "thrust"} <= set(plot)
    q2 = run20.chi[:, 7]
    s = plot["joints"]["series"][1]
    assert s["name"].startswith("q2")
    v, lo, hi = _f32(s["v"]), _f32(s["lo"]), _f32(s["hi"])
    np.testing.assert_allclose(v, q2[idx], atol=1e-7)
    # the wrist's fast first transient lies between two frames: only the envelope has it
    assert hi.max() == pytest.approx(q2.max(), rel=1e-6) and lo.min() == pytest.approx(q2.min(), rel=1e-6)
    assert v.max() < q2.max() - 1e-4 or v.min() > q2.min() + 1e-4
    assert np.all(lo <= v + 1e-7) and np.all(v <= hi + 1e-7)


def test_panel_has_summary_outcome_and_gains(run20, model):
    meta = replay.replay_payload(run20, model)["meta"]
    rows = dict(meta["rows"])
    assert rows["model"].startswith("pelican_2dof") and rows["scenario"] == "paper"
    assert rows["status"] == "ok" and rows["integration"].startswith("rk4, dt 1 ms")
    assert meta["outcome"] == {"text": "not converged", "kind": "warn"}  # 20 s of a ~100 s convergence
    assert meta["gains"]["xy"]["kp"] == [10.0, -10.0] and meta["gains"]["clik"]["k"] == [1.0] * 6
    assert meta["title"] == "pelican_2dof · paper · replay"


def test_rotor_model_shows_each_rotor_and_its_thrust():
    from amv_codegen.runtime.model import load_model
    from amv_codegen.sim import run

    borinot = load_model(REPO / "generated" / "borinot")
    assert len(borinot.spec.rotors) == 6
    result = run(model=borinot, duration=0.5)
    assert result.rotor_thrust is not None
    data = replay.replay_payload(result, borinot, frame_rate=20.0)
    pads = data["geometry"]["base"]["pads"]
    np.testing.assert_allclose([p["position"] for p in pads], [r.position for r in borinot.spec.rotors])
    assert [p["thrust_max"] for p in pads] == [r.thrust_max for r in borinot.spec.rotors]
    assert len(data["geometry"]["base"]["struts"]) == 6  # one arm per rotor
    idx = page.frame_indices(result.t, frame_rate=20.0)
    np.testing.assert_allclose(_f32(data["frames"]["rotor_thrust"]).reshape(-1, 6), result.rotor_thrust[idx], rtol=1e-6)
    plot = {p["id"]: p for p in data["plots"]}["rotor_thrust"]
    assert [s["name"] for s in plot["series"]] == [f"f{i}" for i in range(1, 7)]


def test_pages_of_an_empty_and_a_diverged_log(run20, model):
    empty = {"t": np.zeros(0), "chi": np.zeros((0, 8)), "ee_pos": np.zeros((0, 3)), "ee_euler": np.zeros((0, 3))}
    data = _payload(replay.replay_html(empty, model))
    assert data["frames"]["n"] == 0 and data["plots"] == [] and data["target"] is None
    cut = {k: np.array(getattr(run20, k)[:3000]) for k in ("t", "chi", "ee_pos", "ee_euler", "thrust")}
    cut["chi"][-3:] = np.nan  # the last rows of a diverged run
    cut["ee_pos"][-3:] = np.inf
    data = replay.replay_payload(cut, model, summary={"status": "diverged", "divergence": "t = 3 s: tilt"})
    assert np.isnan(_f32(data["frames"]["base_p"])[-3:]).all() and np.isfinite(_f32(data["frames"]["base_p"])[:-3]).all()
    assert data["meta"]["outcome"] == {"text": "diverged", "kind": "bad"}
    assert dict(data["meta"]["rows"])["status"] == "diverged: t = 3 s: tilt"
    json.dumps(data, allow_nan=False)  # strict JSON: the non-finite values live in the float32 arrays only


def test_paper_run_page_is_under_5_mb_and_self_contained(model, tmp_path):
    from amv_codegen.sim import run

    result = run()  # the paper's 120 s
    out = replay.build_replay(result, model, tmp_path / "replay.html")
    size = out.stat().st_size
    assert size <= 5_000_000, size
    text = out.read_text(encoding="utf-8")
    assert _payload(text)["frames"]["n"] == 6001  # 50 frames per simulated second
    assert "default-src 'none'" in text
    # nothing is loaded by address: no src= or href= attribute, no import of a file
    assert not re.search(r"<(script|link|img|iframe)[^>]+(src|href)=", text, re.I)
    assert not re.search(r"""\bimport\s*\(\s*['"]""", text)


def test_vendored_three_is_the_recorded_release():
    table = (VENDOR / "VENDOR.md").read_text()
    recorded = dict(re.findall(r"\| `([^`]+)` \| [^|]+ \| `([0-9a-f]{64})` \|", table))
    assert set(recorded) == {"three.core.min.js", "three.module.min.js", "OrbitControls.js", "LICENSE"}
    for name, digest in recorded.items():
        assert hashlib.sha256((VENDOR / name).read_bytes()).hexdigest() == digest, name
    assert "MIT License" in (VENDOR / "LICENSE").read_text()
    assert f"`three` {page.THREE_VERSION}" in table
    assert f'const t="{page.THREE_VERSION.split(".")[1]}"' in (VENDOR / "three.core.min.js").read_text()[:400]


# --------------------------------------------------------------------------- run directories


def test_csv_and_npz_logs_give_the_same_page_data(run_dir20, tmp_path):
    csv_only = tmp_path / "csv_only"
    csv_only.mkdir()
    for name in ("log.csv", "summary.json"):
        shutil.copy(run_dir20 / name, csv_only / name)
    a, b = read_run(run_dir20), read_run(csv_only)
    assert a.source.name == "log.npz" and b.source.name == "log.csv"
    for name in ("t", "chi", "ee_pos", "ee_euler", "ee_pos_err", "thrust", "body_moment"):
        np.testing.assert_array_equal(a.arrays[name], b.arrays[name])
    assert b.arrays["thrust"].ndim == 1 and b.arrays["chi"].shape == a.arrays["chi"].shape
    assert a.summary == b.summary and a.summary["model"] == "pelican_2dof"


def test_unreadable_run_directories_name_the_file(tmp_path):
    with pytest.raises(RunReadError, match="no such run directory"):
        read_run(tmp_path / "missing")
    with pytest.raises(RunReadError, match=r"no log.npz or log.csv"):
        read_run(tmp_path)
    (tmp_path / "log.csv").write_text("t,chi_0\n0.0,1.0\n")
    with pytest.raises(RunReadError, match=r"log.csv'.*no ee_pos, ee_euler"):
        read_run(tmp_path)


def test_replay_is_recorded_so_the_run_directory_can_be_reused(run_dir20, run20, tmp_path):
    out = tmp_path / "r"
    shutil.copytree(run_dir20, out)
    assert "replay.html" in json.loads((out / "RUN.json").read_text())["files"]
    assert replay.is_replay(out / "replay.html")
    rundir.write_run(run20, out)  # a new run into the same directory replaces every file of the old one
    assert not (out / "replay.html").exists()


def test_a_users_replay_html_is_never_overwritten(run20, model, tmp_path):
    out = tmp_path / "r"
    rundir.write_run(run20, out)
    (out / "replay.html").write_text("mine")
    with pytest.raises(rundir.RunDirError, match="not a file of this run"):
        replay.write_replay(out, run20, model=model)
    assert (out / "replay.html").read_text() == "mine"
    assert "replay.html" not in json.loads((out / "RUN.json").read_text())["files"]
    (tmp_path / "notes.html").write_text("mine too")
    with pytest.raises(FileExistsError):
        replay.build_replay(run20, model, tmp_path / "notes.html")
    assert (tmp_path / "notes.html").read_text() == "mine too"


def test_replay_of_a_run_directory_without_record(run_dir20, model, tmp_path):
    out = tmp_path / "old"
    out.mkdir()
    shutil.copy(run_dir20 / "log.npz", out / "log.npz")  # an older run: no RUN.json, no summary
    path = replay.write_replay(out, model=model)
    data = _payload(path.read_text())
    assert data["meta"]["outcome"]["kind"] == "none" and data["meta"]["gains"] is None
    replay.write_replay(out, model=model, frame_rate=10.0)  # ours (its generator tag): replaced
    assert _payload(path.read_text())["frames"]["n"] == 201
    assert sorted(p.name for p in out.iterdir()) == ["log.npz", "replay.html"]


def test_replay_cli_builds_rebuilds_and_refuses(run_dir20, tmp_path):
    out = tmp_path / "r"
    shutil.copytree(run_dir20, out)
    (out / "replay.html").unlink()
    proc = _cli("amv_codegen.replay", out, "--fps", "10", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(str(out / "replay.html")) and "MB" in proc.stdout
    assert _payload((out / "replay.html").read_text())["frames"]["n"] == 201
    proc = _cli("amv_codegen.replay", out, "--out", tmp_path / "copy.html", cwd=tmp_path)
    assert proc.returncode == 0 and (tmp_path / "copy.html").is_file()

    for args, needle in [
        ((tmp_path / "none",), "no such run directory"),
        ((out, "--fps", "0"), "argument --fps: must be a number in (0, 1000]"),
        ((out, "--model", tmp_path / "none"), "--model"),
    ]:
        proc = _cli("amv_codegen.replay", *args, cwd=tmp_path)
        assert proc.returncode == 2, (args, proc.stderr)
        assert needle in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    summary["model"] = "hexa_9dof"
    (out / "summary.json").write_text(json.dumps(summary))
    before = (out / "replay.html").read_bytes()
    proc = _cli("amv_codegen.replay", out, cwd=tmp_path)
    assert proc.returncode == 2 and "flown with model 'hexa_9dof'" in proc.stderr
    assert (out / "replay.html").read_bytes() == before


def test_sim_writes_the_replay_unless_told_not_to(tmp_path):
    proc = _cli("amv_codegen.sim", "--duration", "0.5", "--no-plots", "--quiet", "--out", tmp_path / "a", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert replay.is_replay(tmp_path / "a" / "replay.html")
    data = _payload((tmp_path / "a" / "replay.html").read_text())
    assert data["frames"]["n"] == 26 and data["meta"]["gains"]["z"]["kp"] == 10.0
    proc = _cli("amv_codegen.sim", "--duration", "0.5", "--no-plots", "--quiet", "--no-replay", "--out", tmp_path / "b",
                cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert not (tmp_path / "b" / "replay.html").exists()
    # the first directory (with its replay) is reused by the next run without complaint
    proc = _cli("amv_codegen.sim", "--duration", "0.2", "--no-plots", "--quiet", "--out", tmp_path / "a", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert _payload((tmp_path / "a" / "replay.html").read_text())["frames"]["n"] == 11


# --------------------------------------------------------------------------- in a browser

#: Headless Chromium with software WebGL (SwiftShader), no profile, no network of its own.
CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
    "--no-first-run", "--no-default-browser-check", "--disable-extensions", "--disable-background-networking",
    "--disable-sync", "--metrics-recording-only", "--hide-scrollbars", "--enable-logging=stderr", "--v=0",
    "--window-size=1280,800", "--virtual-time-budget=8000",
)
#: Width of the 3D view in a 1280 px window (the side panel is 470 px, see player.css).
VIEW_WIDTH = 1280 - 470


def _chromium(page_path: Path, fragment: str, tmp_path: Path, *, screenshot: Path | None = None) -> tuple[str, str]:
    """Load ``page_path#fragment`` in headless Chromium; returns (DOM after the scripts ran, stderr log)."""
    profile = tmp_path / f"profile-{len(list(tmp_path.glob('profile-*')))}"
    mode = [f"--screenshot={screenshot}"] if screenshot else ["--dump-dom"]
    proc = subprocess.run(
        ["chromium", *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *mode, f"{page_path.resolve().as_uri()}#{fragment}"],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout, proc.stderr


def _root_attrs(dom: str) -> dict:
    m = re.search(r"<html([^>]*)>", dom)
    assert m, dom[:500]
    return dict(re.findall(r'([a-z0-9-]+)="([^"]*)"', m.group(1)))


def _console_lines(log: str) -> list[str]:
    return [line for line in log.splitlines() if ":CONSOLE" in line]


def _image(path: Path) -> np.ndarray:
    from matplotlib import image

    img = image.imread(path)  # float RGB(A) in [0, 1]
    return np.round(255 * img[:, :, :3]).astype(int)


def _near(img: np.ndarray, hex_color: str, tol: int = 60) -> int:
    """Pixels whose colour is within ``tol`` (sum of channel differences) of ``hex_color``'s lit shades.

    Lighting scales a surface's colour, so the colour is compared by
    direction (chromaticity) and required to be saturated like it.
    """
    c = np.array([int(hex_color[i:i + 2], 16) for i in (1, 3, 5)], dtype=float)
    px = img.reshape(-1, 3).astype(float)
    s = px.sum(axis=1, keepdims=True)
    chroma = np.where(s > 0, px / np.maximum(s, 1), 0)
    d = np.abs(chroma - c / c.sum()).sum(axis=1) * 255
    saturated = (px.max(axis=1) - px.min(axis=1)) > 0.5 * (c.max() - c.min())
    return int(np.count_nonzero((d < tol / 3) & saturated))


@pytest.fixture(scope="module")
def browser_page(run_dir20, tmp_path_factory):
    """The 20 s run's page and a scratch directory for the browser."""
    return run_dir20 / "replay.html", tmp_path_factory.mktemp("browser")


@pytest.mark.tools("chromium")
def test_page_loads_offline_without_errors_or_requests(browser_page):
    path, scratch = browser_page
    dom, log = _chromium(path, "t=4", scratch)
    attrs = _root_attrs(dom)
    assert attrs.get("data-status") == "ready", attrs
    assert json.loads(html.unescape(attrs["data-errors"])) == []
    assert _console_lines(log) == []
    assert attrs.get("data-time") == "4.0000"
    assert int(attrs.get("data-frames3d", "0")) >= 1


@pytest.mark.tools("chromium")
def test_a_request_would_be_blocked_and_reported(browser_page):
    # the same page asking for one image over the network: the check above would see it
    path, scratch = browser_page
    probe = scratch / "probe.html"
    probe.write_text(path.read_text().replace("<body>", '<body><img src="http://127.0.0.1:9/x.png" alt="">', 1))
    dom, log = _chromium(probe, "t=4", scratch)
    errors = json.loads(html.unescape(_root_attrs(dom)["data-errors"]))
    assert any(e.startswith("blocked: img-src http://127.0.0.1:9/x.png") for e in errors), errors
    assert any("Content Security Policy" in line for line in _console_lines(log))


@pytest.mark.tools("chromium")
def test_screenshots_show_the_vehicle_and_change_with_time(browser_page):
    path, scratch = browser_page
    shots = {}
    for t in ("1", "15"):
        shots[t] = scratch / f"t{t}.png"
        _, log = _chromium(path, f"t={t}", scratch, screenshot=shots[t])
        assert _console_lines(log) == []
    early, late = (_image(shots[t]) for t in ("1", "15"))
    assert early.shape == (800, 1280, 3)
    view = early[:760, :VIEW_WIDTH]  # the 3D view, above the controls
    assert view.std() > 5  # not blank
    assert _near(view, page.COLORS["base"]) > 300, "the base's orange"
    assert _near(view, page.COLORS["link"]) > 100, "the arm links' blue"
    assert _near(view, page.COLORS["joint"]) > 50, "the joints' yellow"
    assert _near(view, page.COLORS["base"]) < 0.05 * view.shape[0] * view.shape[1]  # a body, not a tint
    changed = np.abs(early[:760, :VIEW_WIDTH] - late[:760, :VIEW_WIDTH]).sum(axis=2) > 30
    assert changed.mean() > 0.002, changed.mean()


@pytest.mark.tools("chromium")
def test_time_moves_the_plot_cursors(browser_page):
    path, scratch = browser_page
    cursors = {}
    for t in (0, 4, 16):
        dom, _ = _chromium(path, f"t={t}", scratch)
        assert re.search(rf'id="plots"[^>]*data-cursor-t="{t}\.0000"', dom), "the plots' time"
        xs = re.findall(r'<canvas class="plot-cursor"[^>]* data-cursor-x="([0-9.]+)"', dom)
        assert len(xs) >= 8, "one cursor per plot"
        cursors[t] = np.array([float(x) for x in xs])
    for xs in cursors.values():
        assert np.ptp(xs) < 0.2  # every plot shows the same moment
    x0, x4, x16 = (cursors[t][0] for t in (0, 4, 16))
    assert x4 > x0 + 20
    assert (x16 - x0) / (x4 - x0) == pytest.approx(4.0, rel=0.01)  # linear in time


@pytest.mark.tools("chromium")
def test_playing_advances_the_time(browser_page):
    # the animation loop runs on the page's clock (virtual under --virtual-time-budget): from t = 1 s at 1x
    # it has advanced; on a loaded machine it may have reached the end of the 20 s run, and then it has
    # stopped there (the button says Play again) -- both hold at any speed of the machine.  How much page time
    # the virtual budget grants the animation varies (0.5 s to the whole run measured), so "advanced" is > 0.1 s.
    path, scratch = browser_page
    dom, log = _chromium(path, "t=1&play=1&speed=1", scratch)
    attrs = _root_attrs(dom)
    assert json.loads(html.unescape(attrs["data-errors"])) == [] and _console_lines(log) == []
    t = float(attrs["data-time"])
    assert 1.1 < t <= 20.0, attrs["data-time"]
    button = "Play" if t == 20.0 else "Pause"  # at the end: paused; before it: still playing
    assert re.search(rf'<button id="play"[^>]*>{button}<', dom), (t, re.findall(r'<button id="play"[^>]*>\w+<', dom))
    cursor = re.search(r'id="plots"[^>]*data-cursor-t="([0-9.]+)"', dom)
    assert cursor and float(cursor.group(1)) == pytest.approx(t, abs=1e-3)


# --------------------------------------------------------------------------- batch entries and sweep worst cases


def _page_of(path: Path) -> dict:
    return _payload(path.read_text(encoding="utf-8"))


def _assert_page_is_run(pg: dict, chi: np.ndarray, t: np.ndarray, model_spec) -> None:
    """The page's frames are the kinematics of ``chi`` (N, nq) at times ``t`` (N,), at the page's kept rows."""
    idx = page.frame_indices(t)
    assert pg["frames"]["n"] == idx.size
    assert np.array_equal(_f32(pg["frames"]["t"]), t[idx].astype("<f4"))
    want = kinematics.vehicle_frames(model_spec, chi[idx])
    assert np.array_equal(_f32(pg["frames"]["base_p"]), want.base_p.reshape(-1).astype("<f4"))
    assert np.array_equal(_f32(pg["frames"]["link_p"]), want.link_p.reshape(-1).astype("<f4"))
    assert np.array_equal(_f32(pg["frames"]["ee_p"]), want.ee_p.reshape(-1).astype("<f4"))


def test_selections_of_batch_entries():
    from amv_codegen.replay.entries import parse_selection, worst_entries

    assert parse_selection("3, 0,3,worst:2") == ([3, 0], 2)
    for bad in ("", "x", "worst:0", "worst:2,worst:1", "-1", "1.5"):
        with pytest.raises(ValueError):
            parse_selection(bad)
    # not ok first (the earliest stop first), then the largest final error; NaN is the worst error
    status = ["ok", "diverged", "ok", "ok", "diverged", "ok"]
    err = np.array([0.1, 0.0, 0.3, np.nan, 0.0, 0.2])
    assert worst_entries(status, err, count=6, t_final=np.array([5, 4.0, 5, 5, 1.0, 5])) == [4, 1, 3, 2, 5, 0]


@pytest.fixture(scope="module")
def batch_with_entries(model, tmp_path_factory):
    """A 3-run batch (4 s each) through ``amv-sim --batch --replays 2,worst:1``, and the same batch in Python with its logs."""
    from amv_codegen.cli.sim import main
    from amv_codegen.sim import run_batch

    tmp = tmp_path_factory.mktemp("batch")
    targets = [[0.77587, 0.5, 1.3816], [0.7, 0.45, 1.30], [0.8, 0.55, 1.42, 0.2, 0.0, 0.0]]
    (tmp / "t.txt").write_text("\n".join(" ".join(map(str, tg)) for tg in targets) + "\n")
    out = tmp / "b"
    assert main(["--batch", str(tmp / "t.txt"), "--duration", "4", "--replays", "2,worst:1", "--out", str(out), "--quiet"]) == 0
    res = run_batch(targets=targets, model=model, duration=4.0, log=("chi",))
    return out, res, targets


def test_batch_entries_get_run_directories_equal_to_the_batch_entry(batch_with_entries, model):
    from amv_codegen.replay.entries import worst_entries
    from amv_codegen.sim import run

    out, res, targets = batch_with_entries
    worst = worst_entries(res.status, res.ee_pos_err_norm, count=1)[0]
    chosen = list(dict.fromkeys([2, worst]))
    summary = json.loads((out / "batch_summary.json").read_text())
    assert summary["replays"] == {str(i): f"b-run{i}" for i in chosen}
    assert sorted(p.name for p in out.parent.iterdir() if p.name.startswith("b-run")) == sorted(f"b-run{i}" for i in chosen)
    for i in chosen:
        entry = out.parent / f"b-run{i}"
        assert {"log.npz", "summary.json", "replay.html", "RUN.json"} <= {p.name for p in entry.iterdir()}
        rows = int(res.rows[i])
        t = np.arange(rows) * res.control_period[i]
        pg = _page_of(entry / "replay.html")
        # the page shows the batch's own entry (its logged chi) ...
        _assert_page_is_run(pg, res.logs["chi"][i, :rows], t, model.spec)
        # ... which is the single run of that target, bit for bit
        single = run(model=model, target=targets[i], duration=4.0)
        assert np.array_equal(single.chi, res.logs["chi"][i, :rows])
        assert pg["frames"] == replay.replay_payload(single, model, log_name="log.npz")["frames"]
        assert pg["target"]["p"] == pytest.approx(targets[i][:3])


def test_batch_replays_bad_selection_is_refused_before_running(tmp_path, capsys):
    from amv_codegen.cli.sim import EXIT_BAD_INPUT, main

    (tmp_path / "t.txt").write_text("0.77587 0.5 1.3816\n0.7 0.45 1.30\n")
    for argv, match in ((["--replays", "5"], "run index 5 is outside the batch (runs 0 .. 1"),
                        (["--replays", "worst:x"], "--replays: 'worst:x'"),
                        (["--replays", "0", "--no-replay"], "do not combine")):
        assert main(["--batch", str(tmp_path / "t.txt"), "--duration", "0.1", *argv, "--out", str(tmp_path / "o"),
                     "--quiet"]) == EXIT_BAD_INPUT
        assert match in capsys.readouterr().err
        assert not (tmp_path / "o").exists() and not list(tmp_path.glob("o-run*"))
    assert main(["--duration", "0.1", "--replays", "0", "--out", str(tmp_path / "o"), "--quiet"]) == EXIT_BAD_INPUT
    assert "--replays applies to --batch only" in capsys.readouterr().err


_SWEEP = """
[sweep]
name = "worst"
duration = 3.0
chunk_size = 2

[[parameter]]
path = "gains.z.kp"
values = [5.0, 15.0]
[[parameter]]
path = "scenario.ee_position_desired[0]"
values = [0.6, 0.9]

[metrics]
keep = ["final_ee_pos_err", "final_chi"]
"""


@pytest.fixture(scope="module")
def sweep_with_worst(tmp_path_factory):
    """A 4-run grid sweep with its worst cases re-run into ``worst/run<i>/``."""
    from amv_codegen.sweep.execute import run_sweep
    from amv_codegen.sweep.plan import plan_sweep
    from amv_codegen.sweep.spec import load_sweep_spec

    tmp = tmp_path_factory.mktemp("sweep")
    (tmp / "worst.toml").write_text(_SWEEP)
    plan = plan_sweep(load_sweep_spec(tmp / "worst.toml"))
    summary = run_sweep(plan, tmp / "out", workers=1, replays=True)
    return plan, summary, tmp / "out"


def test_sweep_worst_cases_get_replays_equal_to_their_single_runs(sweep_with_worst):
    from amv_codegen.sim import run
    from amv_codegen.sweep.chunk import run_inputs
    from amv_codegen.sweep.store import open_results

    plan, summary, out = sweep_with_worst
    assert len(summary["worst"]) == 4
    report = (out / "report.md").read_text()
    ds = open_results(out)
    for w in summary["worst"]:
        i = w["run"]
        assert w["replay"] == f"worst/run{i}/replay.html"
        assert f"[3D replay](worst/run{i}/replay.html)" in report
        kw = run_inputs(plan.config, plan.bindings, plan.values, i)
        single = run(kw["scenario"], model=plan.model, target=kw.get("target"))
        pg = _page_of(out / w["replay"])
        _assert_page_is_run(pg, single.chi, single.t, plan.model.spec)
        assert np.array_equal(single.chi[-1], ds["final_chi"][i].values)  # and that is the sweep's run
        assert json.loads((out / "worst" / f"run{i}" / "summary.json").read_text())["final_ee_pos_err_norm_m"] == \
            float(ds["final_ee_pos_err"][i])


@pytest.mark.tools("chromium")
def test_pages_of_a_batch_entry_and_a_sweep_worst_case_load_in_the_browser(batch_with_entries, sweep_with_worst, tmp_path):
    out, _, _ = batch_with_entries
    _, summary, sweep_out = sweep_with_worst
    for path in (out.parent / "b-run2" / "replay.html", sweep_out / summary["worst"][0]["replay"]):
        shot = tmp_path / f"{len(list(tmp_path.glob('*.png')))}.png"
        dom, log = _chromium(path, "t=2", tmp_path)
        attrs = _root_attrs(dom)
        assert attrs.get("data-status") == "ready" and json.loads(html.unescape(attrs["data-errors"])) == []
        assert _console_lines(log) == [] and attrs.get("data-time") == "2.0000"
        _chromium(path, "t=2", tmp_path, screenshot=shot)
        view = _image(shot)[:760, :VIEW_WIDTH]
        assert view.std() > 5 and _near(view, page.COLORS["base"]) > 300 and _near(view, page.COLORS["link"]) > 100


# --------------------------------------------------------------------------- URDF visual meshes

MESHES = SRC / "amv_codegen" / "models" / "borinot" / "meshes"


def _grid_mesh(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A bumpy square surface of n x n quads (2 n^2 triangles), seeded."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    v = np.stack([x.ravel(), y.ravel(), 0.05 * rng.standard_normal(x.size)], axis=1)
    k = np.arange(n * (n + 1)).reshape(n, n + 1)[:, :n].ravel()
    f = np.concatenate([np.stack([k, k + 1, k + n + 2], 1), np.stack([k, k + n + 2, k + n + 1], 1)])
    return v, f


def test_vertex_clustering_keeps_the_budget_the_shape_and_no_degenerate_triangle():
    from amv_codegen.replay import meshes

    v, f = _grid_mesh(60)
    assert f.shape[0] == 7200
    dv, df = meshes.decimate_to(v, f, max_faces=800)
    assert 200 < df.shape[0] <= 800
    assert np.all(df[:, 0] != df[:, 1]) and np.all(df[:, 1] != df[:, 2]) and np.all(df[:, 0] != df[:, 2])
    assert np.all(dv.min(axis=0) >= v.min(axis=0) - 1e-12) and np.all(dv.max(axis=0) <= v.max(axis=0) + 1e-12)
    assert np.ptp(dv[:, 0]) > 0.9 and np.ptp(dv[:, 1]) > 0.9  # still the whole square
    again = meshes.decimate_to(v, f, max_faces=800)
    assert np.array_equal(again[0], dv) and np.array_equal(again[1], df)  # deterministic
    assert np.array_equal(meshes.decimate_to(v, f, max_faces=10_000)[1], f)  # under the budget: itself


def test_stl_round_trip(tmp_path):
    from amv_codegen.replay import meshes

    v, f = _grid_mesh(4)
    meshes.write_stl(tmp_path / "a.stl", v, faces=f, header="test")
    rv, rf = meshes.read_stl(tmp_path / "a.stl")
    np.testing.assert_array_equal(np.sort(rv[rf].reshape(-1, 9), axis=0),
                                  np.sort(v.astype("<f4").astype(float)[f].reshape(-1, 9), axis=0))
    (tmp_path / "b.stl").write_bytes(b"not a mesh at all")
    with pytest.raises(ValueError, match="b.stl"):
        meshes.read_stl(tmp_path / "b.stl")


@pytest.fixture(scope="module")
def borinot_run():
    from amv_codegen.runtime.model import load_model
    from amv_codegen.sim import run

    borinot = load_model(REPO / "generated" / "borinot")
    return borinot, run(model=borinot, duration=4.0)


def test_borinot_page_draws_its_urdf_meshes_as_bundled(borinot_run):
    from amv_codegen.replay import meshes

    borinot, result = borinot_run
    geo = replay.replay_payload(result, borinot)["geometry"]["meshes"]
    items = geo["items"]
    assert [(it["frame"], it["link"]) for it in items] == [
        ("base", "borinot__base_link"), (0, "flying_arm_2__link1"), (1, "flying_arm_2__link2")]
    assert [it["color"] for it in items] == ["#8ea1bf", "#4c4c4c", "#4c4c4c"]  # the URDF's materials
    assert geo["triangles"] <= meshes.MAX_TRIANGLES and geo["bytes"] <= meshes.MAX_MESH_BYTES
    for it in items:  # under the budget: the bundled triangles, quantised to int16 on the mesh's box
        v, f = meshes.read_stl(MESHES / f"{it['link']}.stl")
        pos = np.frombuffer(base64.b64decode(it["positions"]), dtype="<i2").reshape(-1, 3)
        idx = np.frombuffer(base64.b64decode(it["index"]), dtype="<u2").reshape(-1, 3)
        got = np.asarray(it["offset"]) + np.asarray(it["step"]) * pos
        assert idx.shape == f.shape == (it["source_triangles"], 3)
        np.testing.assert_allclose(got[idx], v[f], atol=float(max(it["step"])))
    # over a triangle budget: decimated to it; over a byte budget: none (the simple shapes)
    vis = meshes.visual_meshes(borinot.spec)
    assert meshes.mesh_payload(vis, max_triangles=3000)["triangles"] <= 3000
    small = meshes.mesh_payload(vis, max_bytes=10_000)
    assert small["items"] == [] and "over the page's budget" in small["note"]
    assert replay.replay_payload(result, borinot, meshes=False)["geometry"]["meshes"]["items"] == []


def test_models_without_matching_meshes_keep_the_simple_shapes(run20, model, tmp_path):
    from amv_codegen.replay import meshes
    from amv_codegen.runtime.model import load_model

    assert replay.replay_payload(run20, model)["geometry"]["meshes"]["items"] == []  # pelican: no URDF
    borinot = load_model(REPO / "generated" / "borinot")
    urdf = (SRC / "amv_codegen" / "models" / "borinot" / "borinot_flying_arm_2.urdf").read_text()
    shutil.copytree(MESHES, tmp_path / "meshes")
    (tmp_path / "same.urdf").write_text(urdf)
    assert len(meshes.visual_meshes(borinot.spec, urdf=tmp_path / "same.urdf")) == 3
    (tmp_path / "moved.urdf").write_text(urdf.replace('xyz="0 -0.160 -0.03715"', 'xyz="0 -0.170 -0.03715"'))
    assert meshes.visual_meshes(borinot.spec, urdf=tmp_path / "moved.urdf") == []  # another arm: not its meshes
    shutil.rmtree(tmp_path / "meshes")
    assert meshes.visual_meshes(borinot.spec, urdf=tmp_path / "same.urdf") == []  # no bundled STL


def test_borinot_paper_length_page_size(tmp_path):
    from amv_codegen.runtime.model import load_model
    from amv_codegen.sim import run

    borinot = load_model(REPO / "generated" / "borinot")
    out = replay.build_replay(run(model=borinot), borinot, tmp_path / "replay.html")  # its own 60 s scenario
    assert out.stat().st_size <= 5_000_000, out.stat().st_size
    assert len(_payload(out.read_text())["geometry"]["meshes"]["items"]) == 3


@pytest.mark.tools("chromium")
def test_mesh_pixels_appear_in_the_browser(borinot_run, tmp_path):
    borinot, result = borinot_run
    shots = {}
    for name, with_meshes in (("meshes", True), ("shapes", False)):
        path = replay.build_replay(result, borinot, tmp_path / f"{name}.html", meshes=with_meshes)
        dom, log = _chromium(path, "t=2", tmp_path)
        attrs = _root_attrs(dom)
        assert attrs.get("data-status") == "ready" and _console_lines(log) == []
        assert attrs.get("data-meshes") == ("3" if with_meshes else "0")
        shots[name] = tmp_path / f"{name}.png"
        _chromium(path, "t=2", tmp_path, screenshot=shots[name])
    mesh_view, shape_view = (_image(shots[k])[:760, :VIEW_WIDTH] for k in ("meshes", "shapes"))
    urdf_blue = "#8ea1bf"  # the base's URDF material (light_blue)
    assert _near(mesh_view, urdf_blue, tol=30) > 1500
    assert _near(shape_view, urdf_blue, tol=30) < 0.1 * _near(mesh_view, urdf_blue, tol=30)
    assert _near(shape_view, page.COLORS["base"]) > 300 > _near(mesh_view, page.COLORS["base"])  # no orange box


# --------------------------------------------------------------------------- video export


def test_gif_export_is_an_animation_of_distinct_frames(run_dir20, tmp_path):
    from PIL import Image, ImageSequence

    proc = _cli("amv_codegen.replay", run_dir20, "--out", tmp_path / "page.html", "--video", tmp_path / "run.gif",
                "--video-fps", "0.5", "--video-speed", "1", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "run.gif (11 frames" in proc.stdout  # 20 s at 1x, 0.5 frame per s: t = 0, 2, .., 20
    with Image.open(tmp_path / "run.gif") as im:
        assert im.format == "GIF" and im.n_frames == 11 and im.size == (640, 480)
        frames = [np.asarray(f.convert("RGB"), dtype=int) for f in ImageSequence.Iterator(im)]
    distinct = {hashlib.sha256(f.tobytes()).hexdigest() for f in frames}
    assert len(distinct) >= 10
    assert np.abs(frames[0] - frames[-1]).sum(axis=2).astype(bool).mean() > 0.002


@pytest.mark.tools("ffmpeg", "ffprobe")
def test_mp4_export_is_h264_with_distinct_frames(run_dir20, tmp_path):
    proc = _cli("amv_codegen.replay", run_dir20, "--out", tmp_path / "page.html", "--video", tmp_path / "run.mp4",
                "--video-fps", "1", "--video-speed", "2", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    probe = subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0", "-show_entries",
                            "stream=codec_name,width,height,nb_read_frames", "-of", "json", str(tmp_path / "run.mp4")],
                           capture_output=True, text=True, check=True)
    stream = json.loads(probe.stdout)["streams"][0]
    assert stream["codec_name"] == "h264" and (stream["width"], stream["height"]) == (640, 480)
    assert int(stream["nb_read_frames"]) == 11  # 20 s at 2x, 1 frame per s
    raw = subprocess.run(["ffmpeg", "-v", "error", "-i", str(tmp_path / "run.mp4"), "-f", "rawvideo", "-pix_fmt", "rgb24", "-"],
                         capture_output=True, check=True).stdout
    frames = np.frombuffer(raw, dtype=np.uint8).reshape(-1, 480, 640, 3)
    assert frames.shape[0] == 11
    assert len({hashlib.sha256(f.tobytes()).hexdigest() for f in frames}) >= 2
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).sum(axis=2).__gt__(30).mean() > 0.002


def test_video_bad_input_is_one_line(run_dir20, tmp_path):
    proc = _cli("amv_codegen.replay", run_dir20, "--out", tmp_path / "page.html", "--video", tmp_path / "run.avi",
                cwd=tmp_path)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and ".mp4 or .gif" in proc.stderr
    assert not (tmp_path / "page.html").exists() and not (tmp_path / "run.avi").exists()


def test_sweep_cli_writes_the_worst_replays_unless_told_not_to(tmp_path):
    spec = tmp_path / "w.toml"
    spec.write_text(_SWEEP.replace("duration = 3.0", "duration = 0.5"))
    for argv, want in (([], True), (["--no-replays"], False)):
        out = tmp_path / f"out{len(argv)}"
        proc = _cli("amv_codegen.sweep", spec, "--out", out, "--quiet", "--no-plot", *argv, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        summary = json.loads((out / "summary.json").read_text())
        pages = [out / "worst" / f"run{w['run']}" / "replay.html" for w in summary["worst"]]
        assert len(pages) == 4 and all(p.is_file() for p in pages) == want
        assert ("[3D replay](worst/" in (out / "report.md").read_text()) == want
    # an interrupted-and-resumed or re-summarised sweep replaces its worst/ (it is one of the sweep's own entries)
    proc = _cli("amv_codegen.sweep", spec, "--out", tmp_path / "out0", "--quiet", "--no-plot", "--resume", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in (tmp_path / "out0" / "worst").iterdir()) == sorted(f"run{i}" for i in range(4))


def test_bundled_meshes_are_what_the_script_makes_from_example_robot_data(tmp_path):
    from example_robot_data.robots_loader import getModelPath

    robots = Path(getModelPath("borinot_description/urdf/borinot_flying_arm_2.urdf"))
    proc = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "bundle_meshes.py"), str(MESHES.parent / "borinot_flying_arm_2.urdf"),
         str(robots / "borinot_description" / "meshes"), str(tmp_path), "--triangles", "6000",
         "--triangles", "flying_arm_2__link1.dae=2500", "--triangles", "flying_arm_2__link2.dae=2000"],
        capture_output=True, text=True, env=_env(), timeout=600)
    assert proc.returncode == 0, proc.stderr
    made = sorted(p.name for p in tmp_path.glob("*.stl"))
    assert made == sorted(p.name for p in MESHES.glob("*.stl")) == [
        "borinot__base_link.stl", "flying_arm_2__link1.stl", "flying_arm_2__link2.stl"]
    for name in made:
        assert (tmp_path / name).read_bytes() == (MESHES / name).read_bytes(), name
