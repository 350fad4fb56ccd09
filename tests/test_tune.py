"""Gain tuning (amv_codegen.analysis.tune, command line amv_codegen.cli.tune): same structure, stability-constrained, small budgets."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from amv_codegen.runtime.model import load_model
from amv_codegen.spec.config import Gains, Limits, config_from_spec, gains_from_dict, load_gains
from amv_codegen.laws import Target
from amv_codegen.analysis.stability import ClosedLoopCasadi, find_equilibrium, whole_loop
from amv_codegen.analysis.tune import STABILITY_PENALTY, Tuner, gains_from_params, params_from_gains, perturbed_inertial, simulate, tuning_limits
from amv_codegen.cli.tune import main
from amv_codegen.spec.config import gains_to_toml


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


def test_tuned_gains_file_loads_back(tmp_path):
    gains = gains_from_params(params_from_gains(Gains()) * 1.3)
    f = tmp_path / "g.toml"
    f.write_text(gains_to_toml(gains))
    assert load_gains(f) == gains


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

    proc = subprocess.run([sys.executable, "-m", "amv_codegen.cli.tune", "--budget", "0"], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr == "error: --budget must be >= 1, got 0\n"


def test_cli_writes_the_default_run_directory_only_on_success(model, tmp_path, monkeypatch, capsys):
    import re

    monkeypatch.chdir(tmp_path)
    fast = ["--budget", "1", "--popsize", "2", "--horizon", "1", "--robust", "0", "--no-stability-report", "--quiet"]
    assert main(fast + ["--margin", "1000"]) == 1  # no gain set meets this margin
    assert capsys.readouterr().err == ("error: tuning failed: no feasible gain set found within the budget (0 simulated "
                                       "candidates, 50 rejected by the stability check); a larger --budget or a "
                                       "smaller --margin may find one\n")
    assert not (tmp_path / "runs").exists()
    assert main(fast + ["--margin", "1e-6"]) == 0
    (run,) = (tmp_path / "runs").iterdir()
    assert re.fullmatch(r"tune-\d{8}-\d{6}(-\d+)?", run.name)
    assert sorted(p.name for p in run.iterdir()) == ["tune.json", "tune.md", "tuned_gains.toml"]
    d = json.loads((run / "tune.json").read_text())
    assert (run / "tuned_gains.toml").read_text() == d["tuned_gains_toml"]
    assert load_gains(run / "tuned_gains.toml") == gains_from_dict(d["tuned"]["gains"])


def _fake_run(calls, *, stderr="error: boom"):
    import subprocess

    def run(cmd, **kw):
        calls.append((cmd, kw))
        raise subprocess.CalledProcessError(2, cmd, output="", stderr=f"some output\n{stderr}\n")

    return run


def test_derive_runs_as_a_module_into_the_run_directory(model, tmp_path, monkeypatch, capsys):
    import sys
    from pathlib import Path

    from amv_codegen.cli import tune as tune_cli

    calls = []
    monkeypatch.setattr(tune_cli.subprocess, "run", _fake_run(calls))
    monkeypatch.chdir(tmp_path)  # the working directory plays no part
    cache = tmp_path / "out" / tune_cli.PARAMETRIC_DIR
    assert tune_cli._derive_parametric(model, cache) is None
    ((cmd, kw),) = calls
    assert cmd[:3] == [sys.executable, "-m", "derive"] and Path(cmd[3]).name == f"{model.name}.toml"
    assert cmd[4:] == ["--out", str(cache), "--parametric-inertia", "--quiet"]
    assert kw["check"] is True and "cwd" not in kw
    import derive

    assert kw["env"]["PYTHONPATH"].split(os.pathsep)[0] == str(Path(derive.__file__).resolve().parents[1])
    err = capsys.readouterr().err
    assert err == "warning: could not derive a --parametric-inertia model (error: boom); robust checks skipped\n"
    assert not (tmp_path / "runs").exists()


def test_derive_is_skipped_when_not_installed(model, tmp_path, monkeypatch, capsys):
    import importlib.util

    from amv_codegen.cli import tune as tune_cli

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "derive" else real(name, *a))
    monkeypatch.setattr(tune_cli.subprocess, "run", _fake_run(calls := []))
    assert tune_cli._derive_parametric(model, tmp_path / "cache") is None
    assert calls == []
    assert "derive package is not importable" in capsys.readouterr().err


def test_derived_model_in_the_cache_is_reused(model, tmp_path, monkeypatch):
    import shutil

    from amv_codegen.cli import tune as tune_cli

    shutil.copytree(model.directory, tmp_path / "cache" / model.name)
    monkeypatch.setattr(tune_cli.subprocess, "run", _fake_run(calls := []))
    again = tune_cli._derive_parametric(model, tmp_path / "cache")
    assert calls == [] and again is not None and again.name == model.name


@pytest.mark.parametrize("args, option", [(["--tilt-max-deg", "100"], "--tilt-max-deg"),
                                          (["--seed", "-1"], "--seed"),
                                          (["--thrust-range", "1.2", "0.8"], "--thrust-range"),
                                          (["--tau-z", "-1"], "--tau-z")])
def test_cli_rejects_limits_outside_their_range_naming_the_option(tmp_path, args, option):
    proc = subprocess.run([sys.executable, "-m", "amv_codegen.cli.tune", "--budget", "1", "--no-derive",
                           "--out", str(tmp_path / "run"), *args], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith(f"error: {option}")
    assert not (tmp_path / "run").exists()


def test_tuning_limits_are_the_package_limits_type(model):
    lim = tuning_limits(model.total_mass, model.gravity_accel)
    assert isinstance(lim, Limits)
    mg = model.total_mass * model.gravity_accel
    assert lim.thrust == pytest.approx((0.5 * mg, 1.5 * mg))
    assert lim.tilt == pytest.approx(math.radians(15.0))


def test_searched_parameters_name_gains_of_the_one_layout():
    """The search space names its parameters by the C fields of spec.gains.GAIN_LAYOUT (no layout of its own)."""
    from amv_codegen.analysis.tune import PARAMETERS
    from amv_codegen.spec.gains import GAIN_LAYOUT

    names = {e.c_field for e in GAIN_LAYOUT}
    assert {p[0] for p in PARAMETERS} <= names
    assert all(0.0 < lo < hi for _, lo, hi in PARAMETERS)


# --------------------------------------------------------------------------- issue 12, item 7: readable, bounded, honest


def test_budget_bounds_the_simulated_candidates(model):
    """--budget is a hard bound on simulations, also when a generation does not divide it; rejections are counted apart."""
    from amv_codegen.analysis.tune import CHEAP_FACTOR

    tuner = Tuner(model, horizon=0.5, robust=None, margin=1e-4)
    calls = []
    tuner.search(budget=7, popsize=4, progress=lambda used, best, improved: calls.append((used, improved)))
    st = tuner.search_stats
    simulated = sum(1 for e in tuner.history if e.figures)
    assert st["simulated"] == simulated == 7
    assert st["rejected_by_stability"] == len(tuner.history) - simulated <= CHEAP_FACTOR * 7
    # progress: never past the budget, once per improvement or per quarter without one
    assert all(used <= 7 for used, _ in calls)
    assert len(calls) <= sum(1 for e in tuner.history if e.feasible) + 4


def test_weak_result_is_named():
    from amv_codegen.analysis.tune import weak_result

    assert "nothing better" in weak_result(10.0, 10.0, simulated=5, best_is_published=True)
    assert "only 5% below" in weak_result(9.5, 10.0, simulated=5, best_is_published=False)
    assert weak_result(5.0, 10.0, simulated=5, best_is_published=False) is None


def test_check_targets_turn_and_lengthen_the_step(model):
    from amv_codegen.analysis.tune import CHECK_TARGETS, check_targets

    scn = config_from_spec(model.spec).scenario
    chi0 = np.concatenate([scn.base_position0, scn.base_euler0, np.zeros(model.n_joints)])
    ee0 = model.ee_pose(chi0)[0]
    d = np.asarray(scn.ee_position_desired) - ee0
    got = check_targets(model, scn)
    assert [label for label, _ in got] == [c[0] for c in CHECK_TARGETS]
    for (label, pos), (_, _, scale) in zip(got, CHECK_TARGETS):
        step = pos - ee0
        assert np.linalg.norm(step[:2]) == pytest.approx(scale * np.linalg.norm(d[:2]))
        assert step[2] == pytest.approx(scale * d[2])
    assert not np.allclose(got[1][1], scn.ee_position_desired)


def test_check_at_targets_reports_the_tilt_over_the_limit(model):
    tuner = Tuner(model, horizon=0.5, robust=None,
                  limits=tuning_limits(model.total_mass, model.gravity_accel, tilt_deg=1.0))
    res = {c["label"]: c for c in tuner.check_at_targets(tuner.published)}
    # the published gains tilt 0.58 deg at the tuning target, about twice that for a step twice as long
    assert not res["step turned 180 deg"]["limits_exceeded"]
    assert res["step 2x as long"]["figures"]["peak_tilt_deg"] > 1.0
    assert any(x.startswith("peak tilt") and "> 1 deg" in x for x in res["step 2x as long"]["limits_exceeded"])


def test_cli_console_is_readable_and_warns(model, tmp_path, monkeypatch, capsys):
    """One improvement line per improvement, the counts named, a weak result and a limit exceeded elsewhere warned."""
    import re

    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    out = tmp_path / "elsewhere"
    # budget 1: the published gains are the only candidate, so the tuned gains are them (a weak result); a
    # 1 deg tilt limit holds at the tuning target but not for a step twice as long
    assert main(["--budget", "1", "--popsize", "2", "--horizon", "1", "--margin", "1e-4", "--robust", "0",
                 "--no-derive", "--tilt-max-deg", "1", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "warning: the search found nothing better than the published gains in 1 simulated candidate:" in cap.err
    assert "warning: the tuned gains exceed the limits at the check target 'step 2x as long'" in cap.err
    assert "peak tilt" in cap.err and "(published gains there: peak tilt" in cap.err
    assert "tuned peak tilt at the other targets (deg): step turned 90 deg" in cap.out
    assert re.search(r"the 1 deg limit is reached for a step about 1\.\dx as long as the tuning step", cap.out)
    assert re.search(r"search: 1 simulated candidate \(--budget 1\) \+ \d+ rejected by the stability check", cap.out)
    assert "none feasible yet" not in cap.out
    assert not re.search(r"\d\.\d{5,}", cap.out), cap.out  # numbers rounded to what they mean
    d = json.loads((out / "tune.json").read_text())
    assert d["search"]["simulated_candidates"] == 1 and d["weak_result"]
    assert d["tuned"]["check_targets"][-1]["limits_exceeded"]
    # nothing was written into the working directory (no runs/, no cache): everything went under --out
    assert list(cwd.iterdir()) == []
    assert (out / "stability_tuned" / "stability.json").exists()
