"""The closed loop in generated C (``backend="c"``) against the Python reference (``backend="python"``).

The Python loop runs at about real time, so its runs here stay short (<= 10 s of
simulated time); the C runs are the same scenarios.  The C controller alone is
compared with the Python controller on single steps at random states, and the
generated C is compiled warning-free with ``-std=c99 -Wall -Wextra -Wpedantic
-Wshadow -Werror`` and run from a plain C program.
"""

from __future__ import annotations

import ctypes
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

try:
    import amv_codegen  # noqa: F401
except ImportError:  # the package may not be installed (no editable install)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from amv_codegen.runtime.model import load_model
from amv_codegen.contract import layouts
from cases import LIMIT_SETS, random_case
from amv_codegen.spec.config import ConfigError, ControllerOptions, Gains, Limits, Scenario
from amv_codegen.laws import HierarchicalController, Target, damped_pinv, gamma_from_chi
from amv_codegen.sim import run
from amv_codegen.runtime import loop as compiled_loop

STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wshadow", "-Werror"]
LOGGED = ("chi", "dchi", "gamma_r", "thrust", "body_moment", "joint_torque", "ee_pos", "ee_euler")
TOL = 1e-9

pytestmark = pytest.mark.tools("cc")


def _pair(model, **kw):
    return run(model=model, backend="c", **kw), run(model=model, backend="python", **kw)


def _assert_same(rc, rp, tol=TOL):
    assert rc.status == rp.status and rc.divergence == rp.divergence
    assert rc.t.shape == rp.t.shape and np.array_equal(rc.t, rp.t)
    for name in LOGGED:
        a, b = getattr(rc, name), getattr(rp, name)
        assert a.shape == b.shape, name
        err = float(np.abs(a - b).max()) if a.size else 0.0
        assert err <= tol, f"{name}: max |C - Python| = {err:.3g}"
    assert np.array_equal(rc.dls_active, rp.dls_active)
    assert np.array_equal(rc.saturated, rp.saturated)
    assert np.allclose(rc.ee_pos_err, rp.ee_pos_err, rtol=0, atol=tol)
    fc, fp = rc.final_state, rp.final_state
    assert fc.steps == fp.steps
    assert np.allclose(fc.gamma_r, fp.gamma_r, rtol=0, atol=tol) and np.allclose(fc.int_xy, fp.int_xy, rtol=0, atol=tol)
    assert abs(fc.int_z - fp.int_z) <= tol and abs(fc.int_yaw - fp.int_yaw) <= tol


# --------------------------------------------------------------------------- trajectories


@pytest.fixture(scope="module")
def paper10(model):
    return _pair(model, duration=10.0)


def test_paper_scenario_first_10_s_matches_python(paper10):
    rc, rp = paper10
    assert rc.status == "ok" and rc.t.size == 10001
    _assert_same(rc, rp)
    for t_s in (0.5, 2.5, 5.0, 7.5, 10.0):  # the full state at a few instants
        k = rc.at(t_s)
        assert np.allclose(np.concatenate((rc.chi[k], rc.dchi[k])), np.concatenate((rp.chi[k], rp.dchi[k])), rtol=0, atol=TOL)
    # and the paper's figures: 0.40 m at 5 s, 0.048 m at 10 s
    assert rc.ee_pos_err_norm[rc.at(5.0)] == pytest.approx(0.40, rel=0.08)
    assert rc.ee_pos_err_norm[rc.at(10.0)] == pytest.approx(0.048, rel=0.08)


def test_c_backend_is_the_default(model, paper10):
    r = run(model=model, duration=1.0)
    rc, _ = paper10
    assert np.array_equal(r.chi, rc.chi[: r.t.size]) and np.array_equal(r.thrust, rc.thrust[: r.t.size])


def test_second_target_with_gravity_compensation(model):
    target = (0.07587, 0.3, 2.13, 0.0, 0.0, 0.1)  # back, left, up, and an EE roll
    rc, rp = _pair(model, duration=5.0, target=target, options=ControllerOptions(gravity_compensation=True))
    assert rc.status == "ok" and np.allclose(rc.target, target)
    _assert_same(rc, rp)


def test_limits_on_saturation_flags_agree(model):
    lim = Limits(thrust=(15.0, 30.0), body_moment=0.05, tilt=0.004, joint_torque=0.3, joint_position=(-0.05, 0.05))
    rc, rp = _pair(model, duration=3.0, target=(0.77587, 0.5, 1.3816, 0.0, 0.0, 0.1), limits=lim)
    assert rc.status == "ok"
    assert rc.saturated.sum() > 1000
    _assert_same(rc, rp)


@pytest.mark.parametrize("kw", [
    {"integrator": "euler"},
    {"integrator": "semi_implicit_euler"},
    {"scenario": Scenario(duration=1.0, dt=0.0005, control_every=2)},
])
def test_integrators_and_control_every(model, kw):
    kw = dict(kw)
    if "scenario" not in kw:
        kw["duration"] = 1.0
    rc, rp = _pair(model, **kw)
    assert rc.status == "ok"
    _assert_same(rc, rp)


@pytest.mark.parametrize("dt, duration", [(0.005, 1.0), (0.002, 2.0)])
def test_divergence_detected_the_same_way(model, dt, duration):
    rc, rp = _pair(model, duration=duration, dt=dt)
    assert rc.status == rp.status == "diverged"
    assert rc.divergence == rp.divergence and rc.divergence.startswith("t = ")
    assert rc.t.size == rp.t.size < duration / dt
    _assert_same(rc, rp, tol=1e-6)  # the growing mode amplifies rounding near the end
    assert np.all(np.isfinite(rc.chi))


def test_tilt_divergence(model):
    # an initial roll rate that the roll loop cannot catch within 90 deg
    scn = Scenario(duration=2.0, dchi0=(0.0, 0.0, 0.0, 0.0, 0.0, 80.0, 0.0, 0.0))
    rc, rp = _pair(model, scenario=scn)
    assert rc.status == rp.status == "diverged"
    assert rc.divergence == rp.divergence and "tilt" in rc.divergence


def test_progress_and_bad_backend(model):
    seen = []
    r = run(model=model, duration=0.5, progress=seen.append)
    assert r.status == "ok" and seen[0] == 0.0 and seen[-1] == 1.0
    assert all(b >= a for a, b in zip(seen, seen[1:])) and 50 < len(seen) < 400
    r1 = run(model=model, duration=0.5)
    assert np.array_equal(r.chi, r1.chi)  # chunked calls continue exactly
    with pytest.raises(ConfigError, match="backend"):
        run(model=model, duration=0.1, backend="fortran")


def test_payload_model(model):
    m2 = model.with_payload(0.05, (0.02, 0.0, 0.0))
    rc, rp = _pair(m2, duration=1.0)
    _assert_same(rc, rp)
    r0 = run(model=model, duration=1.0)
    assert np.abs(rc.chi - r0.chi).max() > 1e-6  # the payload changes the run


# --------------------------------------------------------------------------- single steps


def _close(a, b, tol=1e-12):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return bool(np.all(np.abs(a - b) <= tol * np.maximum(1.0, np.abs(b))))


@pytest.mark.parametrize("limits", sorted(LIMIT_SETS))
@pytest.mark.parametrize("gc", [False, True])
def test_single_steps_match_python_at_random_states(model, limits, gc):
    rng = np.random.default_rng(1234 + 7 * gc + len(limits))
    lim = LIMIT_SETS[limits]
    opts = ControllerOptions(gravity_compensation=gc)
    py = HierarchicalController(model, Gains(), dt=1e-3, limits=lim, options=opts)
    cc = compiled_loop.CompiledController(model, Gains(), dt=1e-3, limits=lim, options=opts)
    n_dls = n_sat = 0
    for i in range(40):
        chi, dchi, gamma_r, target = random_case(rng, model.n_joints, near_singular=(i % 5 == 4))
        ints = rng.uniform(-0.5, 0.5, 4)
        for ctrl in (py, cc):
            st = ctrl.reset(chi)
            st.gamma_r = gamma_r.copy()
            st.int_xy = ints[:2].copy()
            st.int_z, st.int_yaw = float(ints[2]), float(ints[3])
        for _ in range(2):  # two consecutive periods: the state carries over
            op = py.step(chi, dchi, target=target)
            oc = cc.step(chi, dchi, target=target)
            for name in ("commands", "gamma_r", "demand", "base_accel", "ddchi"):
                assert _close(getattr(oc, name), getattr(op, name)), (i, name, getattr(oc, name), getattr(op, name))
            assert oc.dls_active == op.dls_active
            assert _close(oc.sigma_min, op.sigma_min, 1e-9)
            assert oc.saturated == op.saturated and sorted(oc.saturation) == sorted(op.saturation)
            sp, sc = py.state, cc.state
            assert _close(sc.gamma_r, sp.gamma_r) and _close(sc.int_xy, sp.int_xy)
            assert _close(sc.int_z, sp.int_z) and _close(sc.int_yaw, sp.int_yaw) and sc.steps == sp.steps
            n_dls += op.dls_active
            n_sat += op.saturated
            chi = chi + 1e-3 * dchi
    assert n_dls > 0  # the near-singular cases exercise damped least squares
    if limits != "none":
        assert n_sat > 0


def test_damped_pinv_matches_python(model):
    loop = compiled_loop.load_loop(model)
    fn = getattr(loop._lib, "amv_pelican_2dof_damped_pinv")
    fn.restype = ctypes.c_int
    dp = ctypes.c_void_p
    fn.argtypes = [dp, ctypes.c_double, ctypes.c_double, dp, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_double)]
    rng = np.random.default_rng(5)
    flags = set()
    for i in range(60):
        U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        s = np.sort(rng.uniform(0.05, 3.0, 6))[::-1]
        if i % 3 == 1:
            s[-1] = rng.uniform(0.0, 2e-3)  # around the threshold
        if i % 3 == 2:
            s[-2:] = [1e-5, 0.0]  # rank deficient
        J = (U * s) @ V.T
        Jf = np.asfortranarray(J)
        out = np.zeros((6, 6), order="F")
        act, smin = ctypes.c_int(0), ctypes.c_double(0.0)
        assert fn(Jf.ctypes.data, 1e-3, 1e-2, out.ctypes.data, ctypes.byref(act), ctypes.byref(smin)) == 0
        ref, ref_act, ref_smin = damped_pinv(J, threshold=1e-3, damping=1e-2)
        assert bool(act.value) == ref_act
        flags.add(ref_act)
        scale = max(1.0, float(np.abs(ref).max()))
        assert np.abs(out - ref).max() <= 1e-9 * scale, (i, np.abs(out - ref).max())
        assert smin.value == pytest.approx(ref_smin, rel=1e-8, abs=1e-14)
    assert flags == {True, False}


# --------------------------------------------------------------------------- the generated C itself


def test_packed_layouts_match_the_header(model):
    text = (model.directory / "amv_pelican_2dof_controller.h").read_text()
    text += (model.directory / "amv_pelican_2dof_rollout.h").read_text()
    macros = dict(re.findall(r"#define (AMV_PELICAN_2DOF_\w+) (\d+)\b", text))
    lays = {
        "PARAMS": layouts.params_layout(2), "CTRL_STATE": layouts.ctrl_state_layout(2),
        "TARGET": layouts.target_layout(), "COMMAND": layouts.output_layout(2), "SIM": layouts.sim_state_layout(2),
        "ROLLOUT_CONFIG": layouts.rollout_config_layout(),
    }
    for tag, lay in lays.items():
        assert int(macros[f"AMV_PELICAN_2DOF_{tag}_SIZE"]) == lay.size
        for name, off in lay.offsets.items():
            assert int(macros[f"AMV_PELICAN_2DOF_{tag}_{name.upper()}"]) == off, (tag, name)
    for name, code, _ in layouts.STOP_REASONS:
        assert int(macros[f"AMV_PELICAN_2DOF_STOP_{name.upper()}"]) == code
    for name, bit in layouts.saturation_bits(2):
        key = "AMV_PELICAN_2DOF_SAT_" + name.replace("*", "_REF").replace("tau_", "TAU_").upper()
        assert re.search(rf"#define {key} \(1UL << {bit}\)", text)


def test_params_default_is_the_papers(model):
    loop = compiled_loop.load_loop(model)
    buf = ctypes.create_string_buffer(8 * 4096)
    size = loop.params_layout.size
    out = np.zeros(size)
    getattr(loop._lib, "amv_pelican_2dof_params_default")(buf)
    pack = getattr(loop._lib, "amv_pelican_2dof_params_pack")
    pack.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    pack(buf, out.ctypes.data)
    ref = compiled_loop.pack_params(model, Gains(), dt=1e-3)
    assert np.array_equal(out, ref)


MAIN_C = r"""
#include <stdio.h>
#include "amv_pelican_2dof_rollout.h"

#define ROWS 1001

int main(void)
{
    static double t[ROWS], chi[ROWS * AMV_PELICAN_2DOF_NQ], thrust[ROWS];
    static int dls[ROWS];
    static unsigned long sat[ROWS];
    amv_pelican_2dof_params p;
    amv_pelican_2dof_rollout_config cfg;
    amv_pelican_2dof_target tgt = {{0.77587, 0.5, 1.3816, 0.0, 0.0, 0.0}, {0.0, 0.0, 0.0, 0.0, 0.0, 0.0}, 0};
    amv_pelican_2dof_sim s;
    amv_pelican_2dof_log lg = {0};
    const double chi0[AMV_PELICAN_2DOF_NQ] = {0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0};
    const double dchi0[AMV_PELICAN_2DOF_NQ] = {0.0};
    int i, rc;
    amv_pelican_2dof_params_default(&p);
    cfg.dt = 0.001;
    cfg.control_every = 1;
    cfg.integrator = AMV_PELICAN_2DOF_RK4;
    cfg.n_periods = ROWS;
    cfg.max_abs_coordinate = 1e3;
    cfg.max_abs_rate = 1e3;
    cfg.plant = AMV_PELICAN_2DOF_PLANT_IDEAL;
    cfg.coordinates = AMV_PELICAN_2DOF_COORDINATES_ZYX;
    lg.t = t;
    lg.chi = chi;
    lg.thrust = thrust;
    lg.dls_active = dls;
    lg.saturation = sat;
    lg.capacity = ROWS;
    amv_pelican_2dof_sim_reset(&p, &s, chi0, dchi0);
    rc = amv_pelican_2dof_rollout(&p, &cfg, &tgt, 0, 0, &s, 400, &lg, 0); /* two calls: the run continues */
    if (rc != AMV_PELICAN_2DOF_STOP_PAUSED) return 10 + rc;
    rc = amv_pelican_2dof_rollout(&p, &cfg, &tgt, 0, 0, &s, ROWS, &lg, 0);
    if (rc != AMV_PELICAN_2DOF_STOP_DONE || s.k != ROWS) return 20 + rc;
    for (i = 0; i < AMV_PELICAN_2DOF_NQ; ++i) printf("%.17g\n", chi[(ROWS - 1) * AMV_PELICAN_2DOF_NQ + i]);
    printf("%.17g\n", thrust[ROWS - 1]);
    return 0;
}
"""


def test_generated_c_builds_warning_free_and_runs(model, tmp_path):
    cc = shutil.which("gcc") or shutil.which("cc")
    d = model.directory
    objs = []
    for name in ("controller", "rollout"):
        src = d / f"amv_pelican_2dof_{name}.c"
        obj = tmp_path / f"{name}.o"
        subprocess.run([cc, *STRICT, "-O2", "-c", str(src), "-o", str(obj)], check=True, capture_output=True, text=True)
        objs.append(obj)
    from amv_codegen.runtime.loop import loop_sources

    kernels = [p for p in loop_sources(model) if p.stem not in ("amv_pelican_2dof_controller", "amv_pelican_2dof_rollout")]
    assert {f"amv_pelican_2dof_{k}" for k in layouts.KERNELS} <= {p.stem for p in kernels}
    for src in kernels:  # CasADi's own code: its unused iw/w parameters are its business
        obj = tmp_path / f"{src.stem}.o"
        subprocess.run([cc, *STRICT, "-Wno-unused-parameter", "-O2", "-c", str(src), "-o", str(obj)],
                       check=True, capture_output=True, text=True)
        objs.append(obj)
    main = tmp_path / "main.c"
    main.write_text(MAIN_C)
    exe = tmp_path / "closed_loop"
    subprocess.run([cc, *STRICT, "-O2", f"-I{d}", str(main), *map(str, objs), "-lm", "-o", str(exe)],
                   check=True, capture_output=True, text=True)
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.split()
    got = np.array([float(v) for v in out])
    r = run(model=model, duration=1.0)
    assert np.allclose(got[:-1], r.chi[-1], rtol=0, atol=1e-12) and got[-1] == pytest.approx(r.thrust[-1], abs=1e-12)


STAGE_SC_C = r"""
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include "amv_pelican_2dof_rollout.c" /* for the static stage_sc */

int main(void)
{
    double x0[AMV_PELICAN_2DOF_NQ], x[AMV_PELICAN_2DOF_NQ], sc0[AMV_PELICAN_2DOF_NSC], sc[AMV_PELICAN_2DOF_NSC];
    double worst = 0.0;
    long trial;
    int i;
    srand(7);
    for (trial = 0; trial < 200000; ++trial) {
        for (i = 0; i < AMV_PELICAN_2DOF_NQ; ++i) {
            double u = rand() / (double)RAND_MAX, e = rand() / (double)RAND_MAX;
            x0[i] = 20.0 * (u - 0.5);
            /* steps from 1e-12 to 0.05: both sides of the 2^-5 switch to libm */
            x[i] = x0[i] + ((trial & 1) ? 1.0 : -1.0) * pow(10.0, -12.0 + 10.7 * e);
        }
        amv_pelican_2dof_angles_sc(x0, sc0);
        amv_pelican_2dof_stage_sc(x0, sc0, x, sc);
        {
            double ref[AMV_PELICAN_2DOF_NSC];
            amv_pelican_2dof_angles_sc(x, ref);
            for (i = 0; i < AMV_PELICAN_2DOF_NSC; ++i) {
                double err = fabs(sc[i] - ref[i]);
                if (err > worst) worst = err;
            }
        }
    }
    printf("%.3e\n", worst);
    return 0;
}
"""


def test_stage_angle_addition_is_within_a_few_ulp(model, tmp_path):
    """The RK4 stages' sin/cos by angle addition (rollout.c) agree with libm to a few units in the last place."""
    cc = shutil.which("gcc") or shutil.which("cc")
    d = model.directory
    src = tmp_path / "stage_sc.c"
    src.write_text(STAGE_SC_C)
    exe = tmp_path / "stage_sc"
    from amv_codegen.runtime.loop import loop_sources

    srcs = [str(p) for p in loop_sources(model) if p.stem != "amv_pelican_2dof_rollout"]  # it includes rollout.c
    subprocess.run([cc, "-std=c99", "-O2", f"-I{d}", str(src), *srcs, "-lm", "-o", str(exe)], check=True,
                   capture_output=True, text=True)
    worst = float(subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout)
    assert worst <= 4.5e-16  # |sin|, |cos| <= 1: 2 ulp of 1 is 4.4e-16


# --------------------------------------------------------------------------- other models

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def derived(tmp_path_factory):
    """arm0 (J_gamma 6 x 4), arm3_prismatic (6 x 7, a prismatic joint) and a parametric-inertia benchmark."""
    out = tmp_path_factory.mktemp("derived")
    jobs = [(ROOT / "tests" / "models" / "arm0.toml", []), (ROOT / "tests" / "models" / "arm3_prismatic.toml", []),
            (ROOT / "src" / "amv_codegen" / "models" / "pelican_2dof.toml", ["--parametric-inertia"])]
    for src, extra in jobs:
        sub = out / (src.stem + ("_param" if extra else ""))
        res = subprocess.run([sys.executable, "-m", "derive", str(src), "--out", str(sub), "--quiet", *extra],
                             cwd=ROOT, capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
    return out


@pytest.mark.parametrize("name", ["arm0", "arm3_prismatic"])
def test_other_arms_build_and_match_python(derived, name, tmp_path):
    m = load_model(derived / name)
    n = m.n_joints
    cc = shutil.which("gcc") or shutil.which("cc")
    for part in ("controller", "rollout"):  # the non-square J_gamma branches compile warning-free too
        subprocess.run([cc, *STRICT, "-O2", "-c", str(m.directory / f"amv_{name}_{part}.c"), "-o", str(tmp_path / f"{part}.o")],
                       check=True, capture_output=True, text=True)
    rng = np.random.default_rng(3)
    lim = Limits(thrust=(0.0, 14.0), tilt=0.05, joint_torque=0.05)
    for limits, gc in ((Limits(), False), (Limits(), True), (lim, True)):
        opts = ControllerOptions(gravity_compensation=gc)
        py = HierarchicalController(m, dt=1e-3, limits=limits, options=opts)
        cc_ = compiled_loop.CompiledController(m, dt=1e-3, limits=limits, options=opts)
        for _ in range(30):
            chi = np.concatenate((rng.uniform(-1, 1, 3), rng.uniform(-0.5, 0.5, 3), rng.uniform(-1.5, 1.5, n)))
            dchi = rng.uniform(-1, 1, 6 + n)
            gamma_r = gamma_from_chi(chi) + rng.uniform(-0.3, 0.3, 4 + n)
            target = Target(rng.uniform(-1, 1, 3), rng.uniform(-0.5, 0.5, 3))
            for ctrl in (py, cc_):
                ctrl.reset(chi).gamma_r = gamma_r.copy()
            op, oc = py.step(chi, dchi, target=target), cc_.step(chi, dchi, target=target)
            for field in ("commands", "ddchi", "base_accel"):
                assert _close(getattr(oc, field), getattr(op, field), 1e-12), field
            # J_gamma is not square: the pseudo-inverse always comes from the SVD (rounding ~ eps cond(J))
            assert _close(cc_.state.gamma_r, py.state.gamma_r, 1e-10)
            assert oc.dls_active == op.dls_active and sorted(oc.saturation) == sorted(op.saturation)
    # the paper's gains do not stabilise these vehicles: compare the first periods, before the growth
    p, _ = m.ee_pose(np.concatenate(([0.0, 0.0, 2.0, 0.0, 0.0, 0.0], np.zeros(n))))
    scn = Scenario(duration=0.02, q0=(0.1,) * n if n else None, ee_position_desired=tuple(p + [0.1, -0.1, 0.05]))
    for limits in (Limits(), lim):
        rc, rp = run(scn, model=m, limits=limits), run(scn, model=m, limits=limits, backend="python")
        _assert_same(rc, rp)


def test_parametric_inertia_model(derived, model):
    m = load_model(derived / "pelican_2dof_param" / "pelican_2dof")
    assert m.inertial is not None
    rc, rp = _pair(m, duration=1.0)
    _assert_same(rc, rp)
    assert np.allclose(rc.chi, run(model=model, duration=1.0).chi, rtol=0, atol=1e-12)  # the same vehicle as baked
    m2 = m.with_inertial(m.inertial * 1.1)
    rc2, rp2 = _pair(m2, duration=1.0)
    _assert_same(rc2, rp2)
    assert np.abs(rc2.chi - rc.chi).max() > 1e-4


_TRAJECTORY_SCRIPT = """
import sys, numpy as np
from amv_codegen import sim
r = sim.run(duration=5.0)
np.save(sys.argv[1], np.hstack([r.chi, r.dchi, r.gamma_r, r.thrust[:, None], r.body_moment]))
"""


def test_host_tuned_build_gives_the_same_numbers(tmp_path):
    """-march=native with -ffp-contract=off changes the instructions, not one rounding."""
    out = {}
    for native in ("1", "0"):
        path = tmp_path / f"native{native}.npy"
        env = {**os.environ, "AMV_CODEGEN_NATIVE": native}
        subprocess.run([sys.executable, "-c", _TRAJECTORY_SCRIPT, str(path)], check=True, env=env)
        out[native] = np.load(path)
    assert out["1"].shape == out["0"].shape and out["1"].shape[0] == 5001
    assert np.array_equal(out["1"], out["0"])
