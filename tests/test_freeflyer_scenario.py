"""The scenario's initial attitude as a quaternion or a rotation matrix, and its refusals (issue 25)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amv_codegen import sim
from amv_codegen.cli import sim as cli
from amv_codegen.laws import rotations as rot
from amv_codegen.spec.scenario import Scenario, scenario_from_dict
from amv_codegen.spec.validate import ConfigError


@pytest.mark.parametrize("table, field, needle", [
    ({"base_quaternion0": [0, 0, 0, 0]}, "scenario.base_quaternion0", "non-zero quaternion"),
    ({"base_quaternion0": [0, float("inf"), 0, 1]}, "scenario.base_quaternion0[1]", "finite"),
    ({"base_quaternion0": [0, 0, 1]}, "scenario.base_quaternion0", "4 numbers"),
    ({"base_rotation0": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}, "scenario.base_rotation0", "rotation matrix"),
    ({"base_rotation0": [[1, 0, 0], [0, 1, 0], [0, 0, 1.00001]]}, "scenario.base_rotation0", "rotation matrix"),
    ({"base_rotation0": [[1, 0], [0, 1]]}, "scenario.base_rotation0", "3 rows"),
    ({"base_quaternion0": [0, 0, 0, 1], "base_euler0": [0, 0.1, 0]}, "scenario.base_euler0", "one initial attitude"),
    ({"base_quaternion0": [0, 0, 0, 1], "base_rotation0": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]},
     "scenario.base_rotation0", "one initial attitude"),
])
def test_bad_initial_attitude_is_refused_naming_file_and_field(table, field, needle):
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict(table, source="s.toml")
    assert exc.value.field == field and needle in str(exc.value) and "s.toml" in str(exc.value)


def test_quaternion_is_normalised_and_rotation_kept_as_rows():
    s = scenario_from_dict({"base_quaternion0": [0, 0, 0, -2]}, source="s.toml")
    assert s.base_quaternion0 == (0.0, 0.0, 0.0, -1.0)
    R = rot.euler_zyx_to_matrix([0.3, -0.2, 0.1])
    s = scenario_from_dict({"base_rotation0": R.tolist()}, source="s.toml")
    np.testing.assert_array_equal(np.array(s.base_rotation0), R)
    assert s.as_dict()["base_rotation0"] == R.tolist()


def test_zyx_plant_flies_the_quaternion_as_its_euler_angles(model):
    eta = np.array([0.2, 0.1, -0.05])
    quat = rot.matrix_to_quaternion(rot.euler_zyx_to_matrix(eta))
    a = sim.run(Scenario(base_quaternion0=tuple(quat)), model=model, duration=0.2, coordinates="zyx")
    b = sim.run(Scenario(base_euler0=tuple(eta)), model=model, duration=0.2, coordinates="zyx")
    np.testing.assert_allclose(a.chi[0, 3:6], eta, rtol=0, atol=1e-15)
    np.testing.assert_allclose(a.ee_pos, b.ee_pos, rtol=0, atol=1e-12)


@pytest.mark.parametrize("scn, field", [
    (Scenario(base_euler0=(0.0, math.pi / 2 - 5e-7, 0.0)), "scenario.base_euler0"),
    (Scenario(base_quaternion0=(0.0, math.sin(math.pi / 4), 0.0, math.cos(math.pi / 4))), "scenario.base_quaternion0"),
    (Scenario(base_rotation0=((0.0, 0.0, -1.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0))), "scenario.base_rotation0"),
])
def test_zyx_plant_refuses_pitch_90_deg_saying_to_use_the_freeflyer(model, scn, field):
    with pytest.raises(ConfigError) as exc:
        sim.run(scn, model=model, duration=0.01, coordinates="zyx")
    assert exc.value.field == field and '[base] coordinates = "freeflyer"' in str(exc.value)


def test_cli_refuses_pitch_90_deg_in_one_line_exit_2(tmp_path, capsys):
    f = tmp_path / "upright.toml"
    f.write_text("[scenario]\nduration = 0.01\nbase_quaternion0 = [0.0, 0.7071067811865476, 0.0, 0.7071067811865476]\n")
    before = sorted(p.name for p in tmp_path.iterdir())
    assert cli.main(["--scenario", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ": error: " in err[0] and "upright.toml" in err[0]
    assert "scenario.base_quaternion0" in err[0] and 'coordinates = "freeflyer"' in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == before
