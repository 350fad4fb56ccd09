"""The plant seam (issue 23): one registry of plants for the contract, the C templates and the Python loop;
one run specification consumed by run, run_batch and the compiled loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from amv_codegen import sim
from amv_codegen.contract import layouts
from amv_codegen.sim.batch import run_specs
from amv_codegen.sim.core import run_spec
from amv_codegen.sim.plants import PLANT_CLASSES
from amv_codegen.sim.runspec import RunSpec, build_run_spec
from amv_codegen.spec.config import ConfigError

TEMPLATES = Path(__file__).resolve().parents[1] / "derive" / "templates" / "plants"
CENTER = (0.77587, 0.5, 1.3816)


def test_every_plant_of_the_contract_has_its_template_state_log_and_python_plant():
    names = [name for name, _, _ in layouts.PLANTS]
    assert [code for _, code, _ in layouts.PLANTS] == list(range(len(names)))
    assert set(layouts.PLANT_STATE_FIELDS) == set(layouts.PLANT_LOG_FIELDS) == set(PLANT_CLASSES) == set(names)
    for name in names:
        assert (TEMPLATES / f"{name}.c.j2").exists(), name
        if layouts.PLANT_STATE_FIELDS[name]:  # a state of its own: its struct in a header template
            assert (TEMPLATES / f"{name}.h.j2").exists(), name
    assert layouts.plant_state_layout("rotors", 4).size == 5  # f (4 thrusts), started
    assert layouts.plant_state_layout("ideal").size == 0


def test_the_rotor_plant_state_and_log_macros_match_the_contract(quadx):
    header = (quadx.directory / f"amv_{quadx.name}_rollout.h").read_text()
    lay = layouts.plant_state_layout("rotors", quadx.rotor_count)
    prefix = f"AMV_{quadx.name.upper()}_"
    assert f"#define {prefix}ROTORS_STATE_SIZE {lay.size}" in header
    for name, off in lay.offsets.items():
        assert f"#define {prefix}ROTORS_STATE_{name.upper()} {off}" in header
    for i, f in enumerate(layouts.PLANT_LOG_FIELDS["rotors"]):
        assert f"#define {prefix}ROTORS_LOG_{f.name.upper()} {i}" in header
    for name, code, _ in layouts.PLANTS:
        assert f"#define {prefix}PLANT_{name.upper()} {code}" in header


@pytest.mark.tools("cc")
def test_run_is_its_run_spec_flown(model):
    kw = dict(duration=0.3, target=(0.8, 0.5, 1.4), conditions={"wind": {"kind": "constant", "velocity": [2.0, 0.0, 0.0]},
                                                               "drag": {"coefficients": [0.1, 0.1, 0.2]}})
    spec = build_run_spec(model=model, **kw)
    assert isinstance(spec, RunSpec) and spec.actuation == "ideal" and spec.n_periods == 301
    for backend in ("c", "python"):
        a = sim.run(model=model, backend=backend, **kw)
        b = run_spec(spec, backend=backend)
        np.testing.assert_array_equal(a.chi, b.chi)
        np.testing.assert_array_equal(a.thrust, b.thrust)


def test_a_run_spec_is_validated_once_and_refuses_an_unknown_plant(model):
    with pytest.raises(ConfigError, match="actuation"):
        build_run_spec(model=model, duration=0.1, actuation="motors")
    spec = build_run_spec(model=model, duration=0.1)
    with pytest.raises(ConfigError, match="actuation"):
        RunSpec(**{**spec.__dict__, "actuation": "jets"})
    with pytest.raises(ValueError, match="chi0"):
        RunSpec(**{**spec.__dict__, "chi0": np.zeros(3)})


@pytest.mark.tools("cc")
def test_run_batch_flies_run_specs_as_the_scenario_dicts_they_come_from(quadx):
    dicts = [{"target": CENTER}, {"target": (0.8, 0.5, 1.4), "conditions": {"drag": {"coefficients": [0.1, 0.1, 0.2]}}}]
    specs = run_specs(dicts, model=quadx)
    assert [s.actuation for s in specs] == ["rotors", "rotors"]
    a = sim.run_batch(dicts, model=quadx, duration=0.2, threads=1, log=("chi",))
    b = sim.run_batch(run_specs([dict(d, duration=0.2) for d in dicts], model=quadx), model=quadx, threads=1,
                      log=("chi",))
    np.testing.assert_array_equal(a.logs["chi"], b.logs["chi"])
    np.testing.assert_array_equal(a.rotor_thrust, b.rotor_thrust)
    with pytest.raises(ConfigError, match="one plant"):
        sim.run_batch(specs, model=quadx, actuation="ideal")


@pytest.mark.tools("cc")
def test_the_compiled_rollout_refuses_a_sim_without_its_plant_state(quadx):
    from amv_codegen.sim import compiled_loop

    spec = build_run_spec(model=quadx, duration=0.05)
    loop = compiled_loop.load_loop(quadx)
    params, config, sim0, n = compiled_loop.pack_spec(loop, spec)
    assert sim0.size == loop.sim_layout.size + quadx.rotor_count + 1
    log = loop.new_log(n, "rotors")
    with pytest.raises(ValueError, match="rotors plant's state"):
        loop.rollout(params, config, compiled_loop.pack_target(spec.target), sim0[:loop.sim_layout.size], log, n)
    assert loop.rollout(params, config, compiled_loop.pack_target(spec.target), sim0, log, n) == "done"
    assert np.all(log["rotor_thrust"] > 0.0)
