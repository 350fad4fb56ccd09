"""The free-flyer model (``model.freeflyer``, the ``ff_*`` kernels) against Pinocchio with a FreeFlyer root.

For every bundled model (generated C) and the variant arms of the ZYX cross-checks
(``tests/models``: prismatic, offset centres of mass, 7 joints, no arm; CasADi backend),
at 1,000 seeded random states with attitudes uniform on SO(3) (and the upside-down, pitch
+-90 deg and negative-``qw`` attitudes named below), the runtime's free flyer equals
Pinocchio's ``JointModelFreeFlyer`` chain built independently from the model file
(``pinocchio_ref.build_pinocchio_model(..., freeflyer=True)``): ``crba``,
``nonLinearEffects``, ``computeGeneralizedGravity``, ``aba`` (under a generalized force,
the actuator commands, an external base wrench), the end-effector placement and frame
Jacobian (LOCAL_WORLD_ALIGNED), ``integrate`` / ``difference``, the kinetic and potential
energy and the momentum (``computeCentroidalMomentum``); also with a payload and with the
inertial parameters of a ``--parametric-inertia`` model.

Tolerance: norm-relative, ``||a - b|| <= 1e-10 max(1, ||b||)``.
"""

from __future__ import annotations

import dataclasses
import tomllib

import numpy as np
import pinocchio as pin
import pytest

import pinocchio_ref as ref
from amv_codegen.laws.rotations import T_euler, euler_zyx_to_matrix
from amv_codegen.runtime.freeflyer import difference, integrate, quaternion_to_matrix
from amv_codegen.spec.model import ModelFileError, parse_model_spec

RTOL = 1e-10
N_STATES = 1000
PAYLOAD = [0.2, 0.01, -0.005, 0.02]  # kg, m (end-effector frame)

#: model name -> the conftest fixture that loads it, or None for tests/models/<name>.toml
MODELS = {"pelican_2dof": "model", "pelican_2dof_quadx": "quadx", "borinot": "borinot",
          **{name: None for name in ref.TEST_MODEL_NAMES}}

#: Attitudes every state set starts with ([qx, qy, qz, qw]): level, upside down (roll pi and pitch pi),
#: pitch +-90 deg (the ZYX singularity), yaw pi, and a quaternion with qw < 0.
SPECIAL_ATTITUDES = np.array([
    [0.0, 0.0, 0.0, 1.0],
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, np.sqrt(0.5), 0.0, np.sqrt(0.5)],
    [0.0, -np.sqrt(0.5), 0.0, np.sqrt(0.5)],
    [0.0, 0.0, 1.0, 0.0],
    [0.5, -0.5, 0.5, -0.5],
])

_PIN: dict = {}


def _load(request, name: str):
    fixture = MODELS[name]
    if fixture is None:
        return request.getfixturevalue("derived_test_model")(name)
    return request.getfixturevalue(fixture)


def _pinocchio(spec, payload=None):
    """Pinocchio's FreeFlyer-rooted twin of ``spec`` (cached by model name and payload) and its data."""
    key = (spec.name, None if payload is None else tuple(payload))
    if key not in _PIN:
        model, fid = ref.build_pinocchio_model(spec, payload=payload, freeflyer=True)
        _PIN[key] = (model, model.createData(), fid)
    return _PIN[key]


def _states(seed: int, spec, n: int = N_STATES):
    """``n`` seeded ``(q, v)``: the special attitudes first, then quaternions uniform on SO(3) (normalised Gaussians).

    Positions uniform in +-2 m, revolute joints in +-pi, prismatic in +-0.2 m; ``v`` normal, standard deviation
    1 or 5 (every other state).
    """
    rng = np.random.default_rng(seed)
    quats = rng.normal(size=(n, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    k = min(n, len(SPECIAL_ATTITUDES))
    quats[:k] = SPECIAL_ATTITUDES[:k]
    out = []
    for k in range(n):
        joints = [rng.uniform(-ref.PRISMATIC_MAX, ref.PRISMATIC_MAX) if j.type == "prismatic" else rng.uniform(-np.pi, np.pi)
                  for j in spec.joints]
        q = np.concatenate((rng.uniform(-2.0, 2.0, 3), quats[k], joints))
        v = rng.normal(size=6 + spec.n_joints) * (5.0 if k % 2 else 1.0)
        out.append((q, v))
    return out


def _close(actual, desired, what):
    ref.assert_close(actual, desired, RTOL, what)


def _scalar_close(actual, desired, what):
    a, b = float(actual), float(desired)
    assert abs(a - b) <= RTOL * max(1.0, abs(b)), f"{what}: {a!r} != {b!r}"


def _crba(pm, pd, q):
    M = pin.crba(pm, pd, q)
    return np.triu(M) + np.triu(M, 1).T


def _check_dynamics(ff, pm, pd, states, rng, tag):
    """M, h, g and the three forward dynamics of ``ff`` against Pinocchio at ``states``."""
    n = ff.n_joints
    for q, v in states:
        _close(ff.mass_matrix(q), _crba(pm, pd, q), f"{tag} M (crba) at q={q}")
        _close(ff.bias(q, v), pin.nonLinearEffects(pm, pd, q, v), f"{tag} h (nonLinearEffects) at q={q}")
        _close(ff.gravity(q), pin.computeGeneralizedGravity(pm, pd, q), f"{tag} g (computeGeneralizedGravity) at q={q}")
        u = 5.0 * rng.normal(size=6 + n)
        _close(ff.forward_dynamics(q, v, u), pin.aba(pm, pd, q, v, u), f"{tag} dv (aba) at q={q}")
        c = np.concatenate(([rng.uniform(0.0, 40.0)], rng.normal(size=3 + n)))
        u_c = np.concatenate(([0.0, 0.0, c[0]], c[1:]))  # the ideal wrench: thrust along +z_B, body moments, joint torques
        _close(ff.fd_commands(q, v, c), pin.aba(pm, pd, q, v, u_c), f"{tag} fd_commands at q={q}")
        w = 3.0 * rng.normal(size=6)
        _close(ff.fd_external(q, v, c, w), pin.aba(pm, pd, q, v, u_c + np.concatenate((w, np.zeros(n)))),
               f"{tag} fd_external at q={q}")


@pytest.mark.parametrize("name", list(MODELS))
def test_dynamics_equal_pinocchio_freeflyer_at_1000_states(request, name):
    m = _load(request, name)
    assert m.actuator.kind == "ideal"  # fd_commands' reference below is the ideal wrench
    pm, pd, _ = _pinocchio(m.spec)
    _check_dynamics(m.freeflyer, pm, pd, _states(250, m.spec), np.random.default_rng(251), name)


@pytest.mark.parametrize("name", list(MODELS))
def test_ee_pose_and_jacobian_equal_pinocchio_frame_placement(request, name):
    m = _load(request, name)
    ff = m.freeflyer
    pm, pd, fid = _pinocchio(m.spec)
    for q, _ in _states(260, m.spec):
        pin.framesForwardKinematics(pm, pd, q)
        X = pd.oMf[fid]
        p, R = ff.ee_pose(q)
        _close(p, X.translation, f"{name} p_e at q={q}")
        _close(R, X.rotation, f"{name} R_e at q={q}")
        J = pin.computeFrameJacobian(pm, pd, q, fid, pin.LOCAL_WORLD_ALIGNED)
        _close(ff.jacobians(q), J, f"{name} J (LOCAL_WORLD_ALIGNED) at q={q}")


@pytest.mark.parametrize("name", list(MODELS))
def test_integrate_and_difference_equal_pinocchio(request, name):
    m = _load(request, name)
    ff = m.freeflyer
    pm, _, _ = _pinocchio(m.spec)
    rng = np.random.default_rng(270)
    states = _states(270, m.spec)
    for k, (q, v) in enumerate(states):
        dt = [1e-3, 0.05, 0.7][k % 3]  # tiny steps take the series branch of the exponential
        q1 = ff.integrate(q, v, dt)
        want = pin.integrate(pm, q, v * dt)
        _close(q1, want, f"{name} integrate at q={q}, v={v}, dt={dt}")
        assert abs(np.linalg.norm(q1[3:7]) - 1.0) < 1e-14
        back = ff.difference(q, q1)
        if np.linalg.norm(v[3:6] * dt) < 3.0:  # difference takes the short way round (angle <= pi)
            _close(back, v * dt, f"{name} difference(q, integrate(q, v dt)) at q={q}")
        again = ff.integrate(q, back)
        _close(again[:3], q1[:3], f"{name} integrate(q, difference(q, q1)) position")
        _close(quaternion_to_matrix(again[3:7]), quaternion_to_matrix(q1[3:7]), f"{name} integrate(q, difference(q, q1)) attitude")
        other = states[(k + 1) % len(states)][0]
        _close(ff.difference(q, other), pin.difference(pm, q, other), f"{name} difference at q={q}")
    # a rotation below the series threshold, both ways
    q, v = states[0][0], 1e-7 * rng.normal(size=ff.nv)
    _close(integrate(q, v), pin.integrate(pm, q, v), "integrate of a tiny twist")
    _close(difference(q, pin.integrate(pm, q, v)), v, "difference of a tiny twist")


@pytest.mark.parametrize("name", list(MODELS))
def test_energy_and_momentum_equal_pinocchio(request, name):
    m = _load(request, name)
    ff = m.freeflyer
    pm, pd, _ = _pinocchio(m.spec)
    for q, v in _states(280, m.spec):
        _scalar_close(ff.kinetic_energy(q, v), pin.computeKineticEnergy(pm, pd, q, v), f"{name} kinetic energy at q={q}")
        _scalar_close(ff.potential_energy(q), pin.computePotentialEnergy(pm, pd, q), f"{name} potential energy at q={q}")
        hg = pin.computeCentroidalMomentum(pm, pd, q, v)  # about the centre of mass, world axes
        P = hg.linear
        L_origin = hg.angular + np.cross(pd.com[0], P)
        _close(ff.momentum(q, v), np.concatenate((P, L_origin)), f"{name} momentum at q={q}")


@pytest.mark.parametrize("name", list(MODELS))
def test_payload_dynamics_equal_pinocchio(request, name):
    m = _load(request, name).with_payload(PAYLOAD[0], PAYLOAD[1:])
    pm, pd, fid = _pinocchio(m.spec, payload=PAYLOAD)
    states = _states(290, m.spec, n=200)
    _check_dynamics(m.freeflyer, pm, pd, states, np.random.default_rng(291), f"{name} with payload")
    for q, v in states[:50]:
        _scalar_close(m.freeflyer.kinetic_energy(q, v), pin.computeKineticEnergy(pm, pd, q, v), f"{name} T with payload")
        _scalar_close(m.freeflyer.potential_energy(q), pin.computePotentialEnergy(pm, pd, q), f"{name} V with payload")


def test_parametric_inertia_dynamics_equal_pinocchio(parametric_model):
    """The ``--parametric-inertia`` benchmark with perturbed inertial parameters: its free flyer is Pinocchio's of those."""
    rng = np.random.default_rng(300)
    spec = parametric_model.spec
    base = dataclasses.replace(spec.base, mass=spec.base.mass * 1.3,
                               inertia=tuple(np.array(spec.base.inertia) * [1.2, 0.9, 1.1, 0, 0, 0] + [0, 0, 0, 1e-4, -2e-4, 5e-5]))
    links = tuple(dataclasses.replace(l, mass=l.mass * rng.uniform(0.7, 1.4), com=tuple(np.array(l.com) + rng.normal(0, 0.01, 3)),
                                      inertia=tuple(np.array(l.inertia) * rng.uniform(0.8, 1.2)))
                  for l in spec.links)
    perturbed = dataclasses.replace(spec, base=base, links=links)
    params = [base.mass, *base.inertia]
    for l in links:
        params += [l.mass, *l.com, *l.inertia]
    m = parametric_model.with_inertial(params)
    pm, fid = ref.build_pinocchio_model(perturbed, freeflyer=True)
    pd = pm.createData()
    _check_dynamics(m.freeflyer, pm, pd, _states(301, spec, n=200), np.random.default_rng(302), "parametric inertia")
    # the unperturbed model differs: the parameters reach the kernels
    q, v = _states(303, spec, n=10)[-1]
    assert np.abs(parametric_model.freeflyer.mass_matrix(q) - m.freeflyer.mass_matrix(q)).max() > 1e-3


def test_dimensions_and_generalized_force(model):
    ff = model.freeflyer
    n = model.n_joints
    assert (ff.nq, ff.nv) == (7 + n, 6 + n)
    q = ff.neutral()
    np.testing.assert_array_equal(q[3:7], [0.0, 0.0, 0.0, 1.0])
    u = ff.generalized_force(q, 12.0, [0.1, -0.2, 0.3], [0.4, -0.5])
    np.testing.assert_array_equal(u, [0.0, 0.0, 12.0, 0.1, -0.2, 0.3, 0.4, -0.5])
    rng = np.random.default_rng(310)
    for q, v in _states(311, model.spec, n=20):
        c = rng.normal(size=4 + n)
        _close(ff.fd_commands(q, v, c), ff.forward_dynamics(q, v, ff.generalized_force(q, c[0], c[1:4], c[4:])),
               "fd_commands = forward_dynamics(generalized_force)")
        # q and -q are one attitude
        flipped = q.copy()
        flipped[3:7] *= -1.0
        _close(ff.bias(flipped, v), ff.bias(q, v), "bias at -quaternion")
        for a, b in zip(ff.ee_pose(flipped), ff.ee_pose(q)):
            _close(a, b, "ee_pose at -quaternion")


def test_freeflyer_agrees_with_the_zyx_model_at_the_same_state(model):
    """Away from pitch +-90 deg, the same vehicle state in both coordinates has one end-effector pose and one energy."""
    ff = model.freeflyer
    rng = np.random.default_rng(320)
    for _ in range(50):
        chi, dchi = ref.random_state(rng, model.spec)
        R = euler_zyx_to_matrix(chi[3:6])
        quat = pin.Quaternion(R).coeffs()  # [x, y, z, w]
        q = np.concatenate((chi[:3], quat, chi[6:]))
        np.testing.assert_allclose(quaternion_to_matrix(quat), R, atol=1e-14)
        # the body twist of the ZYX rates: v^B = R^T dp, omega^B = R^T T(phi) dphi (eq. (6))
        v = np.concatenate((R.T @ dchi[:3], R.T @ (T_euler(chi[3:6]) @ dchi[3:6]), dchi[6:]))
        for a, b in zip(ff.ee_pose(q), model.ee_pose(chi)):
            _close(a, b, "EE pose, free flyer vs ZYX")
        _scalar_close(ff.kinetic_energy(q, v), model.kinetic_energy(chi, dchi), "kinetic energy, free flyer vs ZYX")
        _scalar_close(ff.potential_energy(q), model.potential_energy(chi), "potential energy, free flyer vs ZYX")


def test_non_unit_quaternion_and_wrong_shapes_are_refused(model):
    ff = model.freeflyer
    q = ff.neutral()
    bad = q.copy()
    bad[6] = 1.1
    with pytest.raises(ValueError, match="unit quaternion"):
        ff.mass_matrix(bad)
    with pytest.raises(ValueError, match=r"q must have shape \(9,\)"):
        ff.ee_pose(q[:8])
    with pytest.raises(ValueError, match=r"v must have shape \(8,\)"):
        ff.bias(q, np.zeros(7))
    with pytest.raises(ValueError, match=r"w_ext must have shape \(6,\)"):
        ff.fd_external(q, np.zeros(8), np.zeros(6), np.zeros(5))


_MINIMAL = '''
[base]
mass = 1.0
inertia = [0.01, 0.01, 0.02]
{extra}
[end_effector]
parent = "base"
'''


def test_base_coordinates_field_defaults_to_zyx_and_accepts_freeflyer():
    spec = parse_model_spec(tomllib.loads(_MINIMAL.format(extra="")), source="m.toml")
    assert spec.base.coordinates == "zyx"
    spec = parse_model_spec(tomllib.loads(_MINIMAL.format(extra='coordinates = "freeflyer"')), source="m.toml")
    assert spec.base.coordinates == "freeflyer"


@pytest.mark.parametrize("value", ['"euler"', "3", '"FreeFlyer"'])
def test_bad_base_coordinates_is_refused_naming_file_field_and_value(value):
    with pytest.raises(ModelFileError) as exc:
        parse_model_spec(tomllib.loads(_MINIMAL.format(extra=f"coordinates = {value}")), source="m.toml")
    msg = str(exc.value)
    assert "m.toml" in msg and "base.coordinates" in msg and value.strip('"') in msg, msg
    assert "\n" not in msg


def _borinot_with_base(tmp_path, base_table: str):
    text = (ref.REPO_ROOT / "src" / "amv_codegen" / "models" / "borinot.toml").read_text()
    urdf = ref.REPO_ROOT / "src" / "amv_codegen" / "models" / "borinot" / "borinot_flying_arm_2.urdf"
    text = text.replace('urdf = "borinot/borinot_flying_arm_2.urdf"', f'urdf = "{urdf}"') + "\n" + base_table
    path = tmp_path / "borinot_ff.toml"
    path.write_text(text)
    return path


def test_urdf_model_keeps_base_coordinates_through_the_importer(tmp_path):
    from derive.urdf import load_source

    spec, resolved = load_source(_borinot_with_base(tmp_path, '[base]\ncoordinates = "freeflyer"\n'))
    assert spec.base.coordinates == "freeflyer"
    assert 'coordinates = "freeflyer"' in resolved  # the generated model.toml says it too
    spec, _ = load_source(ref.REPO_ROOT / "src" / "amv_codegen" / "models" / "borinot.toml")
    assert spec.base.coordinates == "zyx"


def test_urdf_model_refuses_base_inertia_beside_the_urdf(tmp_path):
    from derive.urdf import load_source

    with pytest.raises(ModelFileError, match="base"):
        load_source(_borinot_with_base(tmp_path, '[base]\ncoordinates = "freeflyer"\nmass = 2.0\n'))


def test_rotor_wrench_is_the_zyx_generalized_force_in_body_coordinates(quadx):
    """``u_chi = Lambda^T u_ff``, ``Lambda = blockdiag(R_b^T, W, I)``: the ZYX model's rotor force and the free flyer's agree."""
    ff = quadx.freeflyer
    rng = np.random.default_rng(330)
    for _ in range(20):
        chi, _ = ref.random_state(rng, quadx.spec)
        R = euler_zyx_to_matrix(chi[3:6])
        q = np.concatenate((chi[:3], pin.Quaternion(R).coeffs(), chi[6:]))
        f = rng.uniform(0.0, 8.0, quadx.rotor_count)
        tau = rng.normal(size=quadx.n_joints)
        u_ff = ff.rotor_generalized_force(q, f, tau)
        _close(u_ff[:6], quadx.rotor_wrench_matrix() @ f, "the rotors' body wrench")
        W_body = R.T @ T_euler(chi[3:6])  # omega^B = W dphi
        u_chi = np.concatenate((R @ u_ff[:3], W_body.T @ u_ff[3:6], u_ff[6:]))
        _close(u_chi, quadx.rotor_generalized_force(chi, f, tau), "Lambda^T u_ff vs the ZYX rotor generalized force")
