"""The controller-options registry (spec/limits.py CONTROLLER_OPTIONS): one entry per [controller] key,
read by the dataclass, validation, the C parameters and the model-file reference."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest

from amv_codegen.contract import layouts
from amv_codegen.contract.params import params_values
from amv_codegen.spec.config import ConfigError
from amv_codegen.spec.gains import GAIN_LAYOUT
from amv_codegen.spec.limits import (CONTROLLER_OPTIONS, OPTION_KINDS, TASK_COORDINATES, ControllerOptions, OptionEntry,
                                     options_from_dict)
from amv_codegen.spec.reference import SECTIONS


def test_the_dataclass_has_one_field_per_entry_with_its_default_in_registry_order():
    fields = dataclasses.fields(ControllerOptions)
    assert [f.name for f in fields] == [e.name for e in CONTROLLER_OPTIONS]
    assert [f.default for f in fields] == [e.default for e in CONTROLLER_OPTIONS]
    for e in CONTROLLER_OPTIONS:
        assert e.name in ControllerOptions.__doc__


def test_the_c_parameters_follow_the_gains_in_registry_order():
    names = [f.name for f in layouts.PARAMS_FIELDS]
    after_gains = 1 + len(GAIN_LAYOUT)  # dt first
    assert names[after_gains:after_gains + len(CONTROLLER_OPTIONS)] == [e.name for e in CONTROLLER_OPTIONS]
    by_name = {f.name: f for f in layouts.PARAMS_FIELDS}
    for e in CONTROLLER_OPTIONS:
        assert by_name[e.name].kind == OPTION_KINDS[e.kind].c_kind and by_name[e.name].size == OPTION_KINDS[e.kind].c_size


# a value other than the default, per kind: the flag flipped, the number scaled, a task without roll, the last choice
_CHANGED = {"flag": lambda e: not e.default, "number": lambda e: 2.5 * e.default, "coordinates": lambda e: e.default[:-1],
            "choice": lambda e: e.choices[-1]}
# what the C parameter must hold for it
_PACKED = {"flag": lambda e, v: [1.0 if v else 0.0], "number": lambda e, v: [float(v)],
           "coordinates": lambda e, v: [float(c in v) for c in TASK_COORDINATES],
           "choice": lambda e, v: [float(e.choices.index(v))]}


def test_params_values_packs_every_option_from_its_entry():
    changed = {e.name: _CHANGED[e.kind](e) for e in CONTROLLER_OPTIONS}
    o = ControllerOptions(**changed)
    v = params_values(2, dt=1e-3, options=o, m_total=2.0, gravity=9.81, payload=[0.0] * 4)
    for e in CONTROLLER_OPTIONS:
        assert list(np.atleast_1d(v[e.name])) == _PACKED[e.kind](e, changed[e.name])
    assert set(_CHANGED) == set(_PACKED) == set(OPTION_KINDS)


@pytest.mark.parametrize("entry", CONTROLLER_OPTIONS, ids=lambda e: e.name)
def test_a_wrong_value_is_refused_naming_the_file_and_the_key(entry):
    bad = 1 if entry.kind == "flag" else -1.0
    with pytest.raises(ConfigError) as err:
        options_from_dict({entry.name: bad}, source="m.toml")
    assert str(err.value).startswith(f"m.toml: field 'controller.{entry.name}' = ")


def test_options_round_trip_through_their_table_and_pickle():
    o = ControllerOptions(gravity_compensation=True, dls_damping=0.05)
    assert options_from_dict(o.as_dict()) == o
    assert pickle.loads(pickle.dumps(o)) == o  # sweeps ship configurations to worker processes
    assert dataclasses.replace(o, reference_rates=True).reference_rates is True


def test_the_model_file_reference_lists_every_entry():
    _, keys = SECTIONS["controller"]
    assert [k.name for k in keys] == [e.name for e in CONTROLLER_OPTIONS]
    assert [k.allowed for k in keys] == [e.allowed for e in CONTROLLER_OPTIONS]


def test_an_entry_of_an_unknown_kind_is_refused():
    with pytest.raises(ValueError, match="kind"):
        OptionEntry("x", "enum", "a", "", "doc", "detail")


def test_a_choice_is_refused_naming_the_file_the_key_and_the_choices():
    with pytest.raises(ConfigError) as err:
        options_from_dict({"attitude": "lee"}, source="m.toml")
    assert str(err.value) == "m.toml: field 'controller.attitude' = 'lee': expected one of \"paper\", \"geometric\""
    assert options_from_dict({"attitude": "geometric"}).attitude == "geometric"
    assert ControllerOptions().attitude == "paper"  # the paper's eqs. (11)-(12) by default


def test_a_choice_entry_needs_its_choices_with_the_default_first():
    with pytest.raises(ValueError, match="choices"):
        OptionEntry("x", "choice", "a", "", "doc", "detail")
    with pytest.raises(ValueError, match="choices"):
        OptionEntry("x", "choice", "a", "", "doc", "detail", choices=("b", "a"))
