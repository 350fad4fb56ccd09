"""A generated model directory is checked against its MANIFEST.json and the current contract before it is used.

Each test copies ``generated/pelican_2dof``, tampers with one thing and
expects :func:`load_model` (or what compiles the copy's C) to refuse it with a
one-line :class:`GeneratedModelError`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from amv_codegen.contract import digest, layouts
from amv_codegen.runtime import loop, model as model_mod
from amv_codegen.runtime.model import GeneratedModelError, load_model

ROOT = Path(__file__).resolve().parents[1]
BUNDLED = ROOT / "generated" / "pelican_2dof"
PRE = "amv_pelican_2dof_"

#: Loads the directory argv[1] and evaluates its mass matrix; exit 3 and the message on a refusal.
LOAD_AND_CALL = """
import sys
import numpy as np
from amv_codegen.runtime.model import GeneratedModelError, load_model
try:
    print(load_model(sys.argv[1]).mass_matrix(np.zeros(8)).shape)
except GeneratedModelError as exc:
    print(exc)
    sys.exit(3)
"""


@pytest.fixture
def copy(tmp_path) -> Path:
    d = tmp_path / "gen" / "pelican_2dof"
    shutil.copytree(BUNDLED, d)
    return d


def _manifest(d: Path) -> dict:
    return json.loads((d / "MANIFEST.json").read_text())


def _write_manifest(d: Path, m: dict) -> None:
    (d / "MANIFEST.json").write_text(json.dumps(m, indent=2) + "\n")


def _refusal(d: Path) -> str:
    """The message of load_model's refusal of ``d``: one line naming ``d`` and the way to regenerate."""
    with pytest.raises(GeneratedModelError) as exc:
        load_model(d)
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith(f"{d}: ")
    assert "; regenerate with `python -m derive " in msg
    return msg


def _set_output_shape(d: Path, function: str, shape: list) -> None:
    m = _manifest(d)
    (entry,) = [e for e in m["functions"] if e["name"] == function]
    entry["outputs"][0]["shape"] = shape
    _write_manifest(d, m)


def _swap_offset_macros(header: Path) -> None:
    """Swap the values of AMV_..._PARAMS_RP_KP and _RP_KD (the file keeps its size)."""
    text = header.read_text()
    kp = re.search(r"(#define AMV_PELICAN_2DOF_PARAMS_RP_KP )(\d+)", text)
    kd = re.search(r"(#define AMV_PELICAN_2DOF_PARAMS_RP_KD )(\d+)", text)
    assert kp and kd and kp.group(2) != kd.group(2) and len(kp.group(2)) == len(kd.group(2))
    text = text.replace(kp.group(0), kp.group(1) + kd.group(2)).replace(kd.group(0), kd.group(1) + kp.group(2))
    header.write_text(text)


def test_untouched_copy_loads_and_gives_the_bundled_mass_matrix(copy):
    rng = np.random.default_rng(20240610)
    chi = rng.uniform(-1.0, 1.0, 8)
    a = load_model(copy).mass_matrix(chi)
    b = load_model(BUNDLED).mass_matrix(chi)
    assert a.shape == (8, 8)
    np.testing.assert_array_equal(a, b)


def test_manifest_lists_every_written_file_with_its_sha256():
    m = _manifest(BUNDLED)
    on_disk = sorted(p.relative_to(BUNDLED).as_posix() for p in BUNDLED.rglob("*") if p.is_file())
    assert list(m["files"]) == [r for r in on_disk if r != "MANIFEST.json"]
    assert "model.toml" in m["files"] and f"firmware/{PRE}controller.c" in m["files"]
    for rel, sha in m["files"].items():
        assert hashlib.sha256((BUNDLED / rel).read_bytes()).hexdigest() == sha, rel
    assert m["contract_digest"] == digest.contract_digest()


def test_output_shape_changed_to_2x2_is_refused_in_a_subprocess_without_crashing(copy):
    _set_output_shape(copy, "mass_matrix", [2, 2])
    res = subprocess.run([sys.executable, "-c", LOAD_AND_CALL, str(copy)], capture_output=True, text=True, check=False)
    # a crash is a negative status (SIGABRT/SIGSEGV) or 134/139; trusting the shape returns a (2, 2) matrix (status 0)
    assert res.returncode == 3, (res.returncode, res.stdout, res.stderr)
    assert "function mass_matrix: output A has shape [2, 2], the model's is [8, 8]" in res.stdout


def test_swapped_function_symbols_are_refused(copy):
    m = _manifest(copy)
    fns = {e["name"]: e for e in m["functions"]}
    fns["ee_pose"]["symbol"], fns["jacobians"]["symbol"] = fns["jacobians"]["symbol"], fns["ee_pose"]["symbol"]
    _write_manifest(copy, m)
    assert f"function ee_pose has symbol '{PRE}jacobians', not '{PRE}ee_pose'" in _refusal(copy)


def test_swapped_offset_macros_in_the_controller_header_are_refused(copy):
    _swap_offset_macros(copy / f"{PRE}controller.h")
    assert f": {PRE}controller.h was edited after generation" in _refusal(copy)


def test_edited_model_toml_is_refused(copy):
    toml = copy / "model.toml"
    text = toml.read_text()
    assert "mass = 2.0 " in text
    toml.write_text(text.replace("mass = 2.0 ", "mass = 2.5 ", 1))
    assert ": model.toml was edited after generation" in _refusal(copy)


def test_changed_contract_digest_is_refused_as_a_stale_generation(copy):
    m = _manifest(copy)
    m["contract_digest"] = "0" * 64
    _write_manifest(copy, m)
    msg = _refusal(copy)
    assert "generated for another contract" in msg and "the generation is stale" in msg


def test_manifest_without_integrity_records_is_refused_as_stale(copy):
    m = _manifest(copy)
    del m["files"], m["contract_digest"]
    _write_manifest(copy, m)
    msg = _refusal(copy)
    assert "lacks contract_digest, files" in msg and "stale" in msg


@pytest.mark.parametrize("rel", [f"{PRE}gravity.casadi", f"{PRE}rollout.c", "firmware/amv_real.h"])
def test_deleted_file_is_refused_naming_it(copy, rel):
    (copy / rel).unlink()
    assert f": {rel} is missing;" in _refusal(copy)


def test_invalid_json_manifest_is_refused(copy):
    text = (copy / "MANIFEST.json").read_text()
    (copy / "MANIFEST.json").write_text(text[: len(text) // 2])
    assert ": MANIFEST.json is not valid JSON" in _refusal(copy)


def test_warm_load_is_cached_and_a_same_size_edit_with_its_mtime_restored_is_still_refused(copy, monkeypatch):
    load_model(copy)
    hashed = []
    real = model_mod._sha256
    monkeypatch.setattr(model_mod, "_sha256", lambda data: hashed.append(1) or real(data))
    load_model(copy)
    assert hashed == []  # nothing re-hashed while the files are unchanged
    header = copy / f"{PRE}controller.h"
    st = header.stat()
    _swap_offset_macros(header)
    os.utime(header, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert header.stat().st_size == st.st_size and header.stat().st_mtime_ns == st.st_mtime_ns
    assert f": {PRE}controller.h was edited after generation" in _refusal(copy)
    assert hashed  # the changed ctime made it check again


def test_compiled_loop_refuses_c_edited_after_the_model_was_loaded(copy):
    model = load_model(copy)
    src = copy / f"{PRE}controller.c"
    src.write_text(src.read_text() + "/* edited */\n")
    with pytest.raises(GeneratedModelError, match=f"{PRE}controller.c was edited after generation"):
        loop.load_loop(model)


@pytest.mark.parametrize("tamper", ["shape", "header"])
def test_sim_cli_refuses_a_tampered_model_in_one_line_with_status_2(copy, tmp_path, tamper):
    if tamper == "shape":
        _set_output_shape(copy, "mass_matrix", [2, 2])
    else:
        _swap_offset_macros(copy / f"{PRE}controller.h")
    out = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "amv_codegen.sim", "--model", str(copy), "--duration", "0.01",
                          "--out", str(out)], capture_output=True, text=True, check=False, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and str(copy) in lines[0] and "regenerate with" in lines[0], res.stderr
    assert not out.exists()
    assert list(tmp_path.glob("runs")) == []


def test_stability_cli_refuses_a_tampered_model_in_one_line_with_status_2(copy, tmp_path):
    _set_output_shape(copy, "mass_matrix", [2, 2])
    out = tmp_path / "report"
    res = subprocess.run([sys.executable, "-m", "amv_codegen.cli.stability", "--model", str(copy), "--out", str(out)],
                         capture_output=True, text=True, check=False, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "output A has shape [2, 2]" in lines[0], res.stderr
    assert not out.exists()


def test_contract_digest_changes_when_a_layout_field_changes(monkeypatch):
    before = digest.contract_digest()
    last = layouts.TARGET_FIELDS[-1]
    monkeypatch.setattr(layouts, "TARGET_FIELDS", (*layouts.TARGET_FIELDS[:-1], dataclasses.replace(last, size=2)))
    changed = digest.contract_digest()
    monkeypatch.setattr(layouts, "TARGET_FIELDS", (*layouts.TARGET_FIELDS[:-1], last))
    assert changed != before
    assert digest.contract_digest() == before


def test_contract_digest_changes_with_the_conditions_arrays(monkeypatch):
    """A rollout generated for another list of conditions arrays would ignore (or misread) one: stale."""
    before = digest.contract_digest()
    monkeypatch.setattr(layouts, "CONDITIONS_ARRAYS", layouts.CONDITIONS_ARRAYS[:-1])
    assert digest.contract_digest() != before


def test_contract_digest_is_the_same_in_two_processes():
    code = "from amv_codegen.contract.digest import contract_digest; print(contract_digest())"
    outs = [
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                       env=dict(os.environ, PYTHONHASHSEED=seed)).stdout.strip()
        for seed in ("1", "2")
    ]
    assert outs[0] == outs[1] == digest.contract_digest()
    assert re.fullmatch(r"[0-9a-f]{64}", outs[0])


def test_firmware_build_compiles_only_the_listed_files(tmp_path, monkeypatch):
    """A C file added to firmware/ (listed nowhere) is not compiled into the library that gets loaded."""
    import ctypes

    from amv_codegen.runtime.firmware import build_firmware_library

    monkeypatch.setenv("AMV_CODEGEN_CACHE", str(tmp_path / "cache"))
    copy = tmp_path / "pelican_2dof"
    shutil.copytree(BUNDLED, copy)
    marker = tmp_path / "ran"
    (copy / "firmware" / "zz_extra.c").write_text(
        "#include <stdio.h>\n"
        f'__attribute__((constructor)) static void planted(void) {{ FILE* f = fopen("{marker}", "w"); if (f) fclose(f); }}\n')
    lib = build_firmware_library(load_model(copy))
    ctypes.CDLL(str(lib))
    assert not marker.exists()
