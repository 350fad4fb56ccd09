"""`python -m derive`: bad model files, the golden generated/ directory, determinism."""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from derive.check import compare_trees

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "src" / "amv_codegen" / "models" / "pelican_2dof.toml"
GENERATED = ROOT / "generated"


def run_derive(model, out, *extra, env=None):
    return subprocess.run(
        [sys.executable, "-m", "derive", str(model), "--out", str(out), *extra],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
    )


def tree_digest(path: Path) -> dict:
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(path.rglob("*")) if p.is_file()}


BENCH_TEXT = BENCH.read_text()

EIGHT_JOINTS = "\n".join(
    f"""
[[joint]]
name = "j{i}"
type = "revolute"
parent = "{'base' if i == 0 else f'l{i - 1}'}"
child = "l{i}"
origin_xyz = [0.05, 0.0, 0.0]
axis = [0.0, 0.0, 1.0]
[[link]]
name = "l{i}"
mass = 0.01
com = [0.02, 0.0, 0.0]
inertia = [1e-6, 1e-6, 1e-6, 0.0, 0.0, 0.0]
"""
    for i in range(8)
)
BASE_ONLY = """
[base]
mass = 2.0
inertia = [1.24, 1.24, 2.48]
"""

# (case id, model text, field named in the message, value named in the message)
BAD_CASES = [
    ("missing-field", BENCH_TEXT.replace("mass = 2.0 ", "", 1), "base.mass", "None"),
    ("unknown-field", BENCH_TEXT.replace('axis = [0.0, 1.0, 0.0]', 'axis = [0.0, 1.0, 0.0]\ncolour = "red"'), "joint[0].colour", "red"),
    ("unknown-section", BENCH_TEXT + "\n[rotors]\ncount = 4\n", "rotors", "count"),
    ("zero-mass", BENCH_TEXT.replace("mass = 0.070", "mass = 0.0"), "link[0].mass", "0.0"),
    ("negative-mass", BENCH_TEXT.replace("mass = 2.0 ", "mass = -2.0 "), "base.mass", "-2.0"),
    ("inertia-not-pd", BENCH_TEXT.replace("inertia = [8.0e-5, 6.0e-5, 6.0e-5", "inertia = [8.0e-5, -6.0e-5, 6.0e-5"), "link[1].inertia", "-6e-05"),
    ("inertia-triangle", BENCH_TEXT.replace("inertia = [1.24, 1.24, 2.48]", "inertia = [1.0, 1.0, 2.5]"), "base.inertia", "2.5"),
    ("zero-axis", BENCH_TEXT.replace("axis = [1.0, 0.0, 0.0]", "axis = [0.0, 0.0, 0.0]"), "joint[1].axis", "[0.0, 0.0, 0.0]"),
    ("unknown-joint-type", BENCH_TEXT.replace('type = "revolute"', 'type = "spherical"', 1), "joint[0].type", "spherical"),
    ("broken-chain", BENCH_TEXT.replace('parent = "upper_arm"', 'parent = "forearm"'), "joint[1].parent", "forearm"),
    ("cyclic-chain", BENCH_TEXT.replace('parent = "upper_arm"', 'parent = "gripper"'), "joint[1]", "gripper"),
    (
        "branched-chain",
        BENCH_TEXT.replace('parent = "upper_arm"', 'parent = "base"'),
        "joint[1].parent",
        "base",
    ),
    ("duplicate-name", BENCH_TEXT.replace('name = "wrist_roll"', 'name = "shoulder_pitch"'), "joint[1].name", "shoulder_pitch"),
    ("non-finite", BENCH_TEXT.replace("com = [0.08, 0.0, 0.0]", "com = [nan, 0.0, 0.0]"), "link[0].com[0]", "nan"),
    ("infinite", BENCH_TEXT.replace("gravity = 9.81", "gravity = inf"), "environment.gravity", "inf"),
    ("too-many-joints", BASE_ONLY + EIGHT_JOINTS + '\n[end_effector]\nparent = "l7"\n', "joint", "8 joints"),
    ("wrong-shape", BENCH_TEXT.replace("origin_xyz = [0.17587, 0.0, 0.0]", "origin_xyz = [0.17587, 0.0]"), "joint[1].origin_xyz", "[0.17587, 0.0]"),
    ("ee-not-at-tip", BENCH_TEXT.replace('parent = "gripper"', 'parent = "upper_arm"'), "end_effector.parent", "upper_arm"),
    ("toml-syntax", BENCH_TEXT.replace("mass = 2.0 ", "mass = = 2.0 "), "<toml>", "bad"),
    ("base-coordinates", BENCH_TEXT.replace("mass = 2.0 ", 'coordinates = "euler"\nmass = 2.0 ', 1), "base.coordinates", "euler"),
]


@pytest.mark.parametrize("case,text,field,value", BAD_CASES, ids=[c[0] for c in BAD_CASES])
def test_bad_model_file_is_reported_and_nothing_written(tmp_path, case, text, field, value):
    model = tmp_path / "bad.toml"
    model.write_text(text)
    before = tree_digest(GENERATED)
    out = tmp_path / "out"
    out.mkdir()
    res = run_derive(model, out)
    # also the default output root, which is the committed generated/ directory
    res_default = subprocess.run([sys.executable, "-m", "derive", str(model)], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 2, res.stderr
    assert res_default.returncode == 2, res_default.stderr
    msg = res.stderr
    assert "Traceback" not in msg
    assert str(model) in msg, msg
    assert f"'{field}" in msg, msg
    assert value in msg, msg
    assert list(out.iterdir()) == [], "a bad model file must not write anything"
    assert tree_digest(GENERATED) == before, "generated/ changed on bad input"


def test_missing_model_file_is_reported(tmp_path):
    res = run_derive(tmp_path / "nope.toml", tmp_path / "out")
    assert res.returncode == 2
    assert "nope.toml" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "out").exists()


BUNDLED = sorted((ROOT / "src" / "amv_codegen" / "models").glob("*.toml"))


@pytest.mark.parametrize("model_file", BUNDLED, ids=[p.stem for p in BUNDLED])
def test_generated_directory_is_current(model_file, tmp_path):
    """Golden test: a fresh derivation of each bundled model equals the committed generated/<name>."""
    from derive.urdf import load_source

    name = load_source(model_file)[0].name
    res = run_derive(model_file, tmp_path, "--quiet")
    assert res.returncode == 0, res.stderr
    problems = compare_trees(tmp_path / name, GENERATED / name)
    if problems:
        print("\n".join(problems))
    assert not problems, f"generated/{name} is stale: run make derive MODEL={model_file.relative_to(ROOT)} (diff printed above)"


def test_every_bundled_model_is_bundled_and_checked():
    """Every model file of the package has its committed generated/<name> (which the golden test above checks)."""
    from derive.urdf import load_source

    assert [p.name for p in BUNDLED] == ["borinot.toml", "pelican_2dof.toml", "pelican_2dof_quadx.toml"]
    for model_file in BUNDLED:
        assert (GENERATED / load_source(model_file)[0].name / "MANIFEST.json").is_file(), model_file


def test_derivation_is_byte_identical_across_runs_and_hash_seeds(tmp_path):
    digests = []
    for seed in ("1", "12345"):
        env = dict(os.environ, PYTHONHASHSEED=seed)
        out = tmp_path / seed
        res = run_derive(ROOT / "tests" / "models" / "arm3_prismatic.toml", out, "--quiet", env=env)
        assert res.returncode == 0, res.stderr
        digests.append(tree_digest(out))
    assert digests[0] == digests[1]
    assert len(digests[0]) > 10


def test_generated_files_carry_the_fixed_header():
    d = GENERATED / "pelican_2dof"
    for p in sorted(d.glob("*.[ch]")):
        head = p.read_text().splitlines()[0]
        assert "generated by derive/" in head and "do not edit" in head, p
        text = p.read_text()
        assert str(ROOT) not in text, f"absolute path in {p}"
    manifest = (d / "MANIFEST.json").read_text()
    assert str(ROOT) not in manifest


def test_parametric_inertia_option_adds_an_input(tmp_path):
    res = run_derive(BENCH, tmp_path, "--parametric-inertia", "--quiet")
    assert res.returncode == 0, res.stderr
    import json

    manifest = json.loads((tmp_path / "pelican_2dof" / "MANIFEST.json").read_text())
    fd = next(f for f in manifest["functions"] if f["name"] == "forward_dynamics")
    names = [i["name"] for i in fd["inputs"]]
    assert names == ["chi", "dchi", "u", "payload", "inertial"]
    assert fd["inputs"][-1]["shape"] == [7 + 10 * 2]


def test_parametric_inertia_model_equals_baked_model_and_responds_to_parameters(tmp_path):
    import numpy as np

    from amv_codegen.runtime.model import load_model

    res = run_derive(BENCH, tmp_path, "--parametric-inertia", "--quiet")
    assert res.returncode == 0, res.stderr
    par, baked = load_model(tmp_path), load_model()
    assert par.parametric_inertia and not baked.parametric_inertia
    rng = np.random.default_rng(21)
    for _ in range(20):
        chi, dchi, u = rng.normal(size=8), rng.normal(size=8), rng.normal(size=8)
        assert np.allclose(par.mass_matrix(chi), baked.mass_matrix(chi), rtol=1e-13, atol=1e-15)
        assert np.allclose(par.forward_dynamics(chi, dchi, u), baked.forward_dynamics(chi, dchi, u), rtol=1e-11, atol=1e-11)
    params = par.inertial.copy()
    params[7] *= 1.2  # upper-arm mass +20 %
    heavier = par.with_inertial(params)
    assert heavier.total_mass == pytest.approx(baked.total_mass + 0.2 * 0.070)
    chi = np.r_[0, 0, 2.0, 0, 0, 0, 0, 0]
    assert heavier.gravity(chi)[2] == pytest.approx(heavier.total_mass * 9.81)
    with pytest.raises(ValueError, match="baked"):
        baked.with_inertial(params)


# ---------------------------------------------------------------- what derive may overwrite

ARM0 = ROOT / "tests" / "models" / "arm0.toml"


@pytest.fixture(scope="module")
def arm0_model(tmp_path_factory) -> Path:
    """One derivation of arm0 (``<root>/arm0``), copied by the tests that need a previous model."""
    root = tmp_path_factory.mktemp("arm0")
    res = run_derive(ARM0, root, "--quiet")
    assert res.returncode == 0, res.stderr
    return root / "arm0"


def hidden_entries(root: Path) -> list[str]:
    return sorted(p.name for p in root.iterdir() if p.name.startswith("."))


def one_line_error(res) -> str:
    """The stderr of a refused ``--quiet`` derive, checked to be exit 2 and a single line (so no traceback)."""
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    return lines[0]


def make_user_directory(path: Path) -> None:
    path.mkdir()
    (path / "notes.txt").write_text("my notes\n")


def make_file(path: Path) -> None:
    path.write_text("my notes\n")


def make_symlink(path: Path) -> None:
    make_user_directory(path.with_name("elsewhere"))
    path.symlink_to(path.with_name("elsewhere"))


@pytest.mark.parametrize(
    "make,why",
    [(make_user_directory, "without derive's MANIFEST.json"), (make_file, "not a directory"), (make_symlink, "symbolic link")],
    ids=["user-directory", "file", "symlink"],
)
def test_something_not_written_by_derive_at_the_model_path_is_refused_and_untouched(tmp_path, make, why):
    make(tmp_path / "arm0")
    before = {str(p.relative_to(tmp_path)): p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    entries = sorted(p.name for p in tmp_path.iterdir())
    line = one_line_error(run_derive(ARM0, tmp_path, "--quiet"))
    assert str(tmp_path / "arm0") in line and why in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == entries, "nothing may be created beside the refused path"
    assert {str(p.relative_to(tmp_path)): p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before


def test_directory_of_another_models_manifest_is_refused(tmp_path, arm0_model):
    """A MANIFEST of derive but for a different model name is not this model's: refused."""
    shutil.copytree(arm0_model, tmp_path / "arm0")
    shutil.copytree(arm0_model, tmp_path / "other")
    manifest = (tmp_path / "other" / "MANIFEST.json").read_text()
    (tmp_path / "arm0" / "MANIFEST.json").write_text(manifest.replace('"model": "arm0"', '"model": "other"'))
    line = one_line_error(run_derive(ARM0, tmp_path, "--quiet"))
    assert "for model 'arm0'" in line, line


def test_empty_directory_at_the_model_path_is_used(tmp_path):
    (tmp_path / "arm0").mkdir()
    res = run_derive(ARM0, tmp_path, "--quiet")
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "arm0" / "MANIFEST.json").is_file()
    assert hidden_entries(tmp_path) == []


def test_previous_generated_model_is_replaced(tmp_path, arm0_model):
    from amv_codegen.runtime.model import load_model

    shutil.copytree(arm0_model, tmp_path / "arm0")
    (tmp_path / "arm0" / "stale.c").write_text("/* left by an older derive */\n")
    res = run_derive(ARM0, tmp_path, "--quiet")
    assert res.returncode == 0, res.stderr
    assert not (tmp_path / "arm0" / "stale.c").exists()
    assert tree_digest(tmp_path / "arm0") == tree_digest(arm0_model)
    assert hidden_entries(tmp_path) == [], "the previous copy must be removed"
    assert load_model(tmp_path).directory == tmp_path / "arm0"


def test_two_rename_swap_replaces_the_model_and_removes_the_old_copy(tmp_path, arm0_model, monkeypatch):
    """Where the system cannot exchange two paths, the old model is renamed aside, the new one in, the old removed."""
    from derive import pipeline

    monkeypatch.setattr(pipeline, "_exchange", lambda a, b: False)
    shutil.copytree(arm0_model, tmp_path / "arm0")
    (tmp_path / "arm0" / "stale.c").write_text("/* left by an older derive */\n")
    pipeline.derive_model(ARM0, tmp_path)
    assert not (tmp_path / "arm0" / "stale.c").exists()
    assert (tmp_path / "arm0" / "MANIFEST.json").read_text() == (arm0_model / "MANIFEST.json").read_text()
    assert hidden_entries(tmp_path) == []


def test_leftovers_of_an_interrupted_derive_are_cleaned_and_others_kept(tmp_path, arm0_model):
    shutil.copytree(arm0_model, tmp_path / "arm0")
    (tmp_path / ".arm0.tmp-x").mkdir()  # a partial build: MANIFEST.json is written last
    (tmp_path / ".arm0.tmp-x" / "amv_arm0_bias.c").write_text("/* half")
    shutil.copytree(arm0_model, tmp_path / ".arm0.old-y")  # a previous model not yet removed
    (tmp_path / ".arm0.old-empty").mkdir()
    make_user_directory(tmp_path / ".arm0.old-mine")  # not derive's: no MANIFEST
    shutil.copytree(arm0_model, tmp_path / ".other.tmp-z")  # another model's leftover
    res = run_derive(ARM0, tmp_path, "--quiet")
    assert res.returncode == 0, res.stderr
    assert hidden_entries(tmp_path) == [".arm0.old-mine", ".other.tmp-z"]
    assert (tmp_path / ".arm0.old-mine" / "notes.txt").read_text() == "my notes\n"


def test_model_moved_aside_by_a_kill_between_two_renames_is_put_back(tmp_path, arm0_model):
    """Only ``.arm0.old-*`` holds the previous model: it is restored, not deleted, before the new build starts."""
    from derive.pipeline import _clean_leftovers

    shutil.copytree(arm0_model, tmp_path / ".arm0.old-y")
    shutil.copytree(arm0_model, tmp_path / ".arm0.old-partial")
    (tmp_path / ".arm0.old-partial" / "amv_arm0_bias.c").unlink()  # a removal killed half-way
    _clean_leftovers(tmp_path, tmp_path / "arm0", "arm0")
    assert tree_digest(tmp_path / "arm0") == tree_digest(arm0_model)
    assert hidden_entries(tmp_path) == []


def test_load_model_ignores_hidden_leftovers_beside_the_model(tmp_path, arm0_model):
    from amv_codegen.runtime.model import load_model

    shutil.copytree(arm0_model, tmp_path / "arm0")
    shutil.copytree(arm0_model, tmp_path / ".arm0.old-y")
    shutil.copytree(arm0_model, tmp_path / ".arm0.tmp-x")
    assert load_model(tmp_path).directory == tmp_path / "arm0"


def test_out_that_is_a_file_is_one_line_exit_2(tmp_path):
    out = tmp_path / "some_file"
    out.write_text("data\n")
    line = one_line_error(run_derive(ARM0, out, "--quiet"))
    assert str(out) in line and "not a directory" in line, line
    assert out.read_text() == "data\n"


def test_out_below_a_file_is_one_line_exit_2(tmp_path):
    (tmp_path / "some_file").write_text("data\n")
    line = one_line_error(run_derive(ARM0, tmp_path / "some_file" / "sub", "--quiet"))
    assert str(tmp_path / "some_file" / "sub") in line and "Not a directory" in line, line


def test_derive_killed_mid_write_leaves_the_previous_model_loadable(tmp_path, arm0_model):
    from amv_codegen.runtime.model import load_model

    shutil.copytree(arm0_model, tmp_path / "arm0")
    # PYTHONHASHSEED=0: derive runs in this one process (no re-exec), so killing it stops the write
    env = dict(os.environ, PYTHONHASHSEED="0")
    proc = subprocess.Popen([sys.executable, "-m", "derive", str(ARM0), "--out", str(tmp_path), "--quiet"], cwd=ROOT, env=env)
    try:
        deadline = time.monotonic() + 60
        while not list(tmp_path.glob(".arm0.tmp-*")) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)  # into the write of the generated files
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, "derive finished before it could be killed"
    assert load_model(tmp_path).directory == tmp_path / "arm0"
    assert tree_digest(tmp_path / "arm0") == tree_digest(arm0_model)
    res = run_derive(ARM0, tmp_path, "--quiet")
    assert res.returncode == 0, res.stderr
    assert hidden_entries(tmp_path) == []
