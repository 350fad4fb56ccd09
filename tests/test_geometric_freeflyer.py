"""``[controller] attitude = "geometric"`` on the free-flyer plant (issue 25): the recovery from an initial pitch of
90 deg and roll of 150 deg through ``sim.run``, and the ZYX view the controller measures at the gimbal lock.

The start is ``R0 = Rz(0) Ry(90 deg) Rx(150 deg)`` (ZYX angles yaw 0, pitch 90 deg, roll 150 deg; as a product,
``Ry(90 deg) Rx(150 deg)``): the thrust axis ``R0 e3 = [-0.866, -0.5, 0]`` is horizontal, as at any pitch of 90 deg.
The ZYX plant refuses it (``tests/test_freeflyer_scenario.py``: ``test_zyx_plant_refuses_pitch_90_deg_saying_to_use_
the_freeflyer`` and ``test_cli_refuses_pitch_90_deg_in_one_line_exit_2``); the paper's law refuses it at t = 0.
"""

from __future__ import annotations

import ctypes
import math

import numpy as np
import pytest

from amv_codegen import sim
from amv_codegen.laws import rotations as rot
from amv_codegen.runtime.compiled import compile_library
from amv_codegen.runtime.loop import loop_sources
from amv_codegen.spec.config import ConfigError, ControllerOptions, Gains
from amv_codegen.spec.scenario import Scenario

pytestmark = pytest.mark.tools("cc")

GEOMETRIC = ControllerOptions(attitude="geometric")
#: Rz(0) Ry(90 deg) Rx(150 deg)
R0 = rot.euler_zyx_to_matrix([0.0, math.pi / 2, math.radians(150.0)])
START = Scenario(base_quaternion0=tuple(rot.matrix_to_quaternion(R0)))


def _tilt_deg(q_log):
    """The angle between the thrust axis b3 and the world's z axis, per row of a free-flyer ``q`` log (deg)."""
    x, y = q_log[:, 3], q_log[:, 4]
    return np.degrees(np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0)))  # R[2, 2] of the quaternion


def _time_below(t, e, bound):
    """The first time from which ``e`` stays below ``bound`` to the end (None if it ends above)."""
    above = np.nonzero(e >= bound)[0]
    if above.size == 0:
        return float(t[0])
    return None if above[-1] + 1 == len(t) else float(t[above[-1] + 1])


# --------------------------------------------------------------------------- the ZYX view at the gimbal lock


def test_the_zyx_view_rebuilds_the_attitude_at_the_gimbal_lock():
    # atan2 of the rounding-level entries at pitch 90 deg gives yaw and roll that do not rebuild R (the bug the
    # view's guard fixes: 0.068 on the quaternion of R0)
    R = rot.quaternion_to_matrix(START.base_quaternion0)
    assert np.abs(rot.euler_zyx_to_matrix(rot.matrix_to_euler_zyx(R)) - R).max() > 1e-2
    q, v = np.concatenate(([0.0, 0.0, 2.0], START.base_quaternion0, [0.0, 0.0])), np.zeros(8)
    chi, _ = rot.zyx_from_freeflyer(q, v)
    np.testing.assert_allclose(chi[3:6], [0.0, math.pi / 2, math.radians(150.0)], rtol=0, atol=1e-15)  # yaw 0 without near
    rng = np.random.default_rng(251)
    n_held = 0
    for _ in range(50):
        yaw, roll, near_yaw = rng.uniform(-math.pi, math.pi, 3)
        pitch = rng.choice([1.0, -1.0]) * (math.pi / 2 - rng.choice([0.0, 1e-13, 1e-8, 1e-7]))  # inside the guard
        q[3:7] = rot.matrix_to_quaternion(rot.euler_zyx_to_matrix([yaw, pitch, roll]))
        Rq = rot.quaternion_to_matrix(q[3:7])
        near = np.zeros(8)
        near[3], near[5] = near_yaw + 2 * math.pi, rng.uniform(-3, 3)  # a view that has turned once
        chi, dchi = rot.zyx_from_freeflyer(q, v, near=near)
        if math.hypot(Rq[0, 0], Rq[1, 0]) < rot.GIMBAL_HOLD_YAW:
            n_held += 1
            assert chi[3] == near[3]  # the yaw held
        assert abs(chi[3] - near[3]) <= math.pi and abs(chi[5] - near[5]) <= math.pi  # continued across turns
        assert np.abs(rot.euler_zyx_to_matrix(chi[3:6]) - Rq).max() < 1e-12, pitch  # the plain ZYX angles: 0.068 at the lock
        assert np.all(np.isfinite(dchi))
    assert n_held > 5
    # outside the guard (cos theta = 1e-5) the view is the plain ZYX angles, bit for bit
    Rt = rot.euler_zyx_to_matrix([0.4, math.pi / 2 - 1e-5, -2.0])
    q[3:7] = rot.matrix_to_quaternion(Rt)
    chi, _ = rot.zyx_from_freeflyer(q, v, near=np.zeros(8))
    assert np.array_equal(chi[3:6], rot.matrix_to_euler_zyx(rot.quaternion_to_matrix(q[3:7])))


def test_the_c_view_is_the_python_view_at_the_gimbal_lock(model, tmp_path):
    # the rollout's static ff_view, reached through a harness that includes the generated rollout
    srcs = loop_sources(model)
    rollout = srcs[-1]
    harness = tmp_path / "ff_view_harness.c"
    prefix = rollout.name[: -len("rollout.c")]
    harness.write_text(f'#include "{rollout}"\n'
                       f"void harness_ff_view(const double* q, const double* v, double* chi, double* dchi)\n"
                       f"{{ {prefix}ff_view(q, v, chi, dchi); }}\n")
    lib = ctypes.CDLL(str(compile_library(srcs[:-1] + [harness], tag="test-ff-view", headers=(rollout,))))
    P = ctypes.POINTER(ctypes.c_double)
    lib.harness_ff_view.argtypes, lib.harness_ff_view.restype = [P] * 4, None
    rng = np.random.default_rng(252)
    n_lock = 0
    for i in range(40):
        yaw, roll = rng.uniform(-math.pi, math.pi, 2)
        pitch = rng.choice([1.0, -1.0]) * (math.pi / 2 - (0.0 if i % 2 else rng.uniform(0.0, 0.2)))
        q = np.concatenate((rng.uniform(-1, 1, 3), rot.matrix_to_quaternion(rot.euler_zyx_to_matrix([yaw, pitch, roll])),
                            rng.uniform(-1, 1, 2)))
        v = rng.uniform(-2, 2, 8)
        near = rng.uniform(-4, 4, 8)
        chi_c, dchi_c = near.copy(), np.zeros(8)  # the C reads the previous chi from its output
        lib.harness_ff_view(q.ctypes.data_as(P), v.ctypes.data_as(P), chi_c.ctypes.data_as(P), dchi_c.ctypes.data_as(P))
        chi_p, dchi_p = rot.zyx_from_freeflyer(q, v, near=near)
        Rq = rot.quaternion_to_matrix(q[3:7])
        n_lock += math.hypot(Rq[0, 0], Rq[1, 0]) < rot.GIMBAL_COS_PITCH
        np.testing.assert_allclose(chi_c, chi_p, rtol=0, atol=1e-12)
        np.testing.assert_allclose(dchi_c, dchi_p, rtol=1e-12, atol=1e-12)  # 1e9-scale rates at the lock
        assert np.abs(rot.euler_zyx_to_matrix(chi_c[3:6]) - Rq).max() < 1e-12
    assert n_lock >= 15  # the guard was exercised


# --------------------------------------------------------------------------- the recovery


def test_c_and_python_fly_the_recovery_alike(model):
    c = sim.run(START, model=model, duration=2.0, coordinates="freeflyer", backend="c", options=GEOMETRIC)
    p = sim.run(START, model=model, duration=2.0, coordinates="freeflyer", backend="python", options=GEOMETRIC)
    assert c.status == p.status == "ok" and c.coordinates == p.coordinates == "freeflyer"
    np.testing.assert_allclose(c.chi[0, 3:6], [0.0, math.pi / 2, math.radians(150.0)], rtol=0, atol=1e-15)
    # measured: 1.2e-11 (q) and 1.3e-10 N (thrust) over 2 s
    np.testing.assert_allclose(c.q, p.q, rtol=0, atol=1e-10)
    np.testing.assert_allclose(c.ee_pos, p.ee_pos, rtol=0, atol=1e-10)
    np.testing.assert_allclose(c.thrust, p.thrust, rtol=0, atol=1e-8)
    assert _tilt_deg(c.q)[0] == pytest.approx(90.0, abs=1e-9) and _tilt_deg(c.q)[-1] < 1.0  # upright within 2 s


def test_the_geometric_law_recovers_from_pitch_90_and_roll_150_deg_on_the_freeflyer_plant(model):
    r = sim.run(START, model=model, duration=900.0, coordinates="freeflyer", backend="c", options=GEOMETRIC)
    assert r.status == "ok" and r.t[-1] == 900.0
    e = np.linalg.norm(r.ee_pos_err, axis=1)
    tilt = _tilt_deg(r.q)
    # the large attitude: the thrust axis horizontal at t = 0 (the ZYX view at pitch 90 deg exactly), then upright
    assert tilt[0] == pytest.approx(90.0, abs=1e-9) and r.chi[0, 4] == pytest.approx(math.pi / 2, abs=1e-15)
    assert r.t[np.argmax(tilt < 10.0)] < 1.0 and tilt[r.t >= 5.0].max() < 1.0  # measured: 0.59 s, 0.26 deg
    assert e.max() < 1.2  # measured: 0.97 m at t = 0.22 s
    # At 120 s (the paper's duration) the EE is still 0.108 m off, measured: the recovery ends with the base
    # turned by about pi in yaw, and the benchmark's yaw loop (k_R,z = 3 N m/rad, k_Omega,z = 0.03 N m s/rad on
    # J_zz = 2.48 kg m^2) has a damping ratio of 0.0055: its oscillation decays as exp(-t / tau), tau = 2 J_zz /
    # k_Omega,z = 166 s.
    k120 = int(np.searchsorted(r.t, 120.0))
    assert 0.05 < e[k120] < 0.15
    J_zz = model.freeflyer.mass_matrix(r.q[-1])[5, 5]
    k_Omega_z = -Gains().yaw.kp * Gains().yaw.kd
    tau = 2.0 * J_zz / k_Omega_z
    psi = r.chi[:, 3] - r.chi[-1, 3]
    amp = [np.abs(psi[(r.t >= a) & (r.t < a + 100.0)]).max() for a in (100.0, 300.0)]
    assert amp[1] / amp[0] == pytest.approx(math.exp(-200.0 / tau), rel=0.15)  # measured 0.31 against 0.30
    # converged, slowly: measured under 1 cm from 632.3 s, 1.5 mm at 900 s
    t_1cm = _time_below(r.t, e, 0.01)
    assert t_1cm is not None and t_1cm < 700.0 and e[-1] < 2e-3


def test_a_yaw_offset_from_hover_is_as_slow_under_the_papers_law(model):
    # the slow part is the benchmark's yaw loop, not the attitude law: the paper's law on the ZYX plant from hover
    # yawed by 170 deg is 0.19 m off at 120 s (measured; the geometric law: 0.15 m)
    r = sim.run(Scenario(base_euler0=(math.radians(170.0), 0.0, 0.0)), model=model, coordinates="zyx", backend="c")
    assert r.status == "ok" and np.linalg.norm(r.ee_pos_err[-1]) > 0.05


def test_the_papers_law_refuses_the_start_and_the_zyx_plant_cannot_represent_it(model):
    r = sim.run(START, model=model, duration=1.0, coordinates="freeflyer", backend="c")
    assert r.status == "diverged" and r.t.size == 1 and "t = 0.0000 s: the controller refused its input" in r.divergence
    # the attitude law does not lift the ZYX plant's refusal: one line, naming the free-flyer base
    with pytest.raises(ConfigError) as exc:
        sim.run(START, model=model, duration=0.01, coordinates="zyx", options=GEOMETRIC)
    assert exc.value.field == "scenario.base_quaternion0" and 'coordinates = "freeflyer"' in str(exc.value)
    assert "\n" not in str(exc.value)


def test_the_geometric_law_recovers_from_a_roll_of_150_deg_through_sim_run(model):
    scn = Scenario(base_euler0=(0.0, 0.0, math.radians(150.0)))
    r = sim.run(scn, model=model, coordinates="freeflyer", backend="c", options=GEOMETRIC)
    s = r.summary()
    # measured: 0.88 mm at 120 s, under 1 cm from 62.59 s, peak EE error 0.98 m
    assert r.status == "ok" and s["final_ee_pos_err_norm_m"] < 2e-3 and s["time_below_1cm_s"] < 65.0
    assert _tilt_deg(r.q)[0] == pytest.approx(150.0, abs=1e-9)
    paper = sim.run(scn, model=model, duration=1.0, coordinates="freeflyer", backend="c")
    assert paper.status == "diverged" and paper.t.size == 1  # refused at t = 0 (tilt >= 90 deg)
