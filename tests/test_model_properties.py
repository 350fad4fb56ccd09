"""Properties the theory promises, on the bundled benchmark (and one other arm).

Symmetry and positive definiteness of A, skew-symmetry of dA/dt - 2B, power
balance, energy conservation, Jacobians against finite differences, the
paper's end-effector offset, eq. (9), compiled C vs serialized CasADi vs SymPy.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from amv_codegen.runtime.model import load_model
from amv_codegen.runtime import compiled as compiled_mod
from amv_codegen.laws.rotations import T_euler, euler_zyx_to_matrix, matrix_to_euler_zyx, skew


def sp_xreplace(e, vals):
    """A SymPy number or expression with the placeholders in ``vals`` replaced."""
    import sympy as sp

    return sp.sympify(e).xreplace(vals)

N_STATES = 100


def random_states(model, seed, n=N_STATES):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        chi = rng.uniform(-np.pi, np.pi, model.nq)
        chi[:3] = rng.normal(0.0, 2.0, 3)
        chi[4] = rng.uniform(-1.2, 1.2)  # away from the ZYX singularity theta = +-pi/2
        yield chi, rng.normal(0.0, 1.0, model.nq), rng.normal(0.0, 5.0, model.nq)


def rk4(f, x, dt):
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_mass_matrix_symmetric_positive_definite(model):
    for chi, _, _ in random_states(model, 1):
        A = model.mass_matrix(chi)
        assert A.shape == (model.nq, model.nq)
        assert np.allclose(A, A.T, rtol=0, atol=1e-14)
        assert np.linalg.eigvalsh(A)[0] > 1e-6
        assert np.allclose(A[:3, :3], model.total_mass * np.eye(3), rtol=0, atol=1e-14)


def test_mass_matrix_rate_is_the_directional_derivative(model):
    h = 1e-6
    for chi, dchi, _ in random_states(model, 2, 20):
        fd = (model.mass_matrix(chi + h * dchi) - model.mass_matrix(chi - h * dchi)) / (2 * h)
        assert np.abs(fd - model.mass_matrix_rate(chi, dchi)).max() < 1e-8


def test_adot_minus_2b_is_skew_symmetric(model):
    for chi, dchi, _ in random_states(model, 3):
        N = model.mass_matrix_rate(chi, dchi) - 2.0 * model.coriolis_matrix(chi, dchi)
        assert np.abs(N + N.T).max() < 1e-12 * max(1.0, np.abs(N).max())


def test_coriolis_is_linear_in_velocity_and_bias_consistent(model):
    for chi, dchi, _ in random_states(model, 4, 20):
        B1 = model.coriolis_matrix(chi, dchi)
        B2 = model.coriolis_matrix(chi, 2.0 * dchi)
        assert np.allclose(B2, 2.0 * B1, rtol=1e-12, atol=1e-13)
        h = model.bias(chi, dchi)
        assert np.allclose(h, B1 @ dchi + model.gravity(chi), rtol=1e-12, atol=1e-12)


def test_gravity_is_gradient_of_potential(model):
    h = 1e-6
    for chi, _, _ in random_states(model, 5, 20):
        grad = np.array(
            [(model.potential_energy(chi + h * e) - model.potential_energy(chi - h * e)) / (2 * h) for e in np.eye(model.nq)]
        )
        assert np.allclose(grad, model.gravity(chi), rtol=0, atol=1e-7)


def test_forward_and_inverse_dynamics_are_inverse(model):
    for chi, dchi, u in random_states(model, 6):
        dd = model.forward_dynamics(chi, dchi, u)
        assert np.allclose(model.mass_matrix(chi) @ dd + model.bias(chi, dchi), u, rtol=1e-12, atol=1e-11)
        assert np.allclose(model.inverse_dynamics(chi, dchi, dd), u, rtol=1e-12, atol=1e-11)


def test_power_balance(model):
    """dE/dt = dchi . u along the forced motion (central difference of E over an RK4 step)."""
    nq = model.nq
    for chi, dchi, u in random_states(model, 7, 10):
        f = lambda x: np.concatenate([x[nq:], model.forward_dynamics(x[:nq], x[nq:], u)])
        x0 = np.concatenate([chi, dchi])
        dt = 1e-4
        xp, xm = rk4(f, x0, dt), rk4(f, x0, -dt)
        E = lambda x: sum(model.energy(x[:nq], x[nq:]))
        dEdt = (E(xp) - E(xm)) / (2 * dt)
        assert abs(dEdt - dchi @ u) < 1e-6 * max(1.0, abs(dchi @ u))


def test_energy_is_conserved_without_forces(model):
    """Gravity-only motion (u = 0) for 1 s under RK4 at 1 ms: the total energy is constant."""
    nq = model.nq
    rng = np.random.default_rng(8)
    x = np.concatenate([np.r_[0, 0, 2.0, 0.3, 0.2, -0.1, 0.5, -0.4], rng.normal(0, 0.5, nq)])
    zero = np.zeros(nq)
    f = lambda x: np.concatenate([x[nq:], model.forward_dynamics(x[:nq], x[nq:], zero)])
    E0 = sum(model.energy(x[:nq], x[nq:]))
    Es, Vs = [], []
    for _ in range(1000):
        x = rk4(f, x, 1e-3)
        T, V = model.energy(x[:nq], x[nq:])
        Es.append(T + V)
        Vs.append(V)
    scale = abs(E0) + model.total_mass * model.gravity_accel * 1.0
    assert np.abs(np.array(Es) - E0).max() < 1e-8 * scale
    # and it is not trivially conserved: the vehicle falls, potential energy turns into kinetic
    assert np.ptp(Vs) > 0.1 * model.total_mass * model.gravity_accel
    assert abs(x[2] - 2.0) > 0.1


def test_ee_pose_at_zero_joint_angles_is_the_papers_offset(model):
    rng = np.random.default_rng(9)
    for _ in range(20):
        chi = np.zeros(model.nq)
        chi[:3] = rng.normal(0, 1, 3)
        chi[3:6] = rng.uniform(-1.0, 1.0, 3)
        p, R = model.ee_pose(chi)
        R_b = euler_zyx_to_matrix(chi[3:6])
        assert np.allclose(p, chi[:3] + R_b @ [0.27587, 0.0, -0.1184], atol=1e-14)
        assert np.allclose(R, R_b, atol=1e-15)


def test_jacobians_against_finite_differences(model):
    h = 1e-6
    for chi, dchi, _ in random_states(model, 10, 30):
        Jg, Js = model.jacobians(chi)
        assert Jg.shape == (6, 4 + model.n_joints) and Js.shape == (6, 2)
        gamma_dot = np.r_[dchi[:4], dchi[6:]]
        sigma_dot = dchi[4:6]
        v_e = Jg @ gamma_dot + Js @ sigma_dot
        (pp, Rp), (pm, Rm) = model.ee_pose(chi + h * dchi), model.ee_pose(chi - h * dchi)
        dp = (pp - pm) / (2 * h)
        _, R = model.ee_pose(chi)
        W = (Rp - Rm) / (2 * h) @ R.T
        omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
        assert np.allclose(v_e[:3], dp, atol=1e-8)
        assert np.allclose(v_e[3:], omega, atol=1e-8)


def test_base_and_arm_jacobians_of_eq4(model):
    for chi, _, _ in random_states(model, 11, 10):
        Jb, Jeb = model.base_jacobians(chi)
        p_e, _ = model.ee_pose(chi)
        r = p_e - chi[:3]
        assert np.allclose(Jb[:3, 3:], -skew(r), atol=1e-14)
        assert np.allclose(Jb[:3, :3], np.eye(3)) and np.allclose(Jb[3:, 3:], np.eye(3))
        Jg, _ = model.jacobians(chi)
        assert np.allclose(Jg[:, 4:], Jeb, atol=1e-15)


def test_generalized_force_is_eq9(model):
    rng = np.random.default_rng(12)
    for chi, _, _ in random_states(model, 13, 20):
        thrust, nu, tau = rng.uniform(0, 30), rng.normal(0, 1, 3), rng.normal(0, 1, model.n_joints)
        R_b, T = euler_zyx_to_matrix(chi[3:6]), T_euler(chi[3:6])
        expected = np.r_[R_b @ [0, 0, thrust], T.T @ R_b @ nu, tau]
        assert np.allclose(model.generalized_force(chi, thrust, nu, tau), expected, atol=1e-13)
        G = model.input_matrix(chi)
        assert np.allclose(G @ np.r_[thrust, nu, tau], expected, atol=1e-13)


def test_payload_changes_mass_and_gravity(model):
    heavy = model.with_payload(0.3, [0.02, 0.0, 0.0])
    chi = np.r_[0, 0, 2.0, 0, 0, 0, 0, 0]
    assert heavy.total_mass == pytest.approx(model.total_mass + 0.3)
    assert np.allclose(heavy.mass_matrix(chi)[:3, :3], heavy.total_mass * np.eye(3))
    g0, g1 = model.gravity(chi), heavy.gravity(chi)
    assert g1[2] - g0[2] == pytest.approx(0.3 * model.gravity_accel)
    # the payload hangs 0.12 m ahead of the shoulder: extra shoulder moment m g x
    p_e, _ = model.ee_pose(chi)
    lever = p_e[0] + 0.02 - chi[0]
    assert g1[4] - g0[4] == pytest.approx(-0.3 * model.gravity_accel * lever, rel=1e-12)
    assert g1[6] - g0[6] == pytest.approx(-0.3 * model.gravity_accel * (lever - 0.0), rel=1e-12)
    with pytest.raises(ValueError, match="payload mass"):
        model.with_payload(-1.0)


def test_wrong_shapes_raise_value_error(model):
    nq = model.nq
    with pytest.raises(ValueError, match=rf"chi must have shape \({nq},\)"):
        model.mass_matrix(np.zeros(nq + 1))
    with pytest.raises(ValueError, match=rf"dchi must have shape \({nq},\)"):
        model.forward_dynamics(np.zeros(nq), np.zeros(3), np.zeros(nq))
    with pytest.raises(ValueError, match=r"body_moment must have shape \(3,\)"):
        model.generalized_force(np.zeros(nq), 1.0, np.zeros(2), np.zeros(model.n_joints))
    with pytest.raises(ValueError, match=r"joint_torque must have shape \(2,\)"):
        model.generalized_force(np.zeros(nq), 1.0, np.zeros(3), np.zeros(5))


def test_body_rate_matrix_closed_form(model):
    """derive/ writes W = R_b^T T in closed form; check that form, and the identity it relies on."""
    import math

    from derive.kinematics import body_rate_matrix
    from derive.vehicle import build_vehicle

    v = build_vehicle(model.spec)
    W_sym = body_rate_matrix(v)
    rng = np.random.default_rng(14)
    for _ in range(20):
        psi, th, ph = rng.uniform(-3, 3), rng.uniform(-1.2, 1.2), rng.uniform(-3, 3)
        W = euler_zyx_to_matrix([psi, th, ph]).T @ T_euler([psi, th, ph])
        closed = np.array(
            [[-np.sin(th), 0, 1], [np.cos(th) * np.sin(ph), np.cos(ph), 0], [np.cos(th) * np.cos(ph), -np.sin(ph), 0]]
        )
        assert np.allclose(W, closed, atol=1e-15)
        vals = {}
        for a, x in zip(v.angles, (psi, th, ph)):
            s, c = v.sc[a]
            vals[s], vals[c] = math.sin(x), math.cos(x)
        derived = np.array([[float(sp_xreplace(e, vals)) for e in row] for row in W_sym])
        assert np.allclose(derived, W, atol=1e-15)
        assert np.allclose(matrix_to_euler_zyx(euler_zyx_to_matrix([psi, th, ph])), [psi, th, ph], atol=1e-12)


def test_compiled_c_matches_serialized_casadi_and_sympy(model):
    """Three evaluations of the same model: C (ctypes), CasADi's VM, SymPy in 30-digit floats."""
    from derive.dynamics import bias_forces, gravity_vector, mass_matrix
    from derive.kinematics import ee_pose
    from derive.vehicle import build_vehicle

    cas = load_model(backend="casadi")
    v = build_vehicle(model.spec)
    A_s, h_s, g_s = mass_matrix(v), bias_forces(v), gravity_vector(v)
    p_s, R_s = ee_pose(v)
    wanted = [e for row in A_s for e in row] + h_s + g_s + p_s + [e for row in R_s for e in row]
    rng = np.random.default_rng(15)
    for chi, dchi, u in random_states(model, 16, 3):
        payload = np.r_[0.1, rng.normal(0, 0.02, 3)]
        mc, mv = model.with_payload(payload[0], payload[1:]), cas.with_payload(payload[0], payload[1:])
        vals = dict(zip(v.chi, chi)) | dict(zip(v.dchi, dchi)) | dict(zip(v.payload, payload))
        ref = np.array(v.prog.evaluate(vals, wanted))
        nq = model.nq
        k = nq * nq
        got_c = np.concatenate([mc.mass_matrix(chi).ravel(), mc.bias(chi, dchi), mc.gravity(chi), *[x.ravel() for x in mc.ee_pose(chi)]])
        got_v = np.concatenate([mv.mass_matrix(chi).ravel(), mv.bias(chi, dchi), mv.gravity(chi), *[x.ravel() for x in mv.ee_pose(chi)]])
        assert np.abs(got_c - got_v).max() <= 1e-12 * max(1.0, np.abs(got_v).max())
        assert np.abs(got_c - ref).max() <= 1e-12 * max(1.0, np.abs(ref).max()), np.abs(got_c - ref)[:k].max()
        for name in ("forward_dynamics", "inverse_dynamics"):
            a, b = getattr(mc, name)(chi, dchi, u), getattr(mv, name)(chi, dchi, u)
            assert np.abs(a - b).max() <= 1e-12 * max(1.0, np.abs(b).max())
        for a, b in zip(mc.fd_derivatives(chi, dchi, u), mv.fd_derivatives(chi, dchi, u)):
            assert np.abs(a - b).max() <= 1e-11 * max(1.0, np.abs(b).max())


def test_fd_derivatives_match_finite_differences(model):
    h = 1e-6
    for chi, dchi, u in random_states(model, 17, 5):
        dx, dv, du = model.fd_derivatives(chi, dchi, u)
        for J, which in ((dx, 0), (dv, 1), (du, 2)):
            for k in range(model.nq):
                e = np.zeros(model.nq)
                e[k] = h
                args_p = [chi, dchi, u]
                args_m = [chi, dchi, u]
                args_p[which] = args_p[which] + e
                args_m[which] = args_m[which] - e
                col = (model.forward_dynamics(*args_p) - model.forward_dynamics(*args_m)) / (2 * h)
                scale = max(1.0, np.abs(model.forward_dynamics(chi, dchi, u)).max())
                assert np.allclose(J[:, k], col, rtol=1e-5, atol=2e-10 * scale / h), (which, k)


def test_falls_back_to_casadi_without_compiler(monkeypatch):
    chi = np.r_[0, 0, 2.0, 0.1, 0.2, 0.3, 0.4, 0.5]
    compiled_A = load_model(backend="c").mass_matrix(chi)  # before the compiler disappears
    monkeypatch.setattr(compiled_mod, "find_compiler", lambda: None)
    import amv_codegen.runtime.model as model_mod

    monkeypatch.setattr(model_mod, "find_compiler", lambda: None)
    monkeypatch.setattr(compiled_mod, "_warned", False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m1 = load_model()
        m2 = load_model()
    assert sum("no C compiler" in str(w.message) for w in caught) == 1
    assert np.allclose(m1.mass_matrix(chi), compiled_A, atol=1e-14)
    m2.mass_matrix(chi)
    assert type(m2._f["mass_matrix"]).__name__ == "CasadiFunction"
