"""The rotor plant: allocated, lagged, clipped rotor thrusts drive the closed loop (actuation="rotors")."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from amv_codegen.runtime.model import Model, default_model_dir, load_model
from amv_codegen.sim.core import run
from amv_codegen.spec.config import ConfigError


@pytest.fixture(scope="module")
def quadx():
    return load_model(default_model_dir().parent / "pelican_2dof_quadx")


def _with_rotors(m, **change):
    """The same generated model with every rotor's fields changed (the plant is not generated code)."""
    spec = dataclasses.replace(m.spec, rotors=tuple(dataclasses.replace(r, **change) for r in m.spec.rotors))
    return Model(m.directory, m.manifest, spec, m._f, m.payload, m.inertial)


def test_without_lag_or_saturation_rotors_fly_the_ideal_trajectory(quadx):
    ideal = run(model=quadx, duration=1.0, backend="python", actuation="ideal")
    free = _with_rotors(quadx, time_constant=0.0, thrust_max=1e3)
    rot = run(model=free, duration=1.0, backend="python")
    assert rot.actuation == "rotors" and ideal.actuation == "ideal" and ideal.rotor_thrust is None
    assert not rot.rotor_saturated.any()
    np.testing.assert_allclose(rot.chi, ideal.chi, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rot.dchi, ideal.dchi, rtol=0, atol=1e-9)
    # the achieved wrench is the commanded one: thrust along z_B and the three moments
    np.testing.assert_allclose(rot.achieved_wrench[:, 2], ideal.thrust, atol=1e-9)
    np.testing.assert_allclose(rot.achieved_wrench[:, 3:], ideal.body_moment, atol=1e-9)


def test_the_motor_lag_makes_a_different_but_stable_flight(quadx):
    rot = run(model=quadx, duration=2.0, backend="python")
    ideal = run(model=quadx, duration=2.0, backend="python", actuation="ideal")
    assert rot.status == "ok" and rot.rotor_thrust.shape == (rot.t.size, 4)
    assert 1e-6 < np.abs(rot.chi - ideal.chi).max() < 0.05
    # the lag df/dt = (f_cmd - f) / tau, advanced by the scenario's RK4 step: f+ = f_cmd + R(h/tau) (f - f_cmd)
    z = rot.scenario.dt / 0.02
    R = 1 - z + z**2 / 2 - z**3 / 6 + z**4 / 24
    f, fc = rot.rotor_thrust, rot.rotor_thrust_cmd
    np.testing.assert_allclose(f[1:], fc[:-1] + R * (f[:-1] - fc[:-1]), rtol=0, atol=1e-12)
    assert np.abs(f[1:] - fc[1:]).max() > 0.1  # it trails its command
    np.testing.assert_allclose(rot.rotor_speed, np.sqrt(rot.rotor_thrust / 5.6e-6))


def test_a_saturating_target_keeps_every_thrust_within_limits_and_yaw_gives_way(quadx):
    tight = _with_rotors(quadx, time_constant=0.0, thrust_max=5.6)  # hover is 5.17 N per rotor
    res = run(model=tight, duration=1.5, backend="python", target=[0.77587, 0.5, 1.3816, 1.2, 0.0, 0.0])
    lo, hi = tight.rotors.thrust_min, tight.rotors.thrust_max
    for a in (res.rotor_thrust, res.rotor_thrust_cmd):
        assert np.all(a >= lo) and np.all(a <= hi)
    sat = res.rotor_saturated
    assert sat.sum() > 10
    # in saturated periods roll and pitch are delivered as commanded and yaw is cut
    w = res.achieved_wrench[sat]
    m = res.body_moment[sat]
    np.testing.assert_allclose(w[:, 3:5], m[:, :2], atol=1e-9)
    assert np.all(np.abs(w[:, 5]) <= np.abs(m[:, 2]) + 1e-12) and np.any(np.abs(w[:, 5]) < 0.9 * np.abs(m[:, 2]))


def test_actuation_is_checked(quadx, model):
    with pytest.raises(ConfigError, match="no \\[\\[rotor\\]\\] tables"):
        run(model=model, duration=0.01, actuation="rotors")
    with pytest.raises(ConfigError, match="'rotors' or 'ideal'"):
        run(model=quadx, duration=0.01, actuation="motors")
    with pytest.warns(UserWarning, match="no rotor plant"):
        assert run(model=quadx, duration=0.01).actuation == "rotors"


def test_the_command_line_flies_rotors_and_writes_their_log(quadx, tmp_path):
    import json

    from amv_codegen.cli import sim as cli

    base = ["--model", str(quadx.directory), "--duration", "0.05", "--quiet", "--backend", "python"]
    assert cli.main(base + ["--out", str(tmp_path / "rot")]) == 0
    assert cli.main(base + ["--actuation", "ideal", "--out", str(tmp_path / "ideal")]) == 0
    rot, ideal = np.load(tmp_path / "rot" / "log.npz"), np.load(tmp_path / "ideal" / "log.npz")
    assert {"rotor_thrust", "rotor_thrust_cmd", "rotor_saturation", "achieved_wrench", "rotor_speed"} <= set(rot.files)
    assert not any(k.startswith("rotor") for k in ideal.files)
    assert rot["rotor_thrust"].shape == (rot["t"].size, 4)
    summary = json.loads((tmp_path / "rot" / "summary.json").read_text())
    assert summary["actuation"] == "rotors" and len(summary["rotor_saturated_count"]) == 4
    assert "actuation" not in json.loads((tmp_path / "ideal" / "summary.json").read_text())
