"""Property-based: any input to the loaders and the runtime's array API gives a result or one clear error.

Never a traceback of another type, never a crash (Hypothesis draws the inputs; the examples are
seeded by Hypothesis' database-free default derandomisation below, so a run is reproducible).
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from amv_codegen.spec.config import config_from_dict, gains_from_dict, limits_from_dict, scenario_from_dict
from amv_codegen.spec.model import parse_model_spec
from amv_codegen.spec.validate import SpecError

BENCHMARK = tomllib.loads((Path(__file__).resolve().parents[1] / "src" / "amv_codegen" / "models" /
                           "pelican_2dof.toml").read_text())

PROFILE = settings(max_examples=300, derandomize=True, deadline=None,
                   suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

#: TOML-like values: what a parsed file can hold, nested a little
scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
                    st.text(max_size=8))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=7),
                                                        st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                      max_leaves=12)


def _paths(d, prefix=()):
    """Every (path, value) of a nested dict/list document."""
    yield prefix, d
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from _paths(v, prefix + (i,))


ALL_PATHS = [p for p, _ in _paths(BENCHMARK) if p]


def _set(doc, path, value):
    node = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


@PROFILE
@given(st.lists(st.tuples(st.sampled_from(ALL_PATHS), values), min_size=1, max_size=3))
def test_a_model_file_with_any_values_parses_or_gives_one_spec_error(edits):
    doc = copy.deepcopy(BENCHMARK)
    for path, value in edits:
        try:
            _set(doc, path, value)
        except (KeyError, IndexError, TypeError):  # an earlier edit replaced a parent
            pass
    try:
        spec = parse_model_spec(doc, source="m.toml")
    except SpecError as exc:
        assert str(exc).startswith("m.toml: field '") and "\n" not in str(exc)
    else:
        assert spec.nq == 6 + spec.n_joints


@PROFILE
@given(st.dictionaries(st.sampled_from(["scenario", "gains", "limits", "controller", "other"]),
                       st.dictionaries(st.text(max_size=20), values, max_size=4), max_size=4))
def test_a_scenario_document_with_any_values_loads_or_gives_one_spec_error(doc):
    try:
        config_from_dict(doc, source="s.toml")
    except SpecError as exc:
        assert str(exc).startswith("s.toml: field '") and "\n" not in str(exc)


KEYS = {
    "gains": ["roll_pitch", "yaw", "xy", "z", "joint", "clik"],
    "scenario": ["duration", "dt", "ee_position_desired", "ee_euler_desired", "base_position0", "base_euler0", "q0",
                 "integrator", "control_every", "name", "dchi0"],
    "limits": ["thrust", "body_moment", "tilt", "joint_torque", "joint_position"],
}


@PROFILE
@given(st.sampled_from(sorted(KEYS)), st.data())
def test_known_keys_with_any_values_load_or_give_one_spec_error(section, data):
    keys = KEYS[section]
    table = data.draw(st.dictionaries(st.sampled_from(keys), values, max_size=3))
    if section == "gains":
        table = {k: (v if isinstance(v, dict) else {"kp": v}) for k, v in table.items()}
    loader = {"gains": gains_from_dict, "scenario": scenario_from_dict, "limits": limits_from_dict}[section]
    try:
        loader(table, source="f.toml")
    except SpecError as exc:
        assert "\n" not in str(exc)


arrays = st.one_of(
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=12).map(lambda v: np.array(v)),
    st.integers(0, 12).flatmap(lambda n: st.lists(st.floats(-1e3, 1e3), min_size=n, max_size=n)).map(np.array),
    st.just(np.zeros((8, 1))), st.just(np.zeros((2, 4))), st.just(np.array(1.0)), st.just("x"), st.just(None),
    st.just([[0.0] * 8]), st.just(np.zeros(8, dtype=np.float32)), st.just(np.zeros(16)[::2]),
)


@PROFILE
@given(arrays, arrays, arrays)
def test_the_runtime_array_api_returns_or_raises_one_value_error(model, chi, dchi, u):
    for call in (lambda: model.mass_matrix(chi), lambda: model.forward_dynamics(chi, dchi, u),
                 lambda: model.ee_pose(chi), lambda: model.bias(chi, dchi), lambda: model.jacobians(chi)):
        try:
            out = call()
        except (ValueError, TypeError) as exc:
            assert "\n" not in str(exc)
        else:
            assert out is not None
