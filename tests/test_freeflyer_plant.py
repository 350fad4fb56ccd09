"""The free-flyer plant (issue 25): C and Python agree, it flies the paper's scenario as the ZYX plant does, and
a torque-free tumble conserves energy and momentum and matches the same scheme written with Pinocchio."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from amv_codegen import sim
from amv_codegen.laws import rotations as rot
from amv_codegen.spec.integrators import INTEGRATORS
from amv_codegen.spec.scenario import Scenario
from amv_codegen.spec.validate import ConfigError
from pinocchio_ref import _arm_joint_model, _se3, inertia_matrix


@pytest.mark.parametrize("integrator", ["rk4", "euler", "semi_implicit_euler"])
def test_c_rollout_equals_python_loop_on_the_freeflyer_base(model, integrator):
    scn = Scenario(duration=1.0, base_quaternion0=tuple(rot.matrix_to_quaternion(rot.euler_zyx_to_matrix([0.3, 0.2, -0.25]))),
                   dchi0=(0.1, -0.2, 0.05, 0.3, -0.2, 0.1, 0.2, -0.1), integrator=integrator)
    c = sim.run(scn, model=model, coordinates="freeflyer", backend="c")
    p = sim.run(scn, model=model, coordinates="freeflyer", backend="python")
    assert c.status == p.status == "ok" and c.coordinates == p.coordinates == "freeflyer"
    np.testing.assert_allclose(c.q, p.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.v, p.v, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.chi, p.chi, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.ee_pos, p.ee_pos, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.thrust, p.thrust, rtol=0, atol=1e-10)
    assert np.abs(np.linalg.norm(c.q[:, 3:7], axis=1) - 1.0).max() < 1e-15


def test_rotor_plant_flies_the_freeflyer_base_in_c_as_in_python(quadx):
    scn = Scenario(duration=0.5, base_euler0=(0.2, 0.1, -0.1))
    c = sim.run(scn, model=quadx, coordinates="freeflyer", backend="c")
    p = sim.run(scn, model=quadx, coordinates="freeflyer", backend="python")
    z = sim.run(scn, model=quadx, coordinates="zyx", backend="c")
    assert c.actuation == p.actuation == "rotors"
    np.testing.assert_allclose(c.q, p.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.rotor_thrust, p.rotor_thrust, rtol=0, atol=1e-10)
    np.testing.assert_allclose(c.ee_pos, z.ee_pos, rtol=0, atol=1e-9)  # the same motion in other coordinates


def test_paper_scenario_on_freeflyer_equals_zyx_ee_trajectory_over_120_s(model):
    z = sim.run(model=model, coordinates="zyx", backend="c")
    f = sim.run(model=model, coordinates="freeflyer", backend="c")
    assert z.status == f.status == "ok" and z.t[-1] == f.t[-1] == 120.0
    err = np.abs(f.ee_pos - z.ee_pos).max()
    assert err < 1e-6, err
    # and q is the ZYX state's free-flyer form
    qz, vz = rot.freeflyer_from_zyx(z.chi[-1], z.dchi[-1])
    assert np.linalg.norm(rot.freeflyer_difference(qz, f.q[-1])) < 1e-6


def test_freeflyer_flies_through_pitch_90_deg_where_the_zyx_plant_refuses(model):
    # upright on its side, rotating about y_B: the base passes pitch 90 deg (the controller is not asked to
    # fly this: one period of it, then the open-loop plant with the period's command shows the passage)
    quat = rot.matrix_to_quaternion(rot.euler_zyx_to_matrix([0.0, math.pi / 2 - 0.02, 0.0]))
    with pytest.raises(ConfigError):
        sim.run(Scenario(base_quaternion0=tuple(rot.matrix_to_quaternion(rot.euler_zyx_to_matrix([0, math.pi / 2, 0])))),
                model=model, duration=0.01, coordinates="zyx")
    ff = model.freeflyer
    q = np.concatenate(([0.0, 0.0, 2.0], quat, [0.0, 0.0]))
    v = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    step = INTEGRATORS["rk4"].lie_step
    pitches = []
    chi = rot.zyx_from_freeflyer(q, v)[0]
    for _ in range(60):
        q, v = step(lambda a, b: ff.forward_dynamics(a, b, ff.gravity(a)), (q, v), h=0.001, group=rot.FREEFLYER_GROUP)
        chi, dchi = rot.zyx_from_freeflyer(q, v, near=chi)
        assert np.all(np.isfinite(dchi))
        pitches.append(chi[4])
    assert max(pitches) > math.pi / 2 - 1e-3 and abs(np.linalg.norm(q[3:7]) - 1.0) < 1e-15


# --------------------------------------------------------------------------- the torque-free tumble

#: A payload at the end effector makes the vehicle's three principal inertias distinct (the bare Pelican is nearly
#: axisymmetric): kg, m in the end-effector frame.
TUMBLE_PAYLOAD = (1.0, (0.0, 0.0, 0.0))


def _pin_freeflyer(spec):
    """Pinocchio's model of the vehicle and its payload with a JointModelFreeFlyer root, without gravity."""
    m = pin.Model()
    parent = m.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "base")
    m.appendBodyToJoint(parent, pin.Inertia(float(spec.base.mass), np.asarray(spec.base.com, dtype=float),
                                            inertia_matrix(spec.base.inertia)), pin.SE3.Identity())
    for joint, link in zip(spec.joints, spec.links):
        parent = m.addJoint(parent, _arm_joint_model(joint.type, joint.axis), _se3(joint.origin_xyz, joint.origin_rpy),
                            joint.name)
        m.appendBodyToJoint(parent, pin.Inertia(float(link.mass), np.asarray(link.com, dtype=float),
                                                inertia_matrix(link.inertia)), pin.SE3.Identity())
    ee = _se3(spec.end_effector.origin_xyz, spec.end_effector.origin_rpy)
    m.appendBodyToJoint(parent, pin.Inertia(TUMBLE_PAYLOAD[0], np.asarray(TUMBLE_PAYLOAD[1]), np.zeros((3, 3))), ee)
    m.gravity.linear = np.zeros(3)
    return m


def _tumble_start(model):
    """At rest in position, spinning about the intermediate principal axis of the vehicle's locked inertia
    about its centre of mass (4 rad/s, a 1% perturbation), the arm joints free and moving slowly."""
    ff = model.freeflyer
    q = np.concatenate(([0.3, -0.2, 1.0], rot.matrix_to_quaternion(rot.euler_zyx_to_matrix([0.4, -0.3, 0.2])), [0.0, -1.5]))
    M = ff.mass_matrix(q)
    m = M[0, 0]
    S = M[0:3, 3:6] / m  # = -S(c) m: the centre of mass c in B from the coupling block
    c = np.array([S[2, 1], S[0, 2], S[1, 0]])
    Ic = M[3:6, 3:6] - m * (c @ c * np.eye(3) - np.outer(c, c))
    w, E = np.linalg.eigh(Ic)
    omega = 4.0 * E[:, 1] + 0.04 * E[:, 0] + 0.04 * E[:, 2]
    v = np.concatenate((-np.cross(omega, c), omega, [0.05, -0.05]))  # the centre of mass at rest
    return q, v, w, E[:, 1]


def test_torque_free_tumble_conserves_energy_and_momentum_and_matches_pinocchio(model):
    model = model.with_payload(*TUMBLE_PAYLOAD)
    ff = model.freeflyer
    q0, v0, principal, axis = _tumble_start(model)
    assert principal[0] < principal[1] < principal[2]  # an intermediate axis to spin about
    h, steps = 1e-3, 10_000
    step = INTEGRATORS["rk4"].lie_step

    def accel(q, v):  # zero gravity: the generalized gravity force cancels gravity's
        return ff.forward_dynamics(q, v, ff.gravity(q))

    pm = _pin_freeflyer(model.spec)
    pdata = pm.createData()

    class PinGroup:  # the same scheme on Pinocchio's group operations (exp: integrate; bracket: Motion.cross)
        @staticmethod
        def exp(q, th):
            return pin.integrate(pm, q, th)

        @staticmethod
        def dexpinv(th, xi):
            def br(a, b):
                out = np.zeros_like(b)
                out[:6] = pin.Motion(a[:6]).cross(pin.Motion(b[:6])).vector
                return out
            b1 = br(th, xi)
            return xi + 0.5 * b1 + br(th, b1) / 12.0

    def pin_accel(q, v):
        return pin.aba(pm, pdata, q, v, np.zeros(pm.nv))

    E0, L0 = ff.kinetic_energy(q0, v0), ff.momentum(q0, v0)
    q, v, qp, vp = q0.copy(), v0.copy(), q0.copy(), v0.copy()
    for _ in range(steps):
        q, v = step(accel, (q, v), h=h, group=rot.FREEFLYER_GROUP)
        qp, vp = step(pin_accel, (qp, vp), h=h, group=PinGroup)
    dE = abs(ff.kinetic_energy(q, v) - E0) / E0
    dL = np.linalg.norm(ff.momentum(q, v) - L0) / np.linalg.norm(L0)
    assert dE < 1e-9 and dL < 1e-9, (dE, dL)
    # it tumbled: the body's angular velocity turned from +axis to the other side (the intermediate-axis flip)
    assert np.dot(axis, v0[3:6]) / np.linalg.norm(v0[3:6]) > 0.99 and np.dot(axis, v[3:6]) / np.linalg.norm(v[3:6]) < -0.3
    # measured 2e-13 and 6e-14
    assert np.linalg.norm(rot.freeflyer_difference(qp, q)) < 1e-11 and np.abs(v - vp).max() < 1e-11


def test_payload_events_fly_on_the_freeflyer_base_in_c_as_in_python(model):
    ev = [{"t": 0.2, "payload_mass": 0.2, "payload_com": [0.0, 0.0, 0.02]}]
    c = sim.run(model=model, duration=0.5, events=ev, coordinates="freeflyer", backend="c")
    p = sim.run(model=model, duration=0.5, events=ev, coordinates="freeflyer", backend="python")
    z = sim.run(model=model, duration=0.5, events=ev, coordinates="zyx", backend="c")
    np.testing.assert_allclose(c.q, p.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.ee_pos, z.ee_pos, rtol=0, atol=1e-9)


def test_model_file_base_coordinates_is_the_runs_default(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    from amv_codegen.runtime.model import load_model

    root = Path(__file__).resolve().parents[1]
    text = (root / "src" / "amv_codegen" / "models" / "pelican_2dof.toml").read_text()
    src = tmp_path / "ff_pelican.toml"
    src.write_text(text.replace("[base]", "[base]\ncoordinates = \"freeflyer\"", 1))  # the model is named by its file
    subprocess.run([sys.executable, "-m", "derive", str(src), "--out", str(tmp_path), "--quiet"], check=True, cwd=root)
    m = load_model(tmp_path / "ff_pelican")
    r = sim.run(model=m, duration=0.1)
    assert r.coordinates == "freeflyer" and r.q.shape == (r.t.size, 9)
    assert sim.run(model=m, duration=0.1, coordinates="zyx").q is None  # the run-spec option overrides it
