"""Gain tuning (amv_codegen.analysis.tune): same structure, stability-constrained, small budgets."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from amv_codegen.runtime.model import load_model
from amv_codegen.spec.config import Gains, config_from_spec, load_gains
from amv_codegen.laws import Target
from amv_codegen.analysis.stability import ClosedLoopCasadi, find_equilibrium, whole_loop
from amv_codegen.analysis.tune import STABILITY_PENALTY, Tuner, gains_from_params, gains_toml, main, params_from_gains, perturbed_inertial, simulate


@pytest.fixture(scope="module")
def model():
    return load_model()


def test_published_gains_round_trip_through_the_search_space(model):
    pub = config_from_spec(model.spec).gains
    assert gains_from_params(params_from_gains(pub)) == pub
    assert pub == Gains()  # the published defaults are untouched


def test_simulate_matches_sim_run(model):
    from amv_codegen.sim import run

    tuner = Tuner(model, horizon=2.0, robust=None)
    r = simulate(model, tuner.published, tuner.search_scenario)
    ref = run(model=model, duration=2.0)
    assert r["status"] == "ok"
    assert np.allclose(r["ee_err"], ref.ee_pos_err, atol=1e-12)


def test_small_budget_improves_cost_and_returns_a_stable_gain_set(model):
    tuner = Tuner(model, horizon=4.0, robust=None, margin=0.05)
    pub = tuner.published
    J_pub, viol_pub = tuner.cost_of_run(simulate(model, pub, tuner.search_scenario))
    best = tuner.search(budget=40, seed=0, popsize=8)
    assert best.feasible
    assert best.cost < J_pub
    assert best.cost < STABILITY_PENALTY
    # independent check of the returned gains: the whole closed loop is Hurwitz with the margin, and sampled-stable
    scn = tuner.scenario
    tgt = Target(scn.ee_position_desired, scn.ee_euler_desired)
    cl = ClosedLoopCasadi(model, best.gains, target=tgt, dt=scn.control_period)
    w = whole_loop(cl, find_equilibrium(cl, tuner._x0))
    assert w["max_real_part"] <= -0.05
    assert w["sampled"]["spectral_radius"] < 1.0
    # every feasible evaluation was stable with the margin
    for e in tuner.history:
        if e.feasible:
            assert e.stability["stable_with_margin"]
    # the published gains are still the defaults
    assert config_from_spec(model.spec).gains == Gains()


def test_never_returns_an_unstable_gain_set(model):
    tuner = Tuner(model, horizon=1.0, robust=None, margin=1e3)  # no gain set of the box meets this margin
    with pytest.raises(RuntimeError, match="no feasible"):
        tuner.search(budget=12, popsize=6)
    assert tuner.history and all(not e.feasible for e in tuner.history)


def test_perturbed_inertial_needs_parametric_model(model):
    with pytest.raises(ValueError, match="parametric"):
        perturbed_inertial(model, 1.2, 0.8)


def test_gains_toml_loads_back(tmp_path):
    g = gains_from_params(params_from_gains(Gains()) * 1.3)
    f = tmp_path / "g.toml"
    f.write_text(gains_toml(g))
    assert load_gains(f) == g


def test_cli_small_run(tmp_path):
    out = tmp_path / "tune"
    rc = main(["--budget", "40", "--popsize", "8", "--horizon", "4", "--robust", "0", "--no-derive",
               "--no-stability-report", "--quiet", "--out", str(out)])
    assert rc == 0
    d = json.loads((out / "tune.json").read_text())
    assert d["tuned"]["stability"]["max_real_part"] <= -0.05
    assert d["published"]["figures"]["time_below_1cm_s"] == pytest.approx(62.734, abs=0.5)
    assert load_gains(out / "tuned_gains.toml") == gains_from_params(params_from_gains(load_gains(out / "tuned_gains.toml")))
    assert (out / "tune.md").read_text().startswith("# Gain tuning")


@pytest.mark.parametrize("argv", [["--budget", "0"], ["--horizon", "-1"], ["--robust", "1.5"], ["--margin", "nan"],
                                  ["--thrust-range", "1.2", "2"], ["--model", "/nonexistent"], ["--bogus"]])
def test_cli_bad_input_exits_2(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert argv[0] in err or argv[-1] in err, err  # the message names the option or the value


def test_cli_help(capsys):
    assert main(["--help"]) == 0
    assert "Hurwitz" in capsys.readouterr().out
    assert math.isfinite(STABILITY_PENALTY)


def test_perturbed_inertial_scales_arm_mass_and_base_inertia():
    from types import SimpleNamespace

    base = [2.0, 1.24, 1.24, 2.48, 0.0, 0.0, 0.0]
    link = [0.07, 0.08, 0.0, 0.0, 5e-6, 1.8e-4, 1.8e-4, 0.0, 0.0, 0.0]
    fake = SimpleNamespace(inertial=np.array(base + link), manifest={"inertial_defaults": base + link}, n_joints=1)
    p = perturbed_inertial(fake, 1.2, 0.8)
    assert p[0] == 2.0 and np.allclose(p[1:4], 0.8 * np.array(base[1:4]))
    assert p[7] == pytest.approx(0.084) and np.allclose(p[8:11], link[1:4])  # CoM unchanged
    assert np.allclose(p[11:17], 1.2 * np.array(link[4:10]))


def test_module_entry_point():
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "amv_codegen.analysis.tune", "--budget", "0"], capture_output=True, text=True)
    assert proc.returncode == 2 and "--budget" in proc.stderr
