"""Physically meaningless input is refused at the specification, with one line naming the file and field."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from amv_codegen import sim
from amv_codegen.spec.config import ConfigError, Scenario, scenario_from_dict
from amv_codegen.spec.model import ModelFileError, parse_model_spec
from amv_codegen.spec.validate import SpecError

BENCHMARK = Path(__file__).resolve().parents[1] / "src" / "amv_codegen" / "models" / "pelican_2dof.toml"


def _benchmark() -> dict:
    return tomllib.loads(BENCHMARK.read_text())


@pytest.mark.parametrize("edit, field", [
    (lambda d: d["base"].__setitem__("mass", 1e300), "base.mass"),
    (lambda d: d["link"][0].__setitem__("mass", 2e4), "link[0].mass"),
    (lambda d: d["joint"][0].__setitem__("origin_xyz", [1e300, 0.0, 0.0]), "joint[0].origin_xyz"),
    (lambda d: d["link"][1].__setitem__("com", [0.0, 0.0, -200.0]), "link[1].com"),
    (lambda d: d["end_effector"].__setitem__("origin_xyz", [0.0, 150.0, 0.0]), "end_effector.origin_xyz"),
    (lambda d: d.setdefault("environment", {}).__setitem__("gravity", 1e5), "environment.gravity"),
    (lambda d: d["base"].__setitem__("inertia", [1e6, 1e6, 1e6]), "base.inertia"),
])
def test_model_values_outside_the_physical_range_are_refused(edit, field):
    data = _benchmark()
    edit(data)
    with pytest.raises(ModelFileError, match=re.escape(f"m.toml: field '{field}' = ")) as exc:
        parse_model_spec(data, source="m.toml")
    assert "outside the physical range" in str(exc.value)
    assert isinstance(exc.value, SpecError) and "\n" not in str(exc.value)


def test_the_benchmark_is_inside_the_ranges():
    assert parse_model_spec(_benchmark(), source="m.toml").total_mass > 0.0


@pytest.mark.parametrize("table, field", [
    ({"ee_euler_desired": [0.0, 2.5, 0.0]}, "scenario.ee_euler_desired"),
    ({"ee_euler_desired": [0.0, -1.5708, 0.0]}, "scenario.ee_euler_desired"),
    ({"ee_position_desired": [0.0, 0.0, 5e3]}, "scenario.ee_position_desired"),
    ({"base_position0": [2e3, 0.0, 0.0]}, "scenario.base_position0"),
])
def test_scenario_targets_outside_zyx_or_the_world_are_refused(table, field):
    with pytest.raises(ConfigError, match=re.escape(f"s.toml: field '{field}'")):
        scenario_from_dict(table, source="s.toml")


def test_yaw_and_roll_of_a_target_may_be_any_angle():
    s = scenario_from_dict({"ee_euler_desired": [4.0, 0.3, -3.5]}, source="s.toml")
    assert isinstance(s, Scenario) and s.ee_euler_desired == (4.0, 0.3, -3.5)


@pytest.mark.parametrize("target", [[0.5, 0.5, 1.4, 0.0, 2.5, 0.0], [0.5, 0.5, 2e3]])
def test_run_and_run_batch_refuse_the_same_targets(model, target):
    with pytest.raises(ConfigError, match="field 'target'"):
        sim.run(model=model, target=target, duration=0.01)
    with pytest.raises(ConfigError, match=r"field 'runs\[1\]\.target'"):  # the batch names the run
        sim.run_batch(model=model, targets=[[0.5, 0.5, 1.4], target], duration=0.01)


def test_a_run_whose_log_exceeds_the_memory_limit_is_refused_before_allocating(model):
    with pytest.raises(ConfigError, match=r"field 'scenario.duration' = 1000000000.0: .*GiB.*limit 4 GiB"):
        sim.run(model=model, duration=1e9)


def test_deeply_nested_toml_is_one_line_not_a_recursion_error(tmp_path):
    from amv_codegen.spec.config import load_config
    from amv_codegen.spec.model import load_model_spec

    f = tmp_path / "deep.toml"
    f.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    for load, err in ((load_config, ConfigError), (load_model_spec, ModelFileError)):
        with pytest.raises(err, match="nested too deeply"):
            load(f)


def test_run_accepts_a_model_directory_path(model):
    r = sim.run(model=str(model.directory), duration=0.01)
    assert r.status == "ok" and r.model_name == model.name


@pytest.mark.parametrize("name", ["modèle", "模型", "１abc", "a²", "__x", "x" * 300, "a--b", "a_-b", "_a", "a_", "2dof", ""])
def test_model_names_that_are_not_c_identifier_parts_are_refused(name):
    data = _benchmark()
    data["name"] = name
    with pytest.raises(ModelFileError, match="field 'name'") as exc:
        parse_model_spec(data, source="m.toml")
    assert len(str(exc.value)) < 400  # a 300-character name is cut in the message


def test_c_names_are_injective_over_valid_model_names():
    from amv_codegen.contract import names

    assert names.c_prefix("a-b") != names.c_prefix("a_b")
    assert names.c_prefix("pelican_2dof") == "amv_pelican_2dof_"
    for name in ("a-b", "a_b", "arm-7_x"):
        data = _benchmark()
        data["name"] = name
        assert parse_model_spec(data, source="m.toml").name == name


@pytest.mark.parametrize("stem, expected", [("my arm", "my_arm"), ("2dof.v1", "m2dof_v1"), ("ok_name", "ok_name")])
def test_default_model_names_from_file_stems_are_valid(stem, expected):
    from amv_codegen.spec.model import default_model_name

    assert default_model_name(stem) == expected


def test_run_batch_refuses_absurd_thread_counts(model):
    with pytest.raises(ValueError, match=r"threads must be an integer in \[1, 1024\], got 4294967296"):
        sim.run_batch(model=model, targets=[[0.5, 0.5, 1.4]], duration=0.01, threads=4294967296)


def test_derive_refuses_invalid_simulator_sections_of_a_model_file_in_one_line(tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "bad.toml"
    bad.write_text(BENCHMARK.read_text().replace("kp = -3.0", 'kp = "x"', 1))
    proc = subprocess.run([sys.executable, "-m", "derive", str(bad), "--out", str(tmp_path / "out"), "--quiet"],
                          capture_output=True, text=True, cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"error: {bad}: field 'gains.yaw.kp' = 'x': expected a number"
    assert not (tmp_path / "out").exists()


def test_errors_found_against_the_model_name_the_scenario_file(model, tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[scenario]\nq0 = [0.1]\n")
    with pytest.raises(ConfigError, match=re.escape(f"{f}: field 'scenario.q0' = [0.1]: expected 2 joint values")):
        sim.run(model=model, scenario=f, duration=0.01)


@pytest.mark.parametrize("target", [[0.0, 0.0, 1.0, 2000.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0, 0.0, -1500.0]])
def test_targets_the_controller_would_refuse_are_refused_first_for_both_backends(model, target):
    """Yaw/roll beyond the controller's bound: one ConfigError for both backends (they used to disagree)."""
    for backend in ("python", "c"):
        with pytest.raises(ConfigError, match="yaw and roll within"):
            sim.run(model=model, target=target, duration=0.01, backend=backend)


def test_target_rates_beyond_the_controller_bound_are_refused(model):
    from amv_codegen.laws.hierarchy import Target

    tgt = Target((0.5, 0.5, 1.4), (0.0, 0.0, 0.0), rate=(0.0, 0.0, 2e3, 0.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match="target rates must be within"):
        sim.run(model=model, target=tgt, duration=0.01)
