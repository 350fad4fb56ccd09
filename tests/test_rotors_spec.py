"""[[rotor]] tables: parsing, defaults, and the checks that refuse rotor sets that cannot fly (one clear line each)."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from amv_codegen.spec import model as model_spec
from amv_codegen.spec.model import ModelFileError, parse_model_spec, rotor_wrench_matrix

QUADX = Path(__file__).resolve().parents[1] / "src" / "amv_codegen" / "models" / "pelican_2dof_quadx.toml"


def _doc(rotors, actuator=None) -> dict:
    d = {"base": {"mass": 1.0, "inertia": [0.01, 0.01, 0.02]}, "end_effector": {"parent": "base"}, "rotor": rotors}
    if actuator is not None:
        d["actuator"] = actuator
    return d


def _ring(n, *, radius=0.2, tilt=0.0, **extra):
    """n rotors on a circle, alternating ccw/cw, each axis tilted by ``tilt`` rad about its arm."""
    out = []
    for i in range(n):
        a = 2 * math.pi * i / n
        c, s = math.cos(a), math.sin(a)
        sgn = 1.0 if i % 2 == 0 else -1.0
        axis = [-s * math.sin(sgn * tilt), c * math.sin(sgn * tilt), math.cos(tilt)]
        out.append({"position": [radius * c, radius * s, 0.0], "axis": axis, "spin": "ccw" if i % 2 == 0 else "cw",
                    "torque_to_thrust": 0.016, "thrust_max": 10.0, **extra})
    return out


def test_a_rotor_table_parses_with_its_defaults():
    spec = parse_model_spec(_doc(_ring(4)), source="m.toml")
    r = spec.rotors[0]
    assert len(spec.rotors) == 4
    assert r.axis == pytest.approx((0.0, 0.0, 1.0)) and r.thrust_min == 0.0 and r.time_constant == 0.0
    assert r.thrust_coefficient is None and r.spin_sign == -1.0 and spec.rotors[1].spin_sign == 1.0


def test_a_model_without_rotors_has_none():
    spec = parse_model_spec(_doc([]) | {"rotor": []}, source="m.toml")
    assert spec.rotors == ()


def test_the_wrench_matrix_columns_are_force_and_moment_per_newton():
    rot = _ring(6, tilt=0.3)
    spec = parse_model_spec(_doc(rot), source="m.toml")
    W = rotor_wrench_matrix(spec.rotors)
    assert W.shape == (6, 6)
    for i, r in enumerate(spec.rotors):
        a, p = np.array(r.axis), np.array(r.position)
        np.testing.assert_allclose(np.linalg.norm(a), 1.0, atol=1e-15)
        np.testing.assert_allclose(W[:3, i], a, atol=1e-15)
        np.testing.assert_allclose(W[3:, i], np.cross(p, a) + r.spin_sign * 0.016 * a, atol=1e-15)


def test_the_quadrotor_x_variant_hovers_within_its_rotor_limits():
    spec = model_spec.load_model_spec(QUADX)
    W = rotor_wrench_matrix(spec.rotors)
    f = np.linalg.solve(W[2:], [spec.total_mass * spec.gravity, 0.0, 0.0, 0.0])
    assert np.allclose(f, f[0]) and all(r.thrust_min < f[0] < r.thrust_max for r in spec.rotors)
    for r in spec.rotors:
        assert math.hypot(r.position[0], r.position[1]) == pytest.approx(0.21, abs=1e-6)


@pytest.mark.parametrize("rotors, actuator, field, words", [
    (_ring(3), None, "rotor", "at least 4 rotors"),
    (_ring(4), {"min_rotors": 6}, "rotor", "at least 6 rotors"),
    (_ring(4), {"min_rotors": 0}, "actuator.min_rotors", "integer >= 1"),
    ([dict(r, axis=[1.0, 0.0, 0.0]) for r in _ring(4)], None, "rotor", "x-y plane"),
    ([dict(r, spin="ccw") for r in _ring(4)], None, "rotor", "rank < 4"),
    ([dict(r, position=[0.0, 0.0, 0.0]) for r in _ring(4)], None, "rotor", "rank < 4"),
    ([dict(_ring(4)[0], spin="left")] + _ring(4)[1:], None, "rotor[0].spin", "'ccw' or 'cw'"),
    ([dict(_ring(4)[0], thrust_min=11.0)] + _ring(4)[1:], None, "rotor[0].thrust_min", "[0, thrust_max"),
    ([dict(_ring(4)[0], time_constant=-0.1)] + _ring(4)[1:], None, "rotor[0].time_constant", ">= 0"),
    ([dict(_ring(4)[0], torque_to_thrust=-0.1)] + _ring(4)[1:], None, "rotor[0].torque_to_thrust", ">= 0"),
    ([dict(_ring(4)[0], axis=[0.0, 0.0, 0.0])] + _ring(4)[1:], None, "rotor[0].axis", "zero-length"),
    ([dict(_ring(4)[0], thrust_coefficient=0.0)] + _ring(4)[1:], None, "rotor[0].thrust_coefficient", "> 0"),
    ([dict(_ring(4)[0], propeller=10)] + _ring(4)[1:], None, "rotor[0]", "propeller"),
    ([{k: v for k, v in _ring(4)[0].items() if k != "thrust_max"}] + _ring(4)[1:], None, "rotor[0]", "thrust_max"),
])
def test_a_rotor_set_that_cannot_fly_is_one_clear_line(rotors, actuator, field, words):
    with pytest.raises(ModelFileError) as err:
        parse_model_spec(_doc(rotors, actuator), source="bad.toml")
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("bad.toml: field ") and err.value.field.startswith(field)
    assert words in msg


def test_min_rotors_does_not_reach_the_actuator_kind():
    spec = parse_model_spec(_doc(_ring(6), {"kind": "ideal", "min_rotors": 6}), source="m.toml")
    assert spec.actuator == {"kind": "ideal"} and len(spec.rotors) == 6


def test_the_bundled_variant_file_is_valid_toml_with_rotor_tables():
    data = tomllib.loads(QUADX.read_text())
    assert len(data["rotor"]) == 4 and data["name"] == "pelican_2dof_quadx"
