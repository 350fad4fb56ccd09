"""Cross-check of the generated model against Pinocchio (docs/runtime-api.md).

For each model file (the benchmark and ``tests/models/*.toml``) the runtime
model produced by ``python -m derive`` is compared, at seeded random states
away from ``theta = +-pi/2``, with the independent Pinocchio chain of
``tests/pinocchio_ref.py``: inertia, Christoffel ``B``, gravity, bias, forward
and inverse dynamics and their derivatives, energies, end-effector pose,
Jacobians of eq. (3), generalized forces of eq. (9), and the payload variant.

Tolerance: norm-relative, ``||a - b|| <= 1e-9 max(1, ||b||)``.
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import pytest

import pinocchio_ref as ref
from amv_codegen.spec.model import ModelSpec, load_model_spec

REPO_ROOT = ref.REPO_ROOT
N_STATES = 100
RTOL = 1e-9
PAYLOAD_MASS = 0.2
PAYLOAD_COM = [0.01, 0.0, 0.02]


@dataclass
class Case:
    """A runtime model and its Pinocchio reference."""

    name: str
    spec: ModelSpec
    model: object  # amv_codegen Model (runtime)
    pin_model: pin.Model
    fid: int

    def states(self, seed: int, n: int = N_STATES):
        """``n`` seeded random ``(chi, dchi)`` pairs."""
        rng = np.random.default_rng(seed)
        return [ref.random_state(rng, self.spec) for _ in range(n)]


@pytest.fixture(scope="module", params=list(ref.MODEL_TOMLS), ids=list(ref.MODEL_TOMLS))
def case(request, tmp_path_factory) -> Case:
    """Derive (or, for the benchmark, load the bundled) model and build its Pinocchio twin."""
    from amv_codegen.runtime.model import load_model

    name = request.param
    toml = ref.MODEL_TOMLS[name]
    if name == "pelican_2dof":
        model = load_model()
    else:
        out = tmp_path_factory.mktemp(f"derive_{name}")
        subprocess.run([sys.executable, "-m", "derive", str(toml), "--out", str(out)], check=True, cwd=REPO_ROOT)
        # The serialized CasADi functions evaluate the same expression graphs as the
        # generated C (test_model_properties checks C == CasADi == SymPy to 1e-12 on the
        # benchmark); compiling every function of every test arm would cost minutes.
        model = load_model(out, backend="casadi")
    spec = load_model_spec(toml)
    pin_model, fid = ref.build_pinocchio_model(spec)
    return Case(name, spec, model, pin_model, fid)


def _close(actual, desired, what):
    ref.assert_close(actual, desired, RTOL, what)


def _scalar_close(actual, desired, what):
    a, b = float(actual), float(desired)
    assert abs(a - b) <= RTOL * max(1.0, abs(b)), f"{what}: {a!r} != {b!r}"


# --------------------------------------------------------------------------- metadata


def test_metadata(case):
    m, spec = case.model, case.spec
    assert m.name == spec.name
    assert m.nq == spec.nq == 6 + spec.n_joints
    assert m.n_joints == spec.n_joints
    for attr in ("name", "base", "joints", "links", "end_effector", "gravity"):
        assert getattr(m.spec, attr) == getattr(spec, attr), attr
    _scalar_close(m.total_mass, spec.total_mass, "total_mass")
    _scalar_close(m.gravity_accel, spec.gravity, "gravity_accel")
    np.testing.assert_array_equal(np.asarray(m.payload), np.zeros(4))


def test_wrong_shapes_raise(case):
    m, nq = case.model, case.spec.nq
    good = np.zeros(nq)
    bad = np.zeros(nq + 1)
    for call in (
        lambda: m.mass_matrix(bad),
        lambda: m.gravity(bad),
        lambda: m.bias(good, bad),
        lambda: m.forward_dynamics(good, good, bad),
        lambda: m.ee_pose(bad),
    ):
        with pytest.raises(ValueError, match=str(nq)):
            call()


# --------------------------------------------------------------------------- dynamics


def test_mass_matrix(case):
    for chi, _ in case.states(seed=101):
        A = case.model.mass_matrix(chi)
        assert A.shape == (case.spec.nq, case.spec.nq)
        _close(A, ref.pin_mass_matrix(case.pin_model, chi), "A vs crba")


def test_coriolis_matrix_is_christoffel(case):
    """B itself (not only B dchi) equals the Christoffel form; Pinocchio's C is that form here too."""
    for chi, dchi in case.states(seed=102):
        B = case.model.coriolis_matrix(chi, dchi)
        assert B.shape == (case.spec.nq, case.spec.nq)
        _close(B, ref.christoffel_coriolis_matrix(case.pin_model, chi, dchi), "B vs Christoffel")
        _close(B @ dchi, ref.pin_coriolis_matrix(case.pin_model, chi, dchi) @ dchi, "B dchi vs pin C dchi")


def test_bias(case):
    for chi, dchi in case.states(seed=103):
        expect = ref.pin_bias(case.pin_model, chi, dchi)
        _close(case.model.bias(chi, dchi), expect, "bias vs rnea(chi, dchi, 0)")
        _close(case.model.coriolis_matrix(chi, dchi) @ dchi + case.model.gravity(chi), expect, "B dchi + g vs rnea")


def test_gravity(case):
    for chi, _ in case.states(seed=104):
        g = case.model.gravity(chi)
        assert g.shape == (case.spec.nq,)
        _close(g, ref.pin_gravity(case.pin_model, chi), "g vs computeGeneralizedGravity")


def test_forward_dynamics(case):
    rng = np.random.default_rng(105)
    for chi, dchi in case.states(seed=105):
        u = 5.0 * rng.normal(size=case.spec.nq)
        dd = case.model.forward_dynamics(chi, dchi, u)
        assert dd.shape == (case.spec.nq,)
        _close(dd, ref.pin_aba(case.pin_model, chi, dchi, u), "forward_dynamics vs aba")


def test_inverse_dynamics(case):
    rng = np.random.default_rng(106)
    for chi, dchi in case.states(seed=106):
        ddchi = rng.normal(size=case.spec.nq)
        _close(case.model.inverse_dynamics(chi, dchi, ddchi), ref.pin_rnea(case.pin_model, chi, dchi, ddchi), "inverse_dynamics vs rnea")


def test_fd_derivatives(case):
    rng = np.random.default_rng(107)
    for chi, dchi in case.states(seed=107):
        u = 5.0 * rng.normal(size=case.spec.nq)
        got = case.model.fd_derivatives(chi, dchi, u)
        expect = ref.pin_aba_derivatives(case.pin_model, chi, dchi, u)
        assert len(got) == 3
        for a, b, what in zip(got, expect, ("d/dchi", "d/ddchi", "d/du")):
            assert a.shape == (case.spec.nq, case.spec.nq)
            _close(a, b, f"fd_derivatives {what} vs computeABADerivatives")


def test_energies(case):
    for chi, dchi in case.states(seed=108):
        _scalar_close(case.model.kinetic_energy(chi, dchi), ref.pin_kinetic_energy(case.pin_model, chi, dchi), "kinetic")
        _scalar_close(case.model.potential_energy(chi), ref.pin_potential_energy(case.pin_model, chi), "potential")


# --------------------------------------------------------------------------- kinematics


def test_ee_pose(case):
    for chi, _ in case.states(seed=109):
        p_e, R_e = case.model.ee_pose(chi)
        p_ref, R_ref = ref.pin_ee_pose(case.pin_model, case.fid, chi)
        assert p_e.shape == (3,) and R_e.shape == (3, 3)
        _close(p_e, p_ref, "p_e")
        _close(R_e, R_ref, "R_e")


def test_jacobians(case):
    """v_e = J_gamma dgamma + J_sigma dsigma: columns [0,1,2,3,6..] and [4,5] of the frame Jacobian."""
    n = case.spec.n_joints
    gamma_cols = [0, 1, 2, 3] + list(range(6, 6 + n))
    for chi, dchi in case.states(seed=110):
        J_gamma, J_sigma = case.model.jacobians(chi)
        assert J_gamma.shape == (6, 4 + n) and J_sigma.shape == (6, 2)
        J = ref.pin_ee_jacobian(case.pin_model, case.fid, chi)
        _close(J_gamma, J[:, gamma_cols], "J_gamma")
        _close(J_sigma, J[:, [4, 5]], "J_sigma")
        _close(J_gamma @ dchi[gamma_cols] + J_sigma @ dchi[4:6], J @ dchi, "v_e")


# --------------------------------------------------------------------------- inputs


def test_generalized_force_and_input_matrix(case):
    rng = np.random.default_rng(111)
    n = case.spec.n_joints
    for chi, _ in case.states(seed=111):
        thrust = rng.uniform(0.0, 40.0)
        nu = rng.normal(size=3)
        tau = rng.normal(size=n)
        expect = ref.pin_generalized_force(case.pin_model, chi, thrust, nu, tau)
        _close(case.model.generalized_force(chi, thrust, nu, tau), expect, "generalized_force (eq. 9)")
        G = case.model.input_matrix(chi)
        assert G.shape == (case.spec.nq, 4 + n)
        _close(G @ np.concatenate([[thrust], nu, tau]), expect, "input_matrix @ [thrust, nu, tau]")


def _commands(rng, n):
    return np.concatenate([[rng.uniform(0.0, 40.0)], rng.normal(size=3), rng.normal(size=n)])


def test_fd_commands(case):
    """The closed loop's plant kernel: ABA under the generalized force of eq. (9)."""
    rng = np.random.default_rng(112)
    n = case.spec.n_joints
    for chi, dchi in case.states(seed=112):
        c = _commands(rng, n)
        u = ref.pin_generalized_force(case.pin_model, chi, c[0], c[1:4], c[4:])
        _close(case.model.fd_commands(chi, dchi, c), ref.pin_aba(case.pin_model, chi, dchi, u), "fd_commands vs aba")


def test_fd_external_is_aba_with_a_base_wrench(case):
    """The wind/fault plant kernel: ABA with the external wrench given to Pinocchio on the base joint.

    Pinocchio takes ``fext`` in each joint's local frame; the roll joint's frame is B, so a
    body-frame force through B's origin and a body moment enter exactly as the model file's
    conventions say, independently of the closed form ``[R_b f_b; T^T R_b m_b; 0]``.
    """
    rng = np.random.default_rng(113)
    n = case.spec.n_joints
    jb = ref.base_joint_id(case.pin_model)
    for chi, dchi in case.states(seed=113):
        c = _commands(rng, n)
        w = rng.normal(scale=5.0, size=6)
        u = ref.pin_generalized_force(case.pin_model, chi, c[0], c[1:4], c[4:])
        fext = [pin.Force.Zero() for _ in range(case.pin_model.njoints)]
        fext[jb] = pin.Force(w[:3], w[3:])
        data = case.pin_model.createData()
        want = pin.aba(case.pin_model, data, chi, dchi, u, fext).copy()
        _close(case.model.fd_external(chi, dchi, c, w), want, "fd_external vs aba with fext on B")


def test_command_response(case):
    """``R c[0:3] + d`` is the forward dynamics under ``c``; ``R = A^-1 G[:, 0:3]`` column by column."""
    rng = np.random.default_rng(113)
    n, nq = case.spec.n_joints, case.spec.nq
    for chi, dchi in case.states(seed=113, n=30):
        c = _commands(rng, n)
        R, d = case.model.command_response(chi, dchi, c[3:])
        assert R.shape == (nq, 3) and d.shape == (nq,)
        u_rest = ref.pin_generalized_force(case.pin_model, chi, 0.0, [0.0, 0.0, c[3]], c[4:])
        _close(d, ref.pin_aba(case.pin_model, chi, dchi, u_rest), "command_response d vs aba(G [0, 0, 0, c_rest])")
        u = ref.pin_generalized_force(case.pin_model, chi, c[0], c[1:4], c[4:])
        _close(R @ c[:3] + d, ref.pin_aba(case.pin_model, chi, dchi, u), "command_response R c + d vs aba")
        A = ref.pin_mass_matrix(case.pin_model, chi)
        for j in range(3):
            e = np.eye(3)[j]
            g = ref.pin_generalized_force(case.pin_model, chi, e[0], [e[1], e[2], 0.0], np.zeros(n))
            _close(R[:, j], np.linalg.solve(A, g), f"command_response R[:, {j}] vs A^-1 G e_{j}")


def test_clik_kinematics(case):
    """The fused pose + Jacobian kernel of the controller equals the separate ones and Pinocchio."""
    for chi, _ in case.states(seed=114, n=30):
        p, R, Jg, Js = case.model.clik_kinematics(chi)
        p_ref, R_ref = ref.pin_ee_pose(case.pin_model, case.fid, chi)
        _close(p, p_ref, "clik_kinematics p_e")
        _close(R, R_ref, "clik_kinematics R_e")
        Jg2, Js2 = case.model.jacobians(chi)
        np.testing.assert_allclose(Jg, Jg2, rtol=0, atol=1e-14)
        np.testing.assert_allclose(Js, Js2, rtol=0, atol=1e-14)


# --------------------------------------------------------------------------- payload


@pytest.fixture(scope="module")
def payload_case(case) -> Case:
    """The runtime's ``with_payload`` model and Pinocchio with the same point mass."""
    model = case.model.with_payload(PAYLOAD_MASS, PAYLOAD_COM)
    pin_model, fid = ref.build_pinocchio_model(case.spec, payload=[PAYLOAD_MASS, *PAYLOAD_COM])
    return Case(case.name, case.spec, model, pin_model, fid)


def test_payload_metadata(case, payload_case):
    m = payload_case.model
    np.testing.assert_allclose(np.asarray(m.payload), [PAYLOAD_MASS, *PAYLOAD_COM], rtol=0, atol=0)
    _scalar_close(m.total_mass, case.spec.total_mass + PAYLOAD_MASS, "total_mass with payload")
    # the original model is not modified
    np.testing.assert_array_equal(np.asarray(case.model.payload), np.zeros(4))
    _scalar_close(case.model.total_mass, case.spec.total_mass, "total_mass without payload")


def test_payload_dynamics(payload_case):
    pc = payload_case
    rng = np.random.default_rng(112)
    for chi, dchi in pc.states(seed=112):
        u = 5.0 * rng.normal(size=pc.spec.nq)
        _close(pc.model.mass_matrix(chi), ref.pin_mass_matrix(pc.pin_model, chi), "A with payload")
        _close(pc.model.gravity(chi), ref.pin_gravity(pc.pin_model, chi), "g with payload")
        _close(pc.model.bias(chi, dchi), ref.pin_bias(pc.pin_model, chi, dchi), "bias with payload")
        _close(
            pc.model.coriolis_matrix(chi, dchi),
            ref.christoffel_coriolis_matrix(pc.pin_model, chi, dchi),
            "B with payload",
        )
        _close(pc.model.forward_dynamics(chi, dchi, u), ref.pin_aba(pc.pin_model, chi, dchi, u), "forward_dynamics with payload")
        c = _commands(rng, pc.spec.n_joints)
        uc = ref.pin_generalized_force(pc.pin_model, chi, c[0], c[1:4], c[4:])
        want = ref.pin_aba(pc.pin_model, chi, dchi, uc)
        _close(pc.model.fd_commands(chi, dchi, c), want, "fd_commands with payload")
        R, d = pc.model.command_response(chi, dchi, c[3:])
        _close(R @ c[:3] + d, want, "command_response with payload")
        for a, b in zip(pc.model.fd_derivatives(chi, dchi, u), ref.pin_aba_derivatives(pc.pin_model, chi, dchi, u)):
            _close(a, b, "fd_derivatives with payload")
        _scalar_close(pc.model.potential_energy(chi), ref.pin_potential_energy(pc.pin_model, chi), "potential with payload")
        _scalar_close(
            pc.model.kinetic_energy(chi, dchi), ref.pin_kinetic_energy(pc.pin_model, chi, dchi), "kinetic with payload"
        )


def test_payload_leaves_kinematics_unchanged(case, payload_case):
    for chi, _ in payload_case.states(seed=113, n=20):
        for a, b in zip(payload_case.model.ee_pose(chi), case.model.ee_pose(chi)):
            _close(a, b, "ee_pose with / without payload")
        for a, b in zip(payload_case.model.jacobians(chi), case.model.jacobians(chi)):
            _close(a, b, "jacobians with / without payload")
