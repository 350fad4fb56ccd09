"""The rotor plant: allocated, lagged, clipped rotor thrusts drive the closed loop (actuation="rotors")."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from amv_codegen.runtime.model import Model, default_model_dir, load_model
from amv_codegen.sim.core import run
from amv_codegen.spec.config import ConfigError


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
    # rotors pushing along x_B / y_B: the C rollout has no plant for them, the Python loop flies them
    tilted = _with_rotors(quadx, axis=(0.0, 0.1736481776669303, 0.984807753012208))
    with pytest.warns(RuntimeWarning, match="no rotor plant"):
        assert run(model=tilted, duration=0.01).actuation == "rotors"


@pytest.mark.tools("cc")
def test_the_c_rollout_flies_the_rotor_plant_as_the_python_loop(quadx):
    c = run(model=quadx, duration=2.0)
    py = run(model=quadx, duration=2.0, backend="python")
    assert c.actuation == "rotors" and c.status == "ok" and c.rotor_thrust.shape == py.rotor_thrust.shape
    np.testing.assert_allclose(c.chi, py.chi, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.dchi, py.dchi, rtol=0, atol=1e-11)
    for name in ("rotor_thrust", "rotor_thrust_cmd", "achieved_wrench"):
        np.testing.assert_allclose(getattr(c, name), getattr(py, name), rtol=0, atol=1e-11)
    np.testing.assert_array_equal(c.rotor_saturation, py.rotor_saturation)


@pytest.mark.tools("cc")
@pytest.mark.parametrize("integrator", ["euler", "semi_implicit_euler"])
def test_every_integrator_advances_the_rotor_states_in_c_as_in_python(quadx, integrator):
    c = run(model=quadx, duration=0.3, integrator=integrator)
    py = run(model=quadx, duration=0.3, integrator=integrator, backend="python")
    np.testing.assert_allclose(c.chi, py.chi, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.rotor_thrust, py.rotor_thrust, rtol=0, atol=1e-11)


@pytest.mark.tools("cc")
def test_a_saturating_target_in_c_reports_the_same_saturation(quadx):
    # a 1.2 rad yaw step asks for more yaw moment than the quadrotor's drag moments give
    target = [0.77587, 0.5, 1.3816, 1.2, 0.0, 0.0]
    c = run(model=quadx, duration=0.5, target=target)
    py = run(model=quadx, duration=0.5, target=target, backend="python")
    assert c.rotor_saturated.sum() > 100
    np.testing.assert_array_equal(c.rotor_saturation, py.rotor_saturation)
    np.testing.assert_allclose(c.rotor_thrust_cmd, py.rotor_thrust_cmd, rtol=0, atol=1e-10)
    assert np.all(c.rotor_thrust_cmd <= 12.0) and np.all(c.rotor_thrust_cmd >= 0.0)
    sat = c.rotor_saturated
    cmd_w = np.einsum("ij,kj->ki", quadx.rotor_wrench_matrix(), c.rotor_thrust_cmd[sat])
    np.testing.assert_allclose(cmd_w[:, 3:5], c.body_moment[sat, :2], atol=1e-9)  # roll, pitch delivered
    assert np.all(np.abs(cmd_w[:, 5]) < np.abs(c.body_moment[sat, 2]))  # yaw cut


def test_rotors_other_than_the_generated_ones_fly_in_python(quadx):
    tight = _with_rotors(quadx, thrust_max=5.6)
    with pytest.warns(RuntimeWarning, match="other than the generated ones"):
        res = run(model=tight, duration=0.05)
    assert np.all(res.rotor_thrust <= 5.6)


def test_a_rotor_run_directory_has_the_rotor_figure(quadx, tmp_path):
    from amv_codegen.sim import rundir
    from amv_codegen.sim import plots

    res = run(model=quadx, duration=0.2, target=[0.77587, 0.5, 1.3816, 1.2, 0.0, 0.0])
    lo, hi = res.rotor_limits
    assert np.all(lo == 0.0) and np.all(hi == 12.0)
    written = rundir.write_run(res, tmp_path / "run", figures=True)
    assert plots.ROTOR_FIGURE in written and (tmp_path / "run" / plots.ROTOR_FIGURE).stat().st_size > 10_000
    ideal = run(model=quadx, duration=0.05, actuation="ideal")
    assert plots.ROTOR_FIGURE not in plots.figure_makers(ideal)


@pytest.mark.tools("cc")
def test_run_batch_flies_the_rotor_plant_as_sim_run(quadx):
    from amv_codegen.sim.batch import run_batch

    targets = [[0.77587, 0.5, 1.3816], [0.6, 0.4, 1.5, 0.8, 0.0, 0.0]]
    res = run_batch(targets=targets, model=quadx, duration=0.3, threads=2)
    assert res.actuation == "rotors" and res.rotor_thrust.shape == (2, 4)
    for i, tgt in enumerate(targets):
        one = run(model=quadx, duration=0.3, target=tgt)
        np.testing.assert_array_equal(res.chi[i], one.chi[-1])  # the same C, bit for bit
        np.testing.assert_array_equal(res.rotor_thrust[i], one.rotor_thrust[-1])
    ideal = run_batch(targets=targets[:1], model=quadx, duration=0.3, actuation="ideal")
    assert ideal.rotor_thrust is None
    np.testing.assert_array_equal(ideal.chi[0], run(model=quadx, duration=0.3, actuation="ideal").chi[-1])
    with pytest.raises(ConfigError, match="no rotor plant"):
        run_batch(targets=targets[:1], model=_with_rotors(quadx, thrust_max=5.6), duration=0.01)


def test_the_command_line_batch_flies_rotors(quadx, tmp_path):
    import json

    from amv_codegen.cli import sim as cli

    targets = tmp_path / "targets.txt"
    targets.write_text("0.7 0.5 1.4\n0.8 0.5 1.4\n")
    assert cli.main(["--model", str(quadx.directory), "--batch", str(targets), "--duration", "0.05", "--quiet",
                     "--out", str(tmp_path / "b")]) == 0
    assert np.load(tmp_path / "b" / "batch.npz")["rotor_thrust"].shape == (2, 4)
    assert json.loads((tmp_path / "b" / "batch_summary.json").read_text())["actuation"] == "rotors"


# --------------------------------------------------------------------------- six rotors: the pseudo-inverse path

def _derive(tmp_path_factory, stem: str):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path_factory.mktemp(stem)
    subprocess.run([sys.executable, "-m", "derive", str(root / "tests" / "models" / f"{stem}.toml"),
                    "--out", str(out), "--quiet"], check=True, cwd=root)
    return load_model(out)


@pytest.fixture(scope="module")
def hexa(tmp_path_factory):
    return _derive(tmp_path_factory, "hexa_borinot_rotors")


@pytest.fixture(scope="module")
def tilted(tmp_path_factory):
    return _derive(tmp_path_factory, "hexa_tilted_rotors")


@pytest.mark.tools("cc")
def test_a_hexarotor_flies_its_pseudo_inverse_allocation_in_c_as_in_python(hexa):
    rs = hexa.rotors
    assert hexa.rotor_count == 6 and rs.allocation.shape == (6, 4)
    np.testing.assert_allclose(rs.wrench_matrix[2:] @ rs.allocation, np.eye(4), atol=1e-12)
    # the least-squares thrusts: A = W4^+ (the minimum-norm solution), not just any right inverse
    np.testing.assert_allclose(rs.allocation, np.linalg.pinv(rs.wrench_matrix[2:]), atol=1e-14)
    target = [0.77587, 0.5, 1.3816, 0.6, 0.0, 0.0]  # with a yaw step that saturates the drag moments
    c = run(model=hexa, duration=1.0, target=target)
    py = run(model=hexa, duration=1.0, target=target, backend="python")
    assert c.status == py.status == "ok" and c.rotor_thrust.shape[1] == 6
    assert c.rotor_saturated.any()
    np.testing.assert_allclose(c.chi, py.chi, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.rotor_thrust, py.rotor_thrust, rtol=0, atol=1e-11)
    np.testing.assert_array_equal(c.rotor_saturation, py.rotor_saturation)
    assert np.all(c.rotor_thrust <= 10.0) and np.all(c.rotor_thrust >= 0.0)
    np.testing.assert_allclose(c.rotor_speed, np.sqrt(c.rotor_thrust / 4.1384e-6))


@pytest.mark.tools("gcc")
@pytest.mark.parametrize("double", [False, True], ids=["float", "double"])
def test_the_hexarotor_firmware_builds_warning_free(hexa, tmp_path, double):
    from amv_codegen.contract import names
    from derive import firmware_check as fc

    fw = hexa.directory / "firmware"
    macro = f"-D{names.macro_prefix(hexa.name)}PACKED_API"
    fc.compile_objects(fw, tmp_path, cc="gcc", flags=(*fc.WARN_FLAGS, "-O2", macro, *fc.scalar_flags(double)))


@pytest.mark.tools("cc")
def test_tilted_rotors_push_sideways_in_c_as_in_python(tilted):
    """A force along x_B enters the C plant through forward_dynamics as R_b F, the moments as W(eta)^T M."""
    W = tilted.rotor_wrench_matrix()
    assert np.abs(W[:2]).max() > 0.1
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # flown in C: no fallback warning
        c = run(model=tilted, duration=2.0)
    py = run(model=tilted, duration=2.0, backend="python")
    assert c.status == py.status == "ok"
    assert np.abs(c.achieved_wrench[:, 0]).min() > 0.2  # the forward tilt: about 2 % of the thrust along x_B
    np.testing.assert_allclose(c.chi, py.chi, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.rotor_thrust, py.rotor_thrust, rtol=0, atol=1e-11)
    # the controller leans back against the forward push: a lean the ideal wrench would not need
    ideal = run(model=tilted, duration=2.0, actuation="ideal")
    assert c.chi[-1, 4] < -0.01 and abs(ideal.chi[-1, 4]) < 0.005


@pytest.mark.tools("cc")
def test_commands_held_over_several_steps_lag_the_rotors_alike_in_c_and_python(quadx):
    from amv_codegen.spec.config import config_from_spec

    scn = dataclasses.replace(config_from_spec(quadx.spec).scenario, control_every=3, dt=0.0005, duration=0.6)
    c = run(scn, model=quadx)
    py = run(scn, model=quadx, backend="python")
    assert c.t.size == 401
    np.testing.assert_allclose(c.chi, py.chi, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.rotor_thrust, py.rotor_thrust, rtol=0, atol=1e-11)
    # three RK4 steps of h = 0.5 ms per period: f+ = f_cmd + R(h/tau)^3 (f - f_cmd)
    z = 0.0005 / 0.02
    R = (1 - z + z**2 / 2 - z**3 / 6 + z**4 / 24) ** 3
    f, fc = py.rotor_thrust, py.rotor_thrust_cmd
    np.testing.assert_allclose(f[1:], fc[:-1] + R * (f[:-1] - fc[:-1]), rtol=0, atol=1e-12)
