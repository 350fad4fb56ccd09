"""The rotor wrench matrix against Crocoddyl's thrusters, and the allocation: exact within limits, never beyond them, roll/pitch before yaw."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amv_codegen.contract.actuators import YAW_HEADROOM, rotors_for
from amv_codegen.laws.allocation import allocate
from amv_codegen.spec.model import parse_model_spec, rotor_wrench_matrix


def _ring(n, *, radius=0.2, tilt=0.0, kappa=0.016, thrust_min=0.0, thrust_max=10.0, phase=0.0):
    """n rotors on a circle, alternating ccw/cw, axis i tilted by +-tilt about its arm (a tilted hexarotor)."""
    out = []
    for i in range(n):
        a = phase + 2 * math.pi * i / n
        c, s = math.cos(a), math.sin(a)
        sgn = 1.0 if i % 2 == 0 else -1.0
        axis = [-s * math.sin(sgn * tilt), c * math.sin(sgn * tilt), math.cos(tilt)]
        out.append({"position": [radius * c, radius * s, 0.01 * i], "axis": axis,
                    "spin": "ccw" if i % 2 == 0 else "cw", "torque_to_thrust": kappa,
                    "thrust_min": thrust_min, "thrust_max": thrust_max})
    return out


def _spec(rotors):
    return parse_model_spec({"base": {"mass": 1.0, "inertia": [0.01, 0.01, 0.02]}, "end_effector": {"parent": "base"},
                             "rotor": rotors}, source="rotors.toml")


VEHICLES = {
    "quadrotor_x": _ring(4, radius=0.21, phase=math.pi / 4),
    "hexarotor": _ring(6, radius=0.185, kappa=0.0169),
    "tilted_hexarotor": _ring(6, radius=0.185, kappa=0.0169, tilt=math.radians(20)),
}


def _frame_with_z(axis) -> np.ndarray:
    """A rotation whose third column is ``axis`` (the thruster's frame in Crocoddyl)."""
    z = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack((x, np.cross(z, x), z))


@pytest.mark.parametrize("vehicle", sorted(VEHICLES))
def test_the_wrench_matrix_equals_crocoddyls_floating_base_thrusters(vehicle):
    import crocoddyl  # a dev dependency: missing it is a failure, not a skip
    import pinocchio as pin

    spec = _spec(VEHICLES[vehicle])
    m = pin.Model()
    j = m.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "root_joint")
    m.appendBodyToJoint(j, pin.Inertia(1.0, np.zeros(3), np.diag([0.01, 0.01, 0.02])), pin.SE3.Identity())
    kinds = {"ccw": crocoddyl.ThrusterType.CCW, "cw": crocoddyl.ThrusterType.CW}
    thrusters = [crocoddyl.Thruster(pin.SE3(_frame_with_z(r.axis), np.array(r.position)), r.torque_to_thrust,
                                    kinds[r.spin], r.thrust_min, r.thrust_max) for r in spec.rotors]
    act = crocoddyl.ActuationModelFloatingBaseThrusters(crocoddyl.StateMultibody(m), thrusters)
    W_croc = np.asarray(act.Wthrust)
    assert W_croc.shape == (6, len(spec.rotors))
    np.testing.assert_allclose(rotor_wrench_matrix(spec.rotors), W_croc, rtol=0, atol=1e-12)


@pytest.mark.parametrize("vehicle", sorted(VEHICLES))
def test_within_limits_the_allocation_is_exact(vehicle):
    rs = rotors_for(_spec(VEHICLES[vehicle]))
    W4 = rs.wrench_matrix[2:]
    np.testing.assert_allclose(W4 @ rs.allocation, np.eye(4), atol=1e-12)
    rng = np.random.default_rng(14)
    for _ in range(50):
        c = np.array([rng.uniform(15, 30), *rng.uniform(-0.3, 0.3, 2), rng.uniform(-0.05, 0.05)])
        out = allocate(rs, c)
        assert out.saturated == 0
        np.testing.assert_allclose(out.wrench[2:], c, atol=1e-12)
        np.testing.assert_allclose(out.thrust, rs.allocation @ c, atol=1e-13)


@pytest.mark.parametrize("vehicle", sorted(VEHICLES))
def test_the_allocation_never_exceeds_a_limit(vehicle):
    rs = rotors_for(_spec([dict(r, thrust_min=0.5) for r in VEHICLES[vehicle]]))
    rng = np.random.default_rng(7)
    for _ in range(400):
        c = np.array([rng.uniform(-10, 120), *rng.uniform(-8, 8, 3)])
        out = allocate(rs, c)
        assert np.all(out.thrust >= rs.thrust_min) and np.all(out.thrust <= rs.thrust_max)
        raw = rs.allocation @ c
        expect = sum(1 << i for i in range(rs.count) if not rs.thrust_min[i] <= raw[i] <= rs.thrust_max[i])
        assert out.saturated == expect


def test_yaw_gives_way_before_roll_and_pitch():
    rs = rotors_for(_spec(VEHICLES["quadrotor_x"]))
    # hover at 5 N per rotor, a feasible roll/pitch demand and a yaw demand far beyond what the rotors give
    c = np.array([20.0, 1.0, -0.8, 2.0])
    out = allocate(rs, c)
    assert out.saturated != 0
    np.testing.assert_allclose(out.wrench[3:5], c[1:3], atol=1e-12)  # roll and pitch delivered exactly
    assert 0.0 < out.wrench[5] < c[3]  # yaw reduced, not reversed
    assert out.wrench[2] <= c[0] + 1e-12  # thrust never raised


def test_thrust_is_only_reduced_to_make_room_for_roll():
    rs = rotors_for(_spec(VEHICLES["quadrotor_x"]))
    # near full thrust a roll demand saturates two rotors: the thrust drops and the roll is delivered
    c = np.array([46.0, 2.0, 0.0, 0.0])
    out = allocate(rs, c)
    assert out.saturated != 0 and out.wrench[2] < c[0]
    np.testing.assert_allclose(out.wrench[3], c[1], atol=1e-12)
    # at low thrust the rotors that would go below zero are not lifted by more thrust: the roll is reduced
    c = np.array([2.0, 2.0, 0.0, 0.0])
    out = allocate(rs, c)
    assert out.wrench[2] <= c[0] + 1e-12 and out.wrench[3] < c[1]


def test_yaw_headroom_is_taken_from_the_thrust():
    rs = rotors_for(_spec(VEHICLES["quadrotor_x"]))
    out = allocate(rs, [40.0, 0.0, 0.0, 0.3])
    assert np.all(out.thrust <= rs.thrust_max) and out.wrench[2] < 40.0 and out.wrench[5] > 0.0
    assert 0.0 < YAW_HEADROOM < 1.0


# --------------------------------------------------------------------------- the runtime model

@pytest.fixture(scope="module")
def quadx():
    from amv_codegen.runtime.model import default_model_dir, load_model

    return load_model(default_model_dir().parent / "pelican_2dof_quadx")


def test_the_runtime_model_reports_its_rotors(quadx, model):
    assert quadx.rotor_count == 4 and model.rotor_count == 0
    np.testing.assert_array_equal(quadx.rotor_wrench_matrix(), rotor_wrench_matrix(quadx.spec.rotors))
    assert model.rotor_wrench_matrix().shape == (6, 0)


def test_vertical_rotor_thrusts_enter_as_the_ideal_wrench(quadx):
    rng = np.random.default_rng(3)
    W = quadx.rotor_wrench_matrix()
    for _ in range(10):
        chi = np.concatenate((rng.normal(size=3), rng.uniform(-0.6, 0.6, 3), rng.normal(size=2)))
        f, tau = rng.uniform(0, 12, 4), rng.normal(size=2)
        w = W @ f
        np.testing.assert_allclose(quadx.rotor_generalized_force(chi, f, tau),
                                   quadx.generalized_force(chi, w[2], w[3:], tau), rtol=0, atol=1e-12)


def test_a_lateral_rotor_force_does_the_virtual_work_of_a_body_force(quadx):
    """Tilted thrust: u . dchi = F_B . v_B + M_B . omega_B (the wrench enters as the ideal wrench does)."""
    from amv_codegen.laws.rotations import euler_zyx_to_matrix

    rng = np.random.default_rng(5)
    chi = np.concatenate((rng.normal(size=3), rng.uniform(-0.6, 0.6, 3), rng.normal(size=2)))
    dchi = rng.normal(size=8)
    tilted = quadx.__class__.__new__(quadx.__class__)
    tilted.__dict__.update(quadx.__dict__)
    tilted.__dict__["_rotors"] = rotors_for(_spec(VEHICLES["tilted_hexarotor"]))
    f = rng.uniform(0, 10, 6)
    w = tilted.rotor_wrench_matrix() @ f
    assert np.linalg.norm(w[:2]) > 0.1
    u = tilted.rotor_generalized_force(chi, f, np.zeros(2))
    R = euler_zyx_to_matrix(chi[3:6])
    G = quadx.input_matrix(chi)
    omega_B = G[3:6, 1:4].T @ dchi[3:6]  # the moment columns are the map omega_B = W(eta) deta, transposed
    np.testing.assert_allclose(u @ dchi, w[:3] @ (R.T @ dchi[:3]) + w[3:] @ omega_B, rtol=1e-12)


# --------------------------------------------------------------------------- the generated C allocation

@pytest.fixture(scope="module")
def c_rotors(quadx):
    import ctypes

    from amv_codegen.contract import names
    from amv_codegen.runtime.loop import load_loop

    lib = ctypes.CDLL(str(load_loop(quadx).library))
    pre = names.c_prefix(quadx.name)
    alloc = getattr(lib, pre + "rotor_allocate")
    alloc.restype = ctypes.c_int
    alloc.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.POINTER(ctypes.c_ulong)]
    step = getattr(lib, pre + "ctrl_step_rotors_packed")
    step.restype = ctypes.c_int
    step.argtypes = [ctypes.c_void_p, ctypes.c_long] + [ctypes.c_void_p] * 6
    return alloc, step


@pytest.mark.tools("cc")
def test_the_generated_c_allocation_is_the_python_one(quadx, c_rotors):
    import ctypes

    alloc, _ = c_rotors
    rs = quadx.rotors
    rng = np.random.default_rng(11)
    f = np.zeros(rs.count)
    mask = ctypes.c_ulong()
    saturating = 0
    for _ in range(2000):
        c = np.array([rng.uniform(-5, 60), *rng.uniform(-2, 2, 2), rng.uniform(-0.2, 0.2)])
        assert alloc(c.ctypes.data, f.ctypes.data, ctypes.byref(mask)) == 0
        ref = allocate(rs, c)
        np.testing.assert_allclose(f, ref.thrust, rtol=0, atol=1e-12)
        assert mask.value == ref.saturated
        saturating += ref.saturated != 0
    assert 200 < saturating < 1900  # both regimes exercised
    assert alloc(None, f.ctypes.data, None) == -2


@pytest.mark.tools("cc")
def test_the_fail_safe_applies_to_the_rotor_commands(quadx, c_rotors):
    from amv_codegen.laws.hierarchy import Target
    from amv_codegen.runtime.loop import load_loop, pack_params, pack_target

    _, step = c_rotors
    loop = load_loop(quadx)
    params = pack_params(quadx, dt=0.001)
    chi = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    state = loop.ctrl_reset(params, chi)
    out, rotor_out = np.zeros(loop.output_layout.size), np.zeros(quadx.rotor_count + 1)
    target = pack_target(Target(np.array([0.77587, 0.5, 1.3816]), np.zeros(3)))
    bad = chi.copy()
    bad[4] = np.nan  # a refused measurement: the safe command, and the rotors hover
    rc = step(params.ctypes.data, params.size, state.ctypes.data, bad.ctypes.data, np.zeros(8).ctypes.data,
              target.ctypes.data, out.ctypes.data, rotor_out.ctypes.data)
    assert rc == 1
    hover = quadx.total_mass * quadx.gravity_accel / 4
    np.testing.assert_allclose(rotor_out[:4], hover, rtol=1e-12)
    assert rotor_out[4] == 0.0
    rc = step(params.ctypes.data, params.size, state.ctypes.data, chi.ctypes.data, np.zeros(8).ctypes.data,
              target.ctypes.data, out.ctypes.data, rotor_out.ctypes.data)
    assert rc == 0
    np.testing.assert_allclose(rotor_out[:4], allocate(quadx.rotors, out[:4]).thrust, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- fault-aware allocation (known rotor faults)

def test_told_of_no_fault_the_allocation_is_the_fixed_one_bit_for_bit():
    rs = rotors_for(_spec(VEHICLES["hexarotor"]))
    rng = np.random.default_rng(3)
    for _ in range(200):
        c = np.array([rng.uniform(-5, 70), *rng.uniform(-3, 3, 3)])
        a, b = allocate(rs, c), allocate(rs, c, known=np.ones(6))
        assert np.array_equal(a.thrust, b.thrust) and a.saturated == b.saturated


@pytest.mark.parametrize("vehicle", ["hexarotor", "tilted_hexarotor"])
def test_within_limits_the_fault_aware_allocation_is_the_pseudo_inverse_of_the_working_rotors(vehicle):
    """W4 diag(e) f = c exactly, f = pinv(W4 diag(e)) c (least norm), a stopped rotor commanded nothing."""
    rs = rotors_for(_spec(VEHICLES[vehicle]))
    W4 = rs.wrench_matrix[2:]
    rng = np.random.default_rng(21)
    for _ in range(40):
        e = np.ones(6)
        e[rng.integers(6)] = 0.0
        e[rng.integers(6)] *= rng.choice([1.0, 0.6])
        We = W4 * e
        c = np.array([rng.uniform(18, 26), *rng.uniform(-0.05, 0.05, 2), rng.uniform(-0.01, 0.01)])
        out = allocate(rs, c, known=e)
        if out.saturated:
            continue
        np.testing.assert_allclose(We @ out.thrust, c, atol=1e-10)
        np.testing.assert_allclose(out.thrust, np.linalg.pinv(We) @ c, atol=1e-9)
        assert np.all(out.thrust[e == 0.0] == 0.0)
        np.testing.assert_allclose(out.wrench, rs.wrench_matrix @ (e * out.thrust), atol=1e-12)


def test_the_fault_aware_allocation_gives_up_yaw_before_thrust_roll_and_pitch(borinot):
    """Borinot without rotor 1 at hover: the LP says the heading cannot be held (margin -0.36 N) but the
    hover can (yaw given up).  The allocation keeps [fz, mx, my] exact and leaves the yaw moment short."""
    from amv_codegen.analysis.feasibility import hover_wrench

    rs = borinot.rotors
    w = hover_wrench(borinot)
    c = np.array([w[2], w[3], w[4], 0.0])
    e = np.array([0.0, 1, 1, 1, 1, 1])
    out = allocate(rs, c, known=e)
    assert out.saturated != 0 and np.all(out.thrust >= rs.thrust_min) and np.all(out.thrust <= rs.thrust_max)
    np.testing.assert_allclose(out.wrench[2:5], c[:3], atol=1e-9)
    assert abs(out.wrench[5]) > 1e-3  # the yaw it could not hold
    held = allocate(rs, c, known=np.array([1.0, 0, 1, 1, 1, 1]))  # rotor 2: the heading is held too
    assert held.saturated == 0
    np.testing.assert_allclose(held.wrench[2:], c, atol=1e-9)


@pytest.mark.tools("cc")
def test_the_generated_c_fault_aware_allocation_is_the_python_one(quadx, borinot):
    import ctypes

    from amv_codegen.contract import names
    from amv_codegen.runtime.loop import load_loop

    for m in (quadx, borinot):
        lib = ctypes.CDLL(str(load_loop(m).library))
        alloc = getattr(lib, names.c_prefix(m.name) + "rotor_allocate_known")
        alloc.restype = ctypes.c_int
        alloc.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.POINTER(ctypes.c_ulong)]
        rs, nr = m.rotors, m.rotor_count
        rng = np.random.default_rng(5)
        f = np.zeros(nr)
        mask = ctypes.c_ulong()
        saturating = 0
        for _ in range(1000):
            e = np.ones(nr)
            e[rng.integers(nr)] = rng.choice([0.0, 0.3, 1.0])
            c = np.array([rng.uniform(0, 1.2) * m.total_mass * 9.81, *rng.uniform(-0.5, 0.5, 2), rng.uniform(-0.1, 0.1)])
            assert alloc(e.ctypes.data, c.ctypes.data, f.ctypes.data, ctypes.byref(mask)) == 0
            ref = allocate(rs, c, known=e)
            np.testing.assert_allclose(f, ref.thrust, rtol=0, atol=1e-11)
            assert mask.value == ref.saturated
            saturating += ref.saturated != 0
        assert 50 < saturating < 950
        assert alloc(None, c.ctypes.data, f.ctypes.data, None) == 0
        np.testing.assert_array_equal(f, allocate(rs, c).thrust)
