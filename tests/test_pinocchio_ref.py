"""Self-checks of the Pinocchio reference (``tests/pinocchio_ref.py``).

These tests use neither ``derive/`` nor the runtime: they check that the
Pinocchio chain built from a model file is the system of
``docs/conventions.md``, partly against closed forms and an independent
numpy forward kinematics, so that ``test_crosscheck_pinocchio.py`` compares
the generated code with the right thing.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

import pinocchio_ref as ref
from amv_codegen.spec.model import inertia_matrix, load_model_spec, rpy_to_matrix
from amv_codegen.laws.rotations import T_euler, euler_zyx_to_matrix, skew

N_STATES = 25  # random states per model and test (the cross-check uses more)
EXACT = 1e-12  # two exact computations of the same quantity
FD = 1e-6  # against central finite differences (h = 1e-6 .. 1e-5)


@pytest.fixture(scope="module", params=list(ref.MODEL_TOMLS), ids=list(ref.MODEL_TOMLS))
def case(request):
    """``(spec, pin_model, ee_frame_id)`` for each model file."""
    spec = load_model_spec(ref.MODEL_TOMLS[request.param])
    model, fid = ref.build_pinocchio_model(spec)
    return spec, model, fid


def states(spec, seed, n=N_STATES):
    """``n`` seeded random ``(chi, dchi)`` pairs."""
    rng = np.random.default_rng(seed)
    return [ref.random_state(rng, spec) for _ in range(n)]


# --------------------------------------------------------------------------- independent numpy kinematics


def _axis_angle(axis, angle) -> np.ndarray:
    """Rodrigues' formula, unit ``axis``."""
    k = np.asarray(axis, dtype=float)
    K = skew(k)
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def numpy_bodies(spec, chi, payload=None):
    """Independent forward kinematics of every body (plain numpy, URDF semantics).

    Returns
    -------
    bodies : list of (mass, com_world (3,), R_world (3, 3), inertia_body (3, 3))
        Base first, then each link, then the payload point mass (if any).
    p_e, R_e : numpy.ndarray
        End-effector pose.
    """
    chi = np.asarray(chi, dtype=float)
    R = euler_zyx_to_matrix(chi[3:6])
    p = chi[0:3].copy()
    bodies = [(spec.base.mass, p + R @ np.asarray(spec.base.com), R.copy(), inertia_matrix(spec.base.inertia))]
    for i, (j, link) in enumerate(zip(spec.joints, spec.links)):
        qi = chi[6 + i]
        p = p + R @ np.asarray(j.origin_xyz)
        R = R @ rpy_to_matrix(j.origin_rpy)
        if j.type == "revolute":
            R = R @ _axis_angle(j.axis, qi)
        else:
            p = p + R @ (qi * np.asarray(j.axis))
        bodies.append((link.mass, p + R @ np.asarray(link.com), R.copy(), inertia_matrix(link.inertia)))
    ee = spec.end_effector
    p_e = p + R @ np.asarray(ee.origin_xyz)
    R_e = R @ rpy_to_matrix(ee.origin_rpy)
    if payload is not None:
        bodies.append((payload[0], p_e + R_e @ np.asarray(payload[1:]), R_e.copy(), np.zeros((3, 3))))
    return bodies, p_e, R_e


def numpy_kinetic_energy_fd(spec, chi, dchi, payload=None, h=1e-5) -> float:
    """Kinetic energy from central differences of the numpy kinematics along ``dchi``."""
    plus, _, _ = numpy_bodies(spec, chi + h * dchi, payload)
    minus, _, _ = numpy_bodies(spec, chi - h * dchi, payload)
    mid, _, _ = numpy_bodies(spec, chi, payload)
    T = 0.0
    for (m, cp, Rp, _), (_, cm, Rm, _), (_, _, R0, I) in zip(plus, minus, mid):
        v = (cp - cm) / (2 * h)
        W = (Rp - Rm) / (2 * h) @ R0.T  # skew(omega), world
        w = np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) / 2
        T += 0.5 * m * v @ v + 0.5 * w @ (R0 @ I @ R0.T) @ w
    return T


# --------------------------------------------------------------------------- the model files


def test_model_files_are_valid_and_named_by_stem():
    for name in ref.TEST_MODEL_NAMES:
        path = ref.MODEL_TOMLS[name]
        spec = load_model_spec(path)
        assert spec.name == path.stem == name
        for link in spec.links:
            assert 0.02 <= link.mass <= 0.3, (name, link.name, link.mass)


def test_model_files_cover_the_features():
    specs = {name: load_model_spec(ref.MODEL_TOMLS[name]) for name in ref.TEST_MODEL_NAMES}
    assert specs["arm0"].n_joints == 0 and specs["arm0"].end_effector.parent == "base"
    assert specs["arm7"].n_joints == 7
    a3 = specs["arm3_prismatic"]
    assert a3.n_joints == 3 and sum(j.type == "prismatic" for j in a3.joints) == 1
    oc = specs["offset_com"]
    assert 2 <= oc.n_joints <= 4
    unit_axes = [tuple(v) for v in np.vstack([np.eye(3), -np.eye(3)])]
    assert all(tuple(j.axis) not in unit_axes for j in oc.joints)
    assert all(any(r != 0.0 for r in j.origin_rpy) for j in oc.joints)
    for link in oc.links:
        assert any(link.inertia[3:]) and np.linalg.norm(link.com) > 0.0


# --------------------------------------------------------------------------- structure and kinematics


def test_dimensions(case):
    spec, model, fid = case
    assert model.nq == model.nv == spec.nq
    assert model.njoints == 1 + 6 + spec.n_joints
    assert model.frames[fid].name == ref.EE_FRAME_NAME
    assert model.frames[fid].parentJoint == model.njoints - 1
    np.testing.assert_array_equal(model.gravity.linear, [0.0, 0.0, -spec.gravity])
    np.testing.assert_array_equal(model.gravity.angular, np.zeros(3))


def test_benchmark_ee_at_zero_arm():
    """q = 0: p_e = p_b + R_b (0.27587, 0, -0.1184) and R_e = R_b (the paper's offset)."""
    spec = load_model_spec(ref.BENCHMARK_TOML)
    model, fid = ref.build_pinocchio_model(spec)
    offset = np.array([0.27587, 0.0, -0.1184])
    for chi, _ in states(spec, seed=1):
        chi[6:] = 0.0
        p_e, R_e = ref.pin_ee_pose(model, fid, chi)
        R_b = euler_zyx_to_matrix(chi[3:6])
        np.testing.assert_allclose(p_e, chi[:3] + R_b @ offset, rtol=0, atol=1e-13)
        np.testing.assert_allclose(R_e, R_b, rtol=0, atol=1e-14)


def test_base_joint_is_frame_B(case):
    """Joint 6 is at p_b with R_b = Rz Ry Rx; its world twist is blockdiag(I, T(phi_b)) dchi_base."""
    spec, model, _ = case
    jb = ref.base_joint_id(model)
    assert jb == 6
    for chi, _ in states(spec, seed=2):
        data = model.createData()
        pin.computeJointJacobians(model, data, chi)
        np.testing.assert_allclose(data.oMi[jb].translation, chi[:3], rtol=0, atol=1e-14)
        np.testing.assert_allclose(data.oMi[jb].rotation, euler_zyx_to_matrix(chi[3:6]), rtol=0, atol=1e-14)
        J = pin.getJointJacobian(model, data, jb, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        expect = np.zeros((6, model.nv))
        expect[:3, :3] = np.eye(3)
        expect[3:, 3:6] = T_euler(chi[3:6])
        np.testing.assert_allclose(J, expect, rtol=0, atol=1e-14)


def test_ee_pose_matches_numpy_kinematics(case):
    spec, model, fid = case
    for chi, _ in states(spec, seed=3):
        _, p_np, R_np = numpy_bodies(spec, chi)
        p_e, R_e = ref.pin_ee_pose(model, fid, chi)
        ref.assert_close(p_e, p_np, EXACT, "p_e")
        ref.assert_close(R_e, R_np, EXACT, "R_e")


def test_ee_jacobian_vs_finite_differences(case):
    """J dchi = [dp_e/dt; omega_e], omega_e from skew(omega) = dR/dt R^T."""
    spec, model, fid = case
    h = 1e-6
    for chi, dchi in states(spec, seed=4):
        J = ref.pin_ee_jacobian(model, fid, chi)
        assert J.shape == (6, spec.nq)
        pp, Rp = ref.pin_ee_pose(model, fid, chi + h * dchi)
        pm, Rm = ref.pin_ee_pose(model, fid, chi - h * dchi)
        _, R0 = ref.pin_ee_pose(model, fid, chi)
        W = (Rp - Rm) / (2 * h) @ R0.T
        w = np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) / 2
        ref.assert_close(J @ dchi, np.concatenate([(pp - pm) / (2 * h), w]), FD, "v_e")


# --------------------------------------------------------------------------- inertia


def test_mass_matrix_symmetric_positive_definite(case):
    spec, model, _ = case
    for chi, _ in states(spec, seed=5):
        A = ref.pin_mass_matrix(model, chi)
        assert A.shape == (spec.nq, spec.nq)
        np.testing.assert_array_equal(A, A.T)
        assert np.linalg.eigvalsh(A)[0] > 0.0
        assert np.linalg.cond(A) < 1e12


def test_translational_block_is_total_mass(case):
    spec, model, _ = case
    pl = [0.2, 0.01, 0.0, 0.02]
    model_pl, _ = ref.build_pinocchio_model(spec, payload=pl)
    for chi, _ in states(spec, seed=6):
        np.testing.assert_allclose(ref.pin_mass_matrix(model, chi)[:3, :3], spec.total_mass * np.eye(3), rtol=0, atol=1e-13)
        np.testing.assert_allclose(
            ref.pin_mass_matrix(model_pl, chi)[:3, :3], (spec.total_mass + pl[0]) * np.eye(3), rtol=0, atol=1e-13
        )


def test_kinetic_energy_matches_numpy_kinematics(case):
    """1/2 dchi^T A dchi = sum of body energies from the numpy kinematics (checks joint semantics)."""
    spec, model, _ = case
    for chi, dchi in states(spec, seed=7):
        A = ref.pin_mass_matrix(model, chi)
        T_A = 0.5 * dchi @ A @ dchi
        T_pin = ref.pin_kinetic_energy(model, chi, dchi)
        T_np = numpy_kinetic_energy_fd(spec, chi, dchi)
        assert abs(T_A - T_pin) <= EXACT * max(1.0, abs(T_pin))
        assert abs(T_A - T_np) <= FD * max(1.0, abs(T_np)), (T_A, T_np)


def test_arm0_is_a_single_rigid_body():
    """No arm: A = blockdiag(m I, T^T R I_b R^T T) with the EE frame fixed on the base."""
    spec = load_model_spec(ref.MODEL_TOMLS["arm0"])
    model, fid = ref.build_pinocchio_model(spec)
    assert model.njoints == 7 and spec.n_joints == 0
    assert model.frames[fid].parentJoint == ref.base_joint_id(model)
    Ib = inertia_matrix(spec.base.inertia)
    ee_R = rpy_to_matrix(spec.end_effector.origin_rpy)
    for chi, dchi in states(spec, seed=8):
        R = euler_zyx_to_matrix(chi[3:6])
        T = T_euler(chi[3:6])
        expect = np.zeros((6, 6))
        expect[:3, :3] = spec.base.mass * np.eye(3)
        expect[3:, 3:] = T.T @ R @ Ib @ R.T @ T
        ref.assert_close(ref.pin_mass_matrix(model, chi), expect, EXACT, "A(arm0)")
        g = ref.pin_gravity(model, chi)
        np.testing.assert_allclose(g, [0, 0, spec.base.mass * spec.gravity, 0, 0, 0], rtol=0, atol=1e-12)
        p_e, R_e = ref.pin_ee_pose(model, fid, chi)
        np.testing.assert_allclose(p_e, chi[:3] + R @ np.asarray(spec.end_effector.origin_xyz), rtol=0, atol=1e-13)
        np.testing.assert_allclose(R_e, R @ ee_R, rtol=0, atol=1e-13)


# --------------------------------------------------------------------------- gravity and potential


def test_potential_energy_matches_numpy_kinematics(case):
    spec, model, _ = case
    for chi, _ in states(spec, seed=9):
        bodies, _, _ = numpy_bodies(spec, chi)
        V = sum(m * spec.gravity * c[2] for m, c, _, _ in bodies)
        assert abs(ref.pin_potential_energy(model, chi) - V) <= EXACT * max(1.0, abs(V))


def test_gravity_is_gradient_of_potential(case):
    spec, model, _ = case
    h = 1e-6
    for chi, _ in states(spec, seed=10):
        grad = np.array(
            [
                (ref.pin_potential_energy(model, chi + h * e) - ref.pin_potential_energy(model, chi - h * e)) / (2 * h)
                for e in np.eye(spec.nq)
            ]
        )
        g = ref.pin_gravity(model, chi)
        ref.assert_close(g, grad, FD, "g vs dV/dchi")
        ref.assert_close(g, ref.pin_rnea(model, chi, np.zeros(spec.nq), np.zeros(spec.nq)), EXACT, "g vs rnea")
        np.testing.assert_allclose(g[:3], [0.0, 0.0, spec.total_mass * spec.gravity], rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- Coriolis


def test_mass_matrix_derivatives_vs_finite_differences(case):
    spec, model, _ = case
    h = 1e-6
    for chi, _ in states(spec, seed=11, n=5):
        D = ref.pin_mass_matrix_derivatives(model, chi)
        D_fd = np.stack(
            [
                (ref.pin_mass_matrix(model, chi + h * e) - ref.pin_mass_matrix(model, chi - h * e)) / (2 * h)
                for e in np.eye(spec.nq)
            ],
            axis=2,
        )
        ref.assert_close(D, D_fd, FD, "dA/dchi")


def test_christoffel_form_properties(case):
    """B dchi = rnea(chi, dchi, 0) - g; dA/dt - 2B skew; B(v) w = B(w) v (symmetric symbols)."""
    spec, model, _ = case
    rng = np.random.default_rng(12)
    for chi, dchi in states(spec, seed=12):
        B = ref.christoffel_coriolis_matrix(model, chi, dchi)
        ref.assert_close(B @ dchi, ref.pin_bias(model, chi, dchi) - ref.pin_gravity(model, chi), EXACT, "B dchi")
        Adot = ref.pin_mass_matrix_derivatives(model, chi) @ dchi
        N = Adot - 2.0 * B
        ref.assert_close(N + N.T, np.zeros_like(N), EXACT, "dA/dt - 2B skew")
        w = rng.normal(size=spec.nq)
        ref.assert_close(B @ w, ref.christoffel_coriolis_matrix(model, chi, w) @ dchi, EXACT, "B(v)w = B(w)v")


def test_pinocchio_coriolis_matrix_is_the_christoffel_one(case):
    """For these 1-DoF-joint chains, pin.computeCoriolisMatrix equals the Christoffel form entrywise."""
    spec, model, _ = case
    for chi, dchi in states(spec, seed=13):
        C = ref.pin_coriolis_matrix(model, chi, dchi)
        B = ref.christoffel_coriolis_matrix(model, chi, dchi)
        ref.assert_close(C, B, EXACT, "pin C vs Christoffel B")
        Adot = ref.pin_mass_matrix_derivatives(model, chi) @ dchi
        N = Adot - 2.0 * C
        ref.assert_close(N + N.T, np.zeros_like(N), EXACT, "dA/dt - 2C skew")


# --------------------------------------------------------------------------- dynamics and forces


def test_aba_inverts_rnea(case):
    spec, model, _ = case
    rng = np.random.default_rng(14)
    for chi, dchi in states(spec, seed=14):
        u = rng.normal(size=spec.nq)
        dd = ref.pin_aba(model, chi, dchi, u)
        A = ref.pin_mass_matrix(model, chi)
        ref.assert_close(A @ dd + ref.pin_bias(model, chi, dchi), u, 1e-10, "A aba + b = u")
        ref.assert_close(ref.pin_rnea(model, chi, dchi, dd), u, 1e-10, "rnea(aba) = u")


def test_aba_derivatives_vs_finite_differences(case):
    spec, model, _ = case
    rng = np.random.default_rng(15)
    h = 1e-6
    for chi, dchi in states(spec, seed=15, n=5):
        u = rng.normal(size=spec.nq)
        d_chi, d_dchi, d_u = ref.pin_aba_derivatives(model, chi, dchi, u)
        E = np.eye(spec.nq)
        fd_chi = np.column_stack([(ref.pin_aba(model, chi + h * e, dchi, u) - ref.pin_aba(model, chi - h * e, dchi, u)) / (2 * h) for e in E])
        # ddchi is quadratic in dchi: central differences are exact there, so a large step only cuts round-off
        hv = 1e-2
        fd_dchi = np.column_stack([(ref.pin_aba(model, chi, dchi + hv * e, u) - ref.pin_aba(model, chi, dchi - hv * e, u)) / (2 * hv) for e in E])
        # the inverse of A may be large (light links): compare relative to its own scale
        ref.assert_close(d_chi / max(1.0, np.linalg.norm(fd_chi)), fd_chi / max(1.0, np.linalg.norm(fd_chi)), FD, "d ddchi/d chi")
        ref.assert_close(d_dchi / max(1.0, np.linalg.norm(fd_dchi)), fd_dchi / max(1.0, np.linalg.norm(fd_dchi)), FD, "d ddchi/d dchi")
        ref.assert_close(d_u, np.linalg.inv(ref.pin_mass_matrix(model, chi)), 1e-10, "d ddchi/d u = A^-1")


def test_generalized_force_closed_form(case):
    """J_B^T [f_b; nu_b] = [R_b f_b; T^T R_b nu_b] (eq. 9)."""
    spec, model, _ = case
    rng = np.random.default_rng(16)
    for chi, _ in states(spec, seed=16):
        thrust = rng.uniform(0.0, 30.0)
        nu = rng.normal(size=3)
        tau = rng.normal(size=spec.n_joints)
        R = euler_zyx_to_matrix(chi[3:6])
        expect = np.concatenate([R @ [0.0, 0.0, thrust], T_euler(chi[3:6]).T @ R @ nu, tau])
        ref.assert_close(ref.pin_generalized_force(model, chi, thrust, nu, tau), expect, EXACT, "u(eq. 9)")


# --------------------------------------------------------------------------- payload


def test_payload_is_a_point_mass_at_the_end_effector(case):
    """A_pl - A = m J_p^T J_p (J_p: Jacobian of the payload point), V_pl - V = m g z_p."""
    spec, model, fid = case
    pl = np.array([0.2, 0.01, 0.0, 0.02])
    model_pl, fid_pl = ref.build_pinocchio_model(spec, payload=pl)
    h = 1e-6
    for chi, dchi in states(spec, seed=17, n=10):
        def point(c):
            _, p_e, R_e = numpy_bodies(spec, c)
            return p_e + R_e @ pl[1:]

        Jp = np.column_stack([(point(chi + h * e) - point(chi - h * e)) / (2 * h) for e in np.eye(spec.nq)])
        dA = ref.pin_mass_matrix(model_pl, chi) - ref.pin_mass_matrix(model, chi)
        ref.assert_close(dA, pl[0] * Jp.T @ Jp, FD, "payload inertia")
        dV = ref.pin_potential_energy(model_pl, chi) - ref.pin_potential_energy(model, chi)
        assert abs(dV - pl[0] * spec.gravity * point(chi)[2]) <= EXACT * max(1.0, abs(dV))
        T_np = numpy_kinetic_energy_fd(spec, chi, dchi, payload=pl)
        assert abs(ref.pin_kinetic_energy(model_pl, chi, dchi) - T_np) <= FD * max(1.0, T_np)
        # the EE frame itself does not move with the payload
        for a, b in zip(ref.pin_ee_pose(model_pl, fid_pl, chi), ref.pin_ee_pose(model, fid, chi)):
            np.testing.assert_array_equal(a, b)


def test_zero_payload_changes_nothing_and_bad_payload_raises(case):
    spec, model, _ = case
    model0, _ = ref.build_pinocchio_model(spec, payload=[0.0, 0.1, 0.2, 0.3])
    chi, _ = states(spec, seed=18, n=1)[0]
    np.testing.assert_array_equal(ref.pin_mass_matrix(model0, chi), ref.pin_mass_matrix(model, chi))
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        ref.build_pinocchio_model(spec, payload=[0.1, 0.0, 0.0])
    with pytest.raises(ValueError, match=">= 0"):
        ref.build_pinocchio_model(spec, payload=[-0.1, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"chi must have shape"):
        ref.pin_mass_matrix(model, np.zeros(spec.nq + 1))
