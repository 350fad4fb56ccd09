"""docs/model-file.md is current and lists exactly the keys the validators accept; its example is valid."""

from __future__ import annotations

import tomllib
from dataclasses import fields
from pathlib import Path

from amv_codegen.spec import model as model_spec
from amv_codegen.spec.config import config_from_spec
from amv_codegen.spec.conditions import SENSING_KEYS, Drag, Fault, Motor, Sensing, Wind
from amv_codegen.spec.gains import GAIN_LAYOUT
from amv_codegen.spec.limits import ControllerOptions, Limits
from amv_codegen.spec.reference import SECTIONS, markdown
from amv_codegen.spec.scenario import Scenario
from amv_codegen.spec import trajectory
from amv_codegen.spec.events import PayloadEvent

DOC = Path(__file__).resolve().parents[1] / "docs" / "model-file.md"


def test_the_committed_reference_is_current():
    assert DOC.read_text() == markdown(), "docs/model-file.md is stale: run `make docs`"


def _keys(section: str) -> set:
    return {k.name for k in SECTIONS[section][1]}


def test_the_reference_lists_exactly_the_accepted_keys():
    assert _keys("(top level)") == model_spec._TOP_KEYS
    assert _keys("base") == model_spec._BASE_KEYS
    assert _keys("joint") == model_spec._JOINT_KEYS
    assert _keys("link") == model_spec._LINK_KEYS
    assert _keys("end_effector") == model_spec._EE_KEYS
    assert _keys("environment") == model_spec._ENV_KEYS
    assert _keys("rotor") == model_spec._ROTOR_KEYS
    assert _keys("actuator") == {"kind", "min_rotors"}
    assert _keys("scenario") == {f.name for f in fields(Scenario)}
    assert _keys("gains") == {f"{e.section}.{e.key}" for e in GAIN_LAYOUT}
    assert _keys("limits") == {f.name for f in fields(Limits)}
    assert _keys("controller") == {f.name for f in fields(ControllerOptions)}
    assert _keys("wind") == {f.name for f in fields(Wind)}
    assert _keys("drag") == {f.name for f in fields(Drag)}
    assert _keys("sensing") == set(SENSING_KEYS) and set(SENSING_KEYS) >= {f.name for f in fields(Sensing)} - {"density"}
    assert _keys("motor") == {f.name for f in fields(Motor)}
    assert _keys("fault") == {f.name for f in fields(Fault)}
    assert _keys("trajectory") == {k for keys in trajectory._KEYS.values() for k in keys}
    assert _keys("event") == {f.name for f in fields(PayloadEvent)} - {"source"}
    from derive import urdf

    assert _keys("(URDF references)") == set(model_spec.URDF_KEYS) - {"arm"} | {f"arm.{k}" for k in urdf._ARM_KEYS} | {
        "lock"} | {"end_effector.link"}
    assert urdf._EE_URDF_KEYS == {"link"} | model_spec._EE_KEYS - {"parent"}


def test_the_reference_example_is_a_valid_model_file():
    example = DOC.read_text().split("```toml\n")[1].split("```")[0]
    spec = model_spec.parse_model_spec(tomllib.loads(example), source="model-file.md")
    cfg = config_from_spec(spec)
    assert spec.n_joints == 1 and cfg.scenario.duration == 60.0 and cfg.limits.tilt is not None
