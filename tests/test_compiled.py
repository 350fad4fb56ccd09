"""amv_codegen.runtime.compiled: optional compiler flags are probed, and a compiler without them still builds."""

from __future__ import annotations

import ctypes
import shutil
import stat

from amv_codegen.runtime import compiled


def _fake_cc(tmp_path, refuse: str):
    """A compiler wrapper that fails like an old compiler on the flag ``refuse``."""
    real = shutil.which("gcc") or shutil.which("cc")
    script = tmp_path / "oldcc"
    script.write_text(f'#!/bin/sh\nfor a in "$@"; do [ "$a" = "{refuse}" ] && {{ echo "unknown flag $a" >&2; exit 1; }}; done\n'
                      f'exec {real} "$@"\n')
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    return script


def test_a_compiler_without_the_tuning_flags_builds_portable_code(tmp_path, monkeypatch):
    cc = _fake_cc(tmp_path, "-fno-semantic-interposition")
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv("AMV_CODEGEN_CACHE", str(tmp_path / "cache"))
    flags = compiled.host_cflags()
    assert flags == compiled.CFLAGS  # the probe failed: none of the optional flags
    src = tmp_path / "k.c"
    src.write_text("double amv_twice(double x) { return 2.0 * x; }\n")
    lib = ctypes.CDLL(str(compiled.compile_library([src], tag="probe-test")))
    lib.amv_twice.restype, lib.amv_twice.argtypes = ctypes.c_double, [ctypes.c_double]
    assert lib.amv_twice(1.25) == 2.5


def test_host_flags_and_opt_out(tmp_path, monkeypatch):
    monkeypatch.setenv("AMV_CODEGEN_CACHE", str(tmp_path / "cache"))
    tuned = compiled.host_cflags()
    assert tuned[: len(compiled.CFLAGS)] == compiled.CFLAGS
    assert set(compiled.TUNING_FLAGS) <= set(tuned)  # gcc takes them
    if compiled._cpu_fingerprint():
        assert set(compiled.NATIVE_FLAGS) <= set(tuned)
    monkeypatch.setenv("AMV_CODEGEN_NATIVE", "0")
    portable = compiled.host_cflags()
    assert not set(compiled.NATIVE_FLAGS) & set(portable) and set(compiled.TUNING_FLAGS) <= set(portable)
    # a real compile error is reported, not retried into another one
    bad = tmp_path / "bad.c"
    bad.write_text("int broken( {\n")
    try:
        compiled.compile_library([bad], tag="bad")
    except RuntimeError as exc:
        assert "compiling the generated model failed" in str(exc) and "bad.c" in str(exc)
    else:
        raise AssertionError("a syntax error compiled")
