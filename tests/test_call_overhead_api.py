"""The direct-call path of the runtime model (``csrc/fastcall.c``): same numbers, same errors.

Correctness only; the per-call time is measured by ``python -m bench`` (bench/call_overhead.py).
"""

from __future__ import annotations

import ctypes
import subprocess
import sys

import numpy as np
import pytest

from amv_codegen.runtime.model import load_model
from amv_codegen.runtime.compiled import CFunction, FastCFunction, compile_library, fastcall_module

pytestmark = pytest.mark.tools("cc")


@pytest.fixture(scope="module")
def ext():
    mod = fastcall_module()
    assert mod is not None, "the fast call extension did not build (Python.h missing? install python3-dev)"
    return mod


def _state(model, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=model.nq), rng.normal(size=model.nq), rng.normal(size=model.nq)


def _ctypes_twin(model, name):
    """The plain ctypes binding of the same generated function, for comparison."""
    e = next(f for f in model.manifest["functions"] if f["name"] == name)
    lib = ctypes.CDLL(str(compile_library([model.directory / f"{e['symbol']}.c"], tag=model.name)))
    return CFunction(lib, e["symbol"], [int(i["shape"][0]) for i in e["inputs"]], [tuple(o["shape"]) for o in e["outputs"]])


def test_model_binds_the_fast_path(model, ext):
    chi, dchi, u = _state(model)
    model.forward_dynamics(chi, dchi, u)
    assert isinstance(model._f["forward_dynamics"], FastCFunction)


@pytest.mark.parametrize("name", ["forward_dynamics", "inverse_dynamics", "mass_matrix", "bias", "input_matrix",
                                  "jacobians", "ee_pose", "fd_derivatives", "energy", "generalized_force"])
def test_fast_equals_ctypes_bit_for_bit(model, ext, name):
    e = next(f for f in model.manifest["functions"] if f["name"] == name)
    rng = np.random.default_rng(1)
    inputs = [rng.normal(size=int(i["shape"][0])) for i in e["inputs"]]
    fast = model._f[name]
    if hasattr(fast, "bind"):  # not called yet: still the lazy placeholder
        fast = fast.bind()
    assert isinstance(fast, FastCFunction)
    ref = _ctypes_twin(model, name)(*inputs)
    got = fast(*inputs)
    assert len(got) == len(ref)
    for a, b in zip(got, ref):
        assert a.shape == b.shape
        assert np.array_equal(a, b)


def test_input_kinds_give_identical_results(model, ext):
    chi, dchi, u = _state(model, 2)
    ref = model.forward_dynamics(chi, dchi, u)
    wide = np.zeros((model.nq, 3))
    wide[:, 1] = chi
    variants = [
        (list(chi), dchi, u),
        (chi.reshape(-1, 1), dchi.reshape(1, -1), u),
        (wide[:, 1], dchi, u),  # strided view: converted
        (np.asfortranarray(chi.reshape(-1, 1)), dchi, u),
    ]
    for args in variants:
        assert np.array_equal(model.forward_dynamics(*args), ref)
    ints = np.arange(model.nq)
    assert np.array_equal(model.forward_dynamics(ints, dchi, u), model.forward_dynamics(ints.astype(float), dchi, u))


@pytest.mark.parametrize("bad", [np.zeros(7), np.zeros((8, 2)), np.zeros((2, 4)), np.float64(1.0), np.zeros(9)])
def test_wrong_shapes_raise_value_error(model, ext, bad):
    chi, dchi, u = _state(model)
    with pytest.raises(ValueError, match="shape"):
        model.forward_dynamics(bad, dchi, u)
    with pytest.raises(ValueError, match="shape"):
        model.forward_dynamics(chi, dchi, bad)
    with pytest.raises(ValueError, match="shape"):
        model.mass_matrix(bad)
    with pytest.raises(ValueError, match="shape"):
        model.bias(chi, bad)


def test_outputs_are_fresh_arrays(model, ext):
    chi, dchi, u = _state(model, 3)
    a = model.forward_dynamics(chi, dchi, u)
    b = model.forward_dynamics(chi + 1.0, dchi, u)
    assert a is not b and not np.shares_memory(a, b)
    assert not np.array_equal(a, b)
    A = model.mass_matrix(chi)
    assert A.shape == (model.nq, model.nq) and np.allclose(A, A.T, rtol=0, atol=1e-12)


def test_payload_models_share_the_kernel(model, ext):
    chi, dchi, u = _state(model, 4)
    heavy = model.with_payload(0.3, [0.01, 0.0, 0.02])
    a0, a1 = model.forward_dynamics(chi, dchi, u), heavy.forward_dynamics(chi, dchi, u)
    assert not np.allclose(a0, a1)
    ref = load_model(backend="casadi").with_payload(0.3, [0.01, 0.0, 0.02]).forward_dynamics(chi, dchi, u)
    assert np.allclose(a1, ref, rtol=1e-12, atol=1e-9)
    # the round trip through the inverse dynamics
    assert np.allclose(heavy.inverse_dynamics(chi, dchi, a1), u, rtol=1e-9, atol=1e-8)


def test_run_fills_preallocated_outputs_and_reports_bad_arguments(model, ext):
    chi, dchi, u = _state(model, 5)
    fast = model._f["forward_dynamics"]
    out = np.empty(model.nq)
    assert fast.run(chi, dchi, u, model.payload, out) == 0
    assert np.array_equal(out, model.forward_dynamics(chi, dchi, u))
    assert fast.run(chi, dchi[:7], u, model.payload, out) == 2
    assert fast.run(chi, dchi, u, model.payload, np.empty(7)) == 5
    assert fast.run(chi, dchi, u, model.payload, np.empty(model.nq, dtype=np.float32)) == 5
    with pytest.raises(TypeError):
        fast.run(chi, dchi, u, out)
    with pytest.raises(TypeError):
        fast(chi, dchi)


def test_disabled_extension_falls_back_to_ctypes(model, monkeypatch):
    import amv_codegen.runtime.compiled as compiled

    monkeypatch.setattr(compiled, "_FASTCALL", [None])
    m = load_model()
    chi, dchi, u = _state(m, 6)
    a = m.forward_dynamics(chi, dchi, u)
    assert isinstance(m._f["forward_dynamics"], CFunction)
    assert np.array_equal(a, model.forward_dynamics(chi, dchi, u))
    with pytest.raises(ValueError, match="shape"):
        m.forward_dynamics(chi[:3], dchi, u)


def test_private_construction_of_the_extension_type_cannot_crash(ext):
    """``Kernel.__new__(Kernel)()`` and a failed re-``__init__`` raise; they never call through a NULL function."""
    code = (
        "from amv_codegen.runtime.compiled import fastcall_module\n"
        "K = fastcall_module().Kernel\n"
        "k = K.__new__(K)\n"
        "for call in (lambda: k(), lambda: k.run()):\n"
        "    try:\n"
        "        call()\n"
        "    except RuntimeError as e:\n"
        "        print('refused:', e)\n"
        "for bad in ((0, [], [], 0, 0, 0, 0), (1, [-1], [], 0, 0, 0, 0), (1, [], [[-2]], 0, 0, 0, 0), (1, [], [], -1, 0, 0, 0)):\n"
        "    try:\n"
        "        K(*bad)\n"
        "    except ValueError as e:\n"
        "        print('rejected:', e)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("refused: Kernel is not initialised") == 2
    assert proc.stdout.count("rejected:") == 4


def test_a_failed_reinit_leaves_the_kernel_refusing_calls(ext):
    kernel = ext.Kernel.__new__(ext.Kernel)
    with pytest.raises(ValueError):
        kernel.__init__(0, [], [], 0, 0, 0, 0)
    with pytest.raises(RuntimeError, match="not initialised"):
        kernel()
