"""Fixed-step integrators: convergence order on a known ODE, ZOH use on the model."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

try:
    import amv_codegen  # noqa: F401
except ImportError:  # the package may not be installed (no editable install)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from amv_codegen.spec.integrators import INTEGRATORS, euler_step, get_integrator, integrate, rk4_step

# Damped oscillators, two uncoupled coordinates: x'' = -w^2 x - 2 z w x'
W = np.array([1.0, 2.0])
Z = np.array([0.1, 0.05])
X0 = np.array([1.0, -0.5])
V0 = np.array([0.0, 0.3])
T_END = 3.0


def accel(x, v):
    return -(W**2) * x - 2.0 * Z * W * v


def exact(t):
    wd = W * np.sqrt(1.0 - Z**2)
    s = Z * W
    A = X0
    B = (V0 + s * X0) / wd
    e = np.exp(-s * t)
    x = e * (A * np.cos(wd * t) + B * np.sin(wd * t))
    v = -s * x + e * (-A * wd * np.sin(wd * t) + B * wd * np.cos(wd * t))
    return x, v


def global_error(method, h):
    steps = int(round(T_END / h))
    x, v = integrate(accel, (X0, V0), h=h, steps=steps, method=method)
    xe, ve = exact(T_END)
    return math.hypot(np.linalg.norm(x - xe), np.linalg.norm(v - ve))


@pytest.mark.parametrize(
    "method, ratio_lo, ratio_hi",
    [("rk4", 14.0, 18.0), ("euler", 1.8, 2.2), ("semi_implicit_euler", 1.8, 2.2)],
)
def test_global_error_ratio_when_dt_halves(method, ratio_lo, ratio_hi):
    e1 = global_error(method, 0.01)
    e2 = global_error(method, 0.005)
    e3 = global_error(method, 0.0025)
    assert ratio_lo < e1 / e2 < ratio_hi
    assert ratio_lo < e2 / e3 < ratio_hi


def test_rk4_is_accurate():
    assert global_error("rk4", 0.001) < 1e-11


def test_a0_reuses_first_stage():
    calls = []

    def counting(x, v):
        calls.append(1)
        return accel(x, v)

    a0 = accel(X0, V0)
    for name, fn in ((i.name, i.step) for i in INTEGRATORS.values()):
        calls.clear()
        ref = fn(counting, (X0, V0), h=0.01)
        n_ref = len(calls)
        calls.clear()
        got = fn(counting, (X0, V0), h=0.01, a0=a0)
        assert len(calls) == n_ref - 1, name
        assert np.array_equal(ref[0], got[0]) and np.array_equal(ref[1], got[1])


def test_step_formulas():
    h = 0.1
    x1, v1 = euler_step(accel, (X0, V0), h=h)
    assert np.allclose(x1, X0 + h * V0) and np.allclose(v1, V0 + h * accel(X0, V0))
    x2, v2 = get_integrator("semi_implicit_euler").step(accel, (X0, V0), h=h)
    assert np.allclose(v2, V0 + h * accel(X0, V0)) and np.allclose(x2, X0 + h * v2)
    # RK4 is exact to 4th order for x'' = c (constant): x = x0 + v0 h + c h^2 / 2
    c = np.array([0.3, -9.81])
    x3, v3 = rk4_step(lambda x, v: c, (X0, V0), h=h)
    assert np.allclose(x3, X0 + V0 * h + 0.5 * c * h * h) and np.allclose(v3, V0 + c * h)


def test_inputs_are_not_modified():
    x, v = X0.copy(), V0.copy()
    for fn in (i.step for i in INTEGRATORS.values()):
        fn(accel, (x, v), h=0.01)
    assert np.array_equal(x, X0) and np.array_equal(v, V0)


def test_unknown_integrator_lists_choices():
    with pytest.raises(ValueError, match="rk4, euler, semi_implicit_euler"):
        get_integrator("rk45")


def test_zero_order_hold_on_model_matches_order():
    # The model under held commands (hover thrust plus a small moment): RK4 at h and h/2 agree to ~h^4.
    from amv_codegen.runtime.model import load_model

    model = load_model()
    chi0 = np.zeros(model.nq)
    chi0[2] = 2.0
    dchi0 = np.zeros(model.nq)
    dchi0[3] = 0.2
    c = np.zeros(4 + model.n_joints)
    c[0] = model.total_mass * model.gravity_accel
    c[1:4] = [0.01, -0.02, 0.005]
    c[4:] = 0.01

    def acc(x, v):
        return model.forward_dynamics(x, v, model.input_matrix(x) @ c)

    ref = integrate(acc, (chi0, dchi0), h=0.0025, steps=400, method="rk4")
    errs = []
    for h, steps in ((0.02, 50), (0.01, 100)):
        x, v = integrate(acc, (chi0, dchi0), h=h, steps=steps, method="rk4")
        errs.append(np.linalg.norm(np.concatenate((x - ref[0], v - ref[1]))))
    assert errs[1] < errs[0] / 8.0  # at least 3rd order observed (4th in theory)
