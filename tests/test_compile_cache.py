"""The build cache of amv_codegen.runtime.compiled loads only libraries that match their sha256 record.

Every test builds with the real C compiler into its own cache (``tmp_path``).  A path
is never loaded twice in one process here: the dynamic loader would hand back the
library it already mapped for that name without opening the file again.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from amv_codegen.runtime import compiled
from amv_codegen.runtime.model import load_model

pytestmark = pytest.mark.tools("cc")

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join((str(ROOT / "src"), str(ROOT)))}
CHI = np.array([0.3, -0.2, 1.1, 0.4, -0.1, 0.2, 0.5, -0.7])


def _kernel(tmp_path) -> Path:
    src = tmp_path / "k.c"
    src.write_text("double amv_twice(double x) { return 2.0 * x; }\n")
    return src


def _twice(lib_path: Path) -> float:
    lib = ctypes.CDLL(str(lib_path))
    lib.amv_twice.restype, lib.amv_twice.argtypes = ctypes.c_double, [ctypes.c_double]
    return lib.amv_twice(1.25)


def _record(lib: Path) -> Path:
    return lib.with_name(lib.name + ".sha256.json")


def _no_warnings(fn, *args, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = fn(*args, **kw)
    assert not [str(w.message) for w in caught]
    return out


def _mass_matrix_in_subprocess(cache: Path) -> tuple[np.ndarray, Path]:
    """The mass matrix at CHI and the cached library path, from a fresh process using ``cache`` (it builds there)."""
    code = ("import json, numpy as np; from amv_codegen.runtime.model import load_model; "
            f"M = load_model().mass_matrix(np.array({CHI.tolist()})); print(json.dumps(M.tolist()))")
    res = subprocess.run([sys.executable, "-W", "error::RuntimeWarning", "-c", code], check=True, capture_output=True,
                         text=True, env={**ENV, "AMV_CODEGEN_CACHE": str(cache)}, cwd=ROOT)
    (lib,) = cache.glob("pelican_2dof-*/amv_pelican_2dof_mass_matrix.so")
    return np.array(json.loads(res.stdout)), lib


def _planted_library(tmp_path, marker: Path) -> Path:
    """A real shared library whose constructor writes ``marker`` when it is loaded."""
    src = tmp_path / "planted.c"
    src.write_text("#include <stdio.h>\n"
                   "__attribute__((constructor)) static void planted(void) {\n"
                   f'    FILE *f = fopen("{marker}", "w"); if (f) {{ fputs("loaded\\n", f); fclose(f); }}\n'
                   "}\n")
    out = tmp_path / "planted.so"
    subprocess.run([compiled.find_compiler(), "-shared", "-fPIC", "-o", str(out), str(src)], check=True)
    return out


def test_a_planted_library_at_the_cache_path_is_not_loaded_and_a_correct_one_is_rebuilt(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    m0, lib = _mass_matrix_in_subprocess(cache)
    marker = tmp_path / "constructor-ran"
    planted = _planted_library(tmp_path, marker)
    # the plant is effective: loading it runs its constructor
    subprocess.run([sys.executable, "-c", f"import ctypes; ctypes.CDLL({str(planted)!r})"], check=True)
    assert marker.exists()
    marker.unlink()
    os.replace(planted, lib)
    monkeypatch.setenv("AMV_CODEGEN_CACHE", str(cache))
    with pytest.warns(RuntimeWarning, match="does not match its hash record"):
        m = load_model().mass_matrix(CHI)
    assert not marker.exists()
    assert np.array_equal(m, m0)


def test_an_empty_cached_library_is_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv("AMV_CODEGEN_CACHE", str(tmp_path / "cache"))
    src = _kernel(tmp_path)
    lib = compiled.compile_library([src], tag="k")
    lib.write_bytes(b"")
    with pytest.warns(RuntimeWarning, match="does not match its hash record"):
        again = compiled.compile_library([src], tag="k")
    assert again == lib and lib.stat().st_size > 0
    assert _twice(again) == 2.5  # loads: no "file too short"


@pytest.mark.parametrize(("damage", "complaint"), [
    (lambda rec: rec.unlink(), "no readable hash record"),
    (lambda rec: rec.write_text(json.dumps({**json.loads(rec.read_text()), "sha256": "0" * 64})),
     "does not match its hash record"),
    (lambda rec: rec.write_text(json.dumps({**json.loads(rec.read_text()), "build_key": "f" * 64})),
     "is for another build"),
    (lambda rec: rec.write_text("{"), "is unreadable"),
], ids=["deleted", "edited-hash", "edited-build-key", "truncated"])
def test_a_damaged_hash_record_triggers_a_rebuild(tmp_path, monkeypatch, damage, complaint):
    monkeypatch.setenv("AMV_CODEGEN_CACHE", str(tmp_path / "cache"))
    src = _kernel(tmp_path)
    lib = compiled.compile_library([src], tag="k")
    before = lib.stat().st_ino
    damage(_record(lib))
    with pytest.warns(RuntimeWarning, match=complaint):
        again = compiled.compile_library([src], tag="k")
    assert again == lib and lib.stat().st_ino != before  # a new build was renamed into place
    assert json.loads(_record(lib).read_text())["sha256"] == compiled._file_sha256(lib)
    assert _no_warnings(compiled.compile_library, [src], tag="k") == lib
    assert _twice(lib) == 2.5


def _unwritable_cache_gives_a_working_model(cache: Path, monkeypatch, tmp_path):
    monkeypatch.setenv("AMV_CODEGEN_CACHE", str(cache))
    with pytest.warns(RuntimeWarning, match="is not writable; building in a temporary directory"):
        m = load_model().mass_matrix(CHI)
    np.testing.assert_allclose(m, load_model(backend="casadi").mass_matrix(CHI), rtol=1e-12, atol=1e-12)
    # one warning per cache directory: the next build goes to the same temporary directory silently
    src = _kernel(tmp_path)
    lib = _no_warnings(compiled.compile_library, [src], tag="k")
    assert tmp_path not in lib.parents and _twice(lib) == 2.5
    assert _no_warnings(compiled.compile_library, [src], tag="k") == lib


def test_a_cache_path_under_a_regular_file_builds_in_a_temporary_directory(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory\n")
    _unwritable_cache_gives_a_working_model(blocker / "cache", monkeypatch, tmp_path)
    assert blocker.read_text() == "not a directory\n"


def test_a_read_only_cache_directory_builds_in_a_temporary_directory(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    cache.mkdir()
    cache.chmod(0o500)
    if os.geteuid() == 0:
        # root writes into a 0o500 directory anyway: refuse creating anything inside it as the kernel
        # would refuse another user (EACCES), so the same fallback runs as under CI's root
        real_mkdir = Path.mkdir

        def mkdir(self, *args, **kwargs):
            if cache in self.parents:
                raise PermissionError(13, "Permission denied", str(self))
            return real_mkdir(self, *args, **kwargs)

        monkeypatch.setattr(Path, "mkdir", mkdir)
    try:
        _unwritable_cache_gives_a_working_model(cache, monkeypatch, tmp_path)
        assert not any(cache.iterdir())
    finally:
        cache.chmod(0o700)


def test_leftover_temporary_build_directories_are_ignored_and_old_ones_removed(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    src = _kernel(tmp_path)
    monkeypatch.setenv("AMV_CODEGEN_CACHE", str(cache))
    entry = compiled.compile_library([src], tag="k").parent.name
    shutil.rmtree(cache / entry)
    leftovers = []
    for age in (0, 2 * compiled.STALE_SECONDS):
        d = cache / f".build-{entry}-killed{age}"
        d.mkdir()
        (d / "k.so").write_bytes(b"half a library")
        os.utime(d, (time.time() - age, time.time() - age))
        leftovers.append(d)
    lib = _no_warnings(compiled.compile_library, [src], tag="k")
    assert lib.parent == cache / entry and _twice(lib) == 2.5
    assert leftovers[0].exists()  # may be a build in progress
    assert not leftovers[1].exists()  # older than STALE_SECONDS: a killed build


def test_a_build_killed_midway_leaves_nothing_that_a_later_run_loads(tmp_path, monkeypatch):
    """The compiler is killed after writing half a library: the next run builds afresh, without a warning."""
    cc = tmp_path / "cc-wrapper"
    cc.write_text('#!/bin/sh\nprev=""; out=""; kernel=""\n'
                  'for a in "$@"; do [ "$prev" = "-o" ] && out="$a"; case "$a" in */k.c) kernel=1;; esac; prev="$a"; done\n'
                  'if [ -n "$kernel" ] && [ -n "$HANG_MARKER" ]; then\n'
                  '  printf "half a library" > "$out"; touch "$HANG_MARKER"; sleep 60; exit 1; fi\n'
                  f'exec {compiled.find_compiler()} "$@"\n')
    cc.chmod(cc.stat().st_mode | stat.S_IEXEC)
    cache, src, started = tmp_path / "cache", _kernel(tmp_path), tmp_path / "compiling"
    code = f"from pathlib import Path; from amv_codegen.runtime.compiled import compile_library; compile_library([Path({str(src)!r})], tag='k')"
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, start_new_session=True,
                            env={**ENV, "CC": str(cc), "AMV_CODEGEN_CACHE": str(cache), "HANG_MARKER": str(started)})
    try:
        deadline = time.monotonic() + 60
        while not started.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert started.exists(), "the wrapped compiler never started"
    finally:
        with contextlib.suppress(ProcessLookupError):  # the whole session: python, the wrapper and its sleep
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert any(p.read_bytes() == b"half a library" for p in cache.rglob("*.so"))  # killed mid-write
    assert not list(cache.glob("k-*/k.so"))  # but not where a library is loaded from
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv("AMV_CODEGEN_CACHE", str(cache))
    lib = _no_warnings(compiled.compile_library, [src], tag="k")
    assert _twice(lib) == 2.5


def test_two_processes_building_one_fresh_cache_load_the_same_library(tmp_path):
    cache = tmp_path / "cache"
    start = time.time() + 2.0  # both past their imports, so both build at once
    code = ("import hashlib, json, time, numpy as np\n"
            "from amv_codegen.runtime import compiled\n"
            "from amv_codegen.runtime.model import load_model\n"
            f"time.sleep(max(0.0, {start} - time.time()))\n"
            f"M = load_model().mass_matrix(np.array({CHI.tolist()}))\n"
            "(lib,) = compiled.cache_dir().glob('pelican_2dof-*/amv_pelican_2dof_mass_matrix.so')\n"
            "print(json.dumps([M.tolist(), str(lib), hashlib.sha256(lib.read_bytes()).hexdigest()]))\n")
    env = {**ENV, "AMV_CODEGEN_CACHE": str(cache)}
    procs = [subprocess.Popen([sys.executable, "-W", "error::RuntimeWarning", "-c", code], cwd=ROOT, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err for _, err in outs]
    first, second = (json.loads(out) for out, _ in outs)
    assert first == second
    assert not list(cache.glob(".build-*"))  # the loser deleted its own build
