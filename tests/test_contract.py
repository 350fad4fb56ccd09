"""The contract's registries are complete and consistent: log fields, integrators, gain layout, actuators."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from amv_codegen.contract import layouts
from amv_codegen.contract.actuators import ACTUATORS, IdealWrench, actuator_for
from amv_codegen.contract.params import params_values
from amv_codegen.laws.rotations import euler_zyx_to_matrix
from amv_codegen.sim import Result, run
from amv_codegen.spec import integrators
from amv_codegen.spec.config import GAIN_LAYOUT, Gains, Limits
from amv_codegen.spec.model import ModelFileError


def test_every_log_field_is_written_by_one_block_of_the_rollout(model):
    text = (model.directory / f"amv_{model.name}_rollout.c").read_text()
    body = text[text.index("write_row("):text.index("int amv_" + model.name + "_rollout(")]
    written = re.findall(r"if \(log->(\w+)\)", body) + re.findall(r"if \(log->(\w+) \|\|", body)
    names = [f.name for f in layouts.LOG_FIELDS]
    assert sorted(set(written)) == sorted(names)
    # ee_pos and ee_euler share the pose block; every other field has exactly one guard
    assert all(written.count(n) == 1 for n in names if n not in ("ee_pos", "ee_euler"))


def test_log_write_order_covers_the_registry():
    written = {n for n in layouts.LOG_WRITE_ORDER if n != layouts.COMMANDS}
    commanded = {g.name for g in IdealWrench.groups}
    with_block = {f.name for f in layouts.LOG_FIELDS if f.c_write}
    assert with_block == written
    assert {f.name for f in layouts.LOG_FIELDS} == written | commanded | {"ee_euler"}


def test_every_log_field_is_a_result_attribute_in_both_loops(model):
    attrs = {f.name for f in dataclasses.fields(Result)}
    expected = {("saturated" if f.name == "saturation" else f.name) for f in layouts.LOG_FIELDS}
    assert expected <= attrs
    for backend in ("c", "python"):
        r = run(model=model, duration=0.05, backend=backend)
        for name in expected - set(layouts.FREEFLYER_ONLY_LOG_FIELDS):
            a = getattr(r, name)
            assert a.shape[0] == r.t.size, (backend, name)
        assert r.q is None and r.v is None  # the free-flyer base's state: its runs only
        r = run(model=model, duration=0.05, backend=backend, coordinates="freeflyer")
        for name in expected:
            a = getattr(r, name)
            assert a.shape[0] == r.t.size, (backend, name)


def test_integrator_registry_codes_are_contiguous_and_named_in_the_c(model):
    assert [i.code for i in integrators.REGISTRY] == list(range(len(integrators.REGISTRY)))
    header = (model.directory / f"amv_{model.name}_rollout.h").read_text()
    for integ in integrators.REGISTRY:
        assert f"#define AMV_PELICAN_2DOF_{integ.name.upper()} {integ.code}\n" in header
        assert integ.formula in header


def test_gain_layout_is_the_c_parameter_order():
    gain_fields = [f.name for f in layouts.PARAMS_FIELDS if f.name not in
                   {"dt", "gravity_compensation", "dls_threshold", "dls_damping", "reference_rates", "task", "attitude", "has_limits", "cmd_lo", "cmd_hi",
                    "tilt", "has_q_limits", "q_lo", "q_hi", "m_total", "gravity", "payload", "inertial"}]
    assert gain_fields == [e.c_field for e in GAIN_LAYOUT]
    vals = params_values(3, Gains(), dt=1e-3, m_total=1.0, gravity=9.81, payload=np.zeros(4))
    g = Gains()
    for e in GAIN_LAYOUT:
        np.testing.assert_array_equal(np.broadcast_to(vals[e.c_field], np.shape(vals[e.c_field])),
                                      np.broadcast_to(np.asarray(getattr(getattr(g, e.section), e.key), float),
                                                      np.shape(vals[e.c_field])))


def test_ideal_wrench_matrix_gives_the_generated_input_matrix(model):
    """G(chi) c = Lambda^T [R_b-frame force; body moment; tau] with the actuator's wrench matrix."""
    rng = np.random.default_rng(7)
    act = model.actuator
    assert isinstance(act, IdealWrench)
    W = act.wrench_matrix()
    n = model.n_joints
    for _ in range(5):
        chi = rng.uniform(-0.6, 0.6, model.nq)
        c = rng.normal(size=act.n_commands(n))
        wrench = W @ c[:4]
        R = euler_zyx_to_matrix(chi[3:6])
        psi, theta, phi = chi[3:6]
        # body angular velocity = W_b(phi) dphi; the generalized moment is W_b^T M_B
        Wb = np.array([[-np.sin(theta), 0.0, 1.0],
                       [np.cos(theta) * np.sin(phi), np.cos(phi), 0.0],
                       [np.cos(theta) * np.cos(phi), -np.sin(phi), 0.0]])
        u = np.concatenate((R @ wrench[:3], Wb.T @ wrench[3:], c[4:]))
        np.testing.assert_allclose(model.input_matrix(chi) @ c, u, rtol=1e-13, atol=1e-13)


def test_ideal_wrench_bounds_follow_the_limits():
    act = IdealWrench()
    lo, hi = act.command_bounds(Limits(thrust=(1.0, 30.0), body_moment=(0.5, 0.6, 0.2), joint_torque=2.0), 2)
    np.testing.assert_array_equal(lo, [1.0, -0.5, -0.6, -0.2, -2.0, -2.0])
    np.testing.assert_array_equal(hi, [30.0, 0.5, 0.6, 0.2, 2.0, 2.0])
    lo, hi = act.command_bounds(Limits(), 1)
    assert np.all(np.isinf(lo)) and np.all(np.isinf(hi))
    assert act.command_names(2) == ["thrust", "tau_x", "tau_y", "tau_z", "tau_1", "tau_2"]
    assert [b[0] for b in layouts.saturation_bits(2, act)][:6] == act.command_names(2)


def test_actuator_section_selects_and_rejects(model):
    spec = dataclasses.replace(model.spec, actuator={"kind": "ideal"})
    assert isinstance(actuator_for(spec), ACTUATORS["ideal"])
    with pytest.raises(ModelFileError, match="actuator.kind.*unknown actuator"):
        actuator_for(dataclasses.replace(model.spec, actuator={"kind": "jet"}))
    with pytest.raises(ModelFileError, match="actuator.gain"):
        actuator_for(dataclasses.replace(model.spec, actuator={"kind": "ideal", "gain": 2}))
