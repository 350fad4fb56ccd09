"""The rotor plant in the linearised closed loop (``actuation="rotors"``, ``amv-stability --actuation rotors``).

The vehicle is tests/models/hexa_tilted_lag.toml: the benchmark on a hexarotor with +-20 deg tilted
rotors and a 30 ms motor lag, and the same with 20 ms (written here).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from amv_codegen import sim
from amv_codegen.analysis import stability as S
from amv_codegen.cli import stability as cli
from amv_codegen.laws.clik import _euler_zyx
from amv_codegen.laws.hierarchy import Target
from amv_codegen.runtime.model import load_model
from amv_codegen.spec.config import config_from_spec

ROOT = Path(__file__).resolve().parents[1]
SOURCE = ROOT / "tests" / "models" / "hexa_tilted_lag.toml"


def _derive(tmp_path_factory, tau_ms: int):
    out = tmp_path_factory.mktemp(f"lag{tau_ms}")
    text = SOURCE.read_text().replace("time_constant = 0.030", f"time_constant = {tau_ms / 1000:.3f}")
    src = out / f"hexa_tilted_lag{tau_ms}.toml"
    src.write_text(text.replace('name = "hexa_tilted_lag"', f'name = "hexa_tilted_lag{tau_ms}"'))
    subprocess.run([sys.executable, "-m", "derive", str(src), "--out", str(out), "--quiet"], check=True, cwd=ROOT)
    return load_model(out / f"hexa_tilted_lag{tau_ms}")


@pytest.fixture(scope="module")
def lag30(tmp_path_factory):
    return _derive(tmp_path_factory, 30)


@pytest.fixture(scope="module")
def lag20(tmp_path_factory):
    return _derive(tmp_path_factory, 20)


def _step_target(model):
    """1 mm along x from the EE's start pose (hover at 2 m, arm at q = 0)."""
    chi0 = np.zeros(model.nq)
    chi0[2] = 2.0
    p, R = model.ee_pose(chi0)
    return Target(p + [1e-3, 0.0, 0.0], _euler_zyx(R))


def _loop(model, actuation, **kw):
    cfg = config_from_spec(model.spec)
    scn = cfg.scenario
    cl = S.ClosedLoopCasadi(model, cfg.gains, target=_step_target(model), dt=scn.control_period,
                            integrator=scn.integrator, options=cfg.options, actuation=actuation, **kw)
    return cl, S.find_equilibrium(cl, S._initial_state(cl, scn))


def test_the_30ms_hexarotor_diverges_from_a_1mm_step_and_the_20ms_one_flies(lag30, lag20):
    tgt = _step_target(lag30)
    x = np.concatenate([tgt.position, tgt.euler])
    r30 = sim.run(model=lag30, duration=2.0, target=x)
    r20 = sim.run(model=lag20, duration=2.0, target=x)
    assert r30.status == "diverged" and r30.t[-1] < 2.0
    assert r20.status == "ok" and r20.ee_pos_err_norm.max() < 0.05


def test_the_ideal_linearisation_misses_the_lag_and_the_rotor_one_sees_it(lag30):
    cl_i, xi = _loop(lag30, "ideal")
    cl_r, xr = _loop(lag30, "rotors")
    assert cl_r.nx == cl_i.nx + 6 and cl_r.state_names()[-6:] == [f"f{i}" for i in range(1, 7)]
    wi, wr = S.whole_loop(cl_i, xi), S.whole_loop(cl_r, xr)
    assert wi["locally_asymptotically_stable"] and wi["sampled"]["stable"]
    assert not wr["locally_asymptotically_stable"] and not wr["sampled"]["stable"]
    # at the equilibrium the thrusts are the allocation of the commands, and the base pitches against
    # the rotors' push along x_B (their 1 deg cant), which the ideal wrench does not have
    cmd = np.asarray(cl_r.aux(xr)[0]).ravel()
    np.testing.assert_allclose(xr[cl_i.nx:], lag30.rotors.allocation @ cmd[:4], atol=1e-9)
    assert abs(xi[4]) < 1e-9 and xr[4] < -0.01
    # the unstable pair is the yaw mode (sqrt(3 / 2.48) = 1.1 rad/s with the published yaw gains)
    re, im = wr["dominant_eigenvalue"]
    assert re > 0 and abs(abs(im) - 1.1) < 0.05


def test_the_lag_margin_lies_between_the_ideal_and_the_models_lag(lag30):
    cl, x = _loop(lag30, "rotors")
    m = S.lag_margin(cl, x)
    assert m["rho"] > 1.0 and m["growth_rate_1_s"] > 0.0
    assert 0.003 < m["time_constant_max_s"] < 0.020
    assert cl.time_constant_scale == 1.0  # restored
    below = cl.set_time_constant_scale(0.9 * m["scale_max_stable"]).spectral_radius(x, cl.dt)
    above = cl.set_time_constant_scale(1.1 * m["scale_max_stable"]).spectral_radius(x, cl.dt)
    assert below < 1.0 < above


def test_the_rotor_linearisation_predicts_the_simulated_growth_at_20ms(lag20):
    # linearly unstable at 20 ms too, only slowly: the yaw oscillation of a long run grows as predicted
    cl, x = _loop(lag20, "rotors")
    rate = S.lag_margin(cl, x)["growth_rate_1_s"]
    tgt = _step_target(lag20)
    r = sim.run(model=lag20, duration=250.0, target=np.concatenate([tgt.position, tgt.euler]))
    assert r.status == "ok"
    yaw = r.chi[:, 3]
    amp = [np.ptp(yaw[(r.t >= a) & (r.t < a + 50.0)]) for a in (50.0, 200.0)]
    measured = np.log(amp[1] / amp[0]) / 150.0
    assert 0.004 < rate < 0.01
    assert abs(measured - rate) < 0.15 * rate


def test_cli_actuation_rotors_reports_the_unstable_loop_and_its_margin(lag30, tmp_path, capsys):
    code = cli.main(["--model", str(lag30.directory), "--actuation", "rotors", "--duration", "1", "--no-plot",
                     "--out", str(tmp_path / "st")])
    assert code == 0
    d = json.loads((tmp_path / "st" / "stability.json").read_text())
    assert d["actuation"] == "rotors" and not d["whole_loop"]["sampled"]["stable"]
    assert d["lag_margin"]["time_constant_s"] == pytest.approx(0.030)
    out = capsys.readouterr().out
    assert "motor lag (30.0 ms" in out and "UNSTABLE" in out and "stable for motor time constants up to" in out


def test_cli_actuation_rotors_refuses_a_model_without_rotors(tmp_path, capsys):
    code = cli.main(["--actuation", "rotors", "--out", str(tmp_path / "st")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("error: --actuation rotors")
    assert not (tmp_path / "st").exists()


#: The gains `amv-tune --actuation rotors --robust 0 --budget 30 --horizon 20` found for the 30 ms vehicle
#: (seed 0; docs/rotors.md, "Motor lag in the analysis"), rounded.
TUNED_30MS = {
    "roll_pitch": {"kp": 30.065, "kd": 6.0426},
    "yaw": {"kp": -0.91565, "ki": 0.62732, "kd": 3.4013},
    "xy": {"kp": [0.86920, -0.86920], "ki": [0.14225, 0.14225], "kd": [3.5731, 3.5731], "kdd": [0.74025, 0.74025]},
    "z": {"kp": 2.4362, "ki": 0.088184, "kd": 0.69550, "kdd": 0.11422},
    "joint": {"kp": 1.0, "kp1": 62.065, "kd": 0.11598},
    "clik": {"k": [1.1470] * 6},
}


def test_tuner_with_rotors_checks_the_lag_corners_and_flies_the_rotor_plant(lag30):
    from amv_codegen.analysis.tune import Tuner, simulate
    from amv_codegen.spec.config import gains_from_dict

    tuner = Tuner(lag30, horizon=2.0, robust=None, actuation="rotors", lag_robust=0.3)
    assert [name for name, _ in tuner.checks] == ["nominal", "motor lag x0.7", "motor lag x1.3"]
    assert [c.time_constant_scale for _, c in tuner.checks] == [1.0, 0.7, 1.3]
    published = tuner.stability(tuner.published)
    assert not published["stable_with_margin"] and published["max_real_part"] > 0.0  # the yaw mode
    tuned = gains_from_dict(TUNED_30MS)
    st = tuner.stability(tuned)
    assert st["stable_with_margin"] and all(c["max_real_part"] < -0.05 for c in st["cases"].values())
    run = tuner._simulate(lag30, tuned, tuner.search_scenario)
    ideal = simulate(lag30, tuned, tuner.search_scenario, rotors=False)
    assert run["status"] == ideal["status"] == "ok" and run["t"].size == 2001
    assert np.abs(run["ee_err"] - ideal["ee_err"]).max() > 1e-4  # the runs fly the rotor plant


def test_the_tuned_gains_fly_the_30ms_vehicle_to_1cm(lag30):
    from amv_codegen.spec.config import gains_from_dict

    r = sim.run(model=lag30, gains=gains_from_dict(TUNED_30MS), duration=30.0)
    assert r.status == "ok" and r.actuation == "rotors"
    t = r.settling_time(0.01)
    assert t is not None and t < 30.0


def test_cli_tune_actuation_rotors_refuses_a_model_without_rotors(tmp_path, capsys):
    from amv_codegen.cli import tune

    code = tune.main(["--actuation", "rotors", "--budget", "1", "--out", str(tmp_path / "t")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("error: --actuation rotors")
    assert not (tmp_path / "t").exists()
