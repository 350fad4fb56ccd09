"""Stability analysis (amv_codegen.analysis.stability, command line amv_codegen.cli.stability): eqs. (16)-(22) on the benchmark."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from amv_codegen.runtime.model import load_model
from amv_codegen.spec.config import Gains, Limits, config_from_spec
from amv_codegen.laws import ControllerState, HierarchicalController, Target
from amv_codegen.spec.integrators import INTEGRATORS
from amv_codegen.analysis.stability import ClosedLoopCasadi, analyse, find_equilibrium, fit_envelope_rate, loop_report, loop_systems, lyapunov, python_rhs, whole_loop
from amv_codegen.cli.stability import main


@pytest.fixture(scope="module")
def model():
    return load_model()


@pytest.fixture(scope="module")
def setup(model):
    cfg = config_from_spec(model.spec)
    scn = cfg.scenario
    tgt = Target(scn.ee_position_desired, scn.ee_euler_desired)
    cl = ClosedLoopCasadi(model, cfg.gains, target=tgt, dt=scn.control_period)
    chi0 = np.concatenate([scn.base_position0, scn.base_euler0, np.zeros(model.n_joints)])
    x0 = cl.pack(chi0, np.zeros(model.nq), np.concatenate([chi0[:4], chi0[6:]]), [0, 0], 0, 0)
    x_eq = find_equilibrium(cl, x0)
    return cfg, tgt, cl, x0, x_eq


def _with_yaw_kp(gains: Gains, kp: float) -> Gains:
    return dataclasses.replace(gains, yaw=dataclasses.replace(gains.yaw, kp=kp))


def test_lyapunov_solutions_satisfy_their_equation(setup):
    _, _, cl, _, x_eq = setup
    for L in loop_systems(cl, x_eq):
        ly = lyapunov(L.A)
        assert ly["residual"] < 1e-10, L.name
        assert ly["P_positive_definite"], L.name
        assert ly["lambda_min_Q"] == pytest.approx(1.0)
        assert ly["gain"] == pytest.approx(2 * ly["lambda_max_P"])
    rng = np.random.default_rng(1)
    A = rng.standard_normal((5, 5)) - 4 * np.eye(5)
    Q = np.diag([1.0, 2.0, 3.0, 4.0, 5.0])
    ly = lyapunov(A, Q)
    assert np.max(np.abs(A.T @ ly["P"] + ly["P"] @ A + Q)) < 1e-10
    assert ly["gain"] == pytest.approx(2 * ly["lambda_max_P"] / 1.0)


def test_equilibrium_is_hover_at_target_with_arm_load(setup, model):
    cfg, tgt, cl, _, x_eq = setup
    nq = model.nq
    assert np.max(np.abs(cl.f(x_eq))) < 1e-10
    assert np.allclose(x_eq[nq:2 * nq], 0.0, atol=1e-12)          # at rest
    assert np.allclose(x_eq[3:6], 0.0, atol=1e-9)                  # level, heading kept
    # the pitch integral holds the arm's static moment: tau_y = kp_rp theta* = kp_rp kp_x ki_x int_x
    cmd = np.asarray(cl.aux(x_eq)[0]).ravel()
    g = model.gravity(x_eq[:nq])
    assert cmd[0] == pytest.approx(model.total_mass * model.gravity_accel, rel=1e-9)
    assert abs(cmd[2]) > 1e-3 and np.isclose(abs(cmd[2]), abs(g[4]), rtol=1e-6)


def test_casadi_rhs_equals_python_controller(setup, model):
    cfg, tgt, cl, x0, x_eq = setup
    rng = np.random.default_rng(0)
    for x in (x_eq, x0, x_eq + 0.03 * rng.standard_normal(cl.nx)):
        ref = python_rhs(model, cfg.gains, x, target=tgt)
        assert np.allclose(cl.f(x), ref, rtol=1e-8, atol=1e-8)


def test_linearisation_matches_finite_differences_of_closed_loop_rhs(setup, model):
    cfg, tgt, cl, _, x_eq = setup
    rng = np.random.default_rng(2)
    for x in (x_eq, x_eq + 0.02 * rng.standard_normal(cl.nx)):
        J = cl.jac(x)
        Jfd = np.empty_like(J)
        for j in range(cl.nx):
            h = 1e-6 * max(1.0, abs(x[j]))
            dx = np.zeros(cl.nx)
            dx[j] = h
            Jfd[:, j] = (python_rhs(model, cfg.gains, x + dx, target=tgt)
                         - python_rhs(model, cfg.gains, x - dx, target=tgt)) / (2 * h)
        scale = np.maximum(1.0, np.abs(J))
        assert np.max(np.abs(J - Jfd) / scale) < 1e-5


@pytest.mark.parametrize("integrator, control_every", [("rk4", 1), ("euler", 3), ("semi_implicit_euler", 2)])
def test_sampled_map_matches_python_closed_loop_period(setup, model, integrator, control_every):
    """One period of the sampled map = the controller, then control_every steps of the scenario's integrator."""
    cfg, tgt, _, _, x_eq = setup
    nq, n, dt = model.nq, model.n_joints, cfg.scenario.control_period
    cl = ClosedLoopCasadi(model, cfg.gains, target=tgt, dt=dt, control_every=control_every, integrator=integrator)
    rng = np.random.default_rng(3)
    x = x_eq + 0.02 * rng.standard_normal(cl.nx)
    ctrl = HierarchicalController(model, cfg.gains, dt=dt, limits=Limits())
    o = 2 * nq + 4 + n
    ctrl.state = ControllerState(gamma_r=x[2 * nq:o].copy(), int_xy=x[o:o + 2].copy(), int_z=x[o + 2], int_yaw=x[o + 3])
    out = ctrl.step(x[:nq], x[nq:2 * nq], target=tgt)
    c = out.commands
    step = INTEGRATORS[integrator].step
    state = (x[:nq], x[nq:2 * nq])
    for _ in range(control_every):
        state = step(lambda a, b: model.forward_dynamics(a, b, model.input_matrix(a) @ c), state, h=dt / control_every)
    st = ctrl.state
    ref = np.concatenate([state[0], state[1], st.gamma_r, st.int_xy, [st.int_z, st.int_yaw]])
    assert np.allclose(np.asarray(cl.step(x)).ravel(), ref, rtol=1e-10, atol=1e-10)


def test_published_gains_locally_asymptotically_stable(setup):
    _, _, cl, x0, x_eq = setup
    w = whole_loop(cl, x_eq, x0)
    assert w["locally_asymptotically_stable"] and w["max_real_part"] < 0.0
    assert w["sampled"]["stable"] and w["sampled"]["spectral_radius"] < 1.0
    # the yaw pair is barely damped (~0.005): check the sign of the real part, not a settling time
    yaw = [m for m in w["modes"] if abs(m["eigenvalue"][1]) > 0.5 and abs(m["eigenvalue"][0]) < 0.05]
    assert len(yaw) == 2
    for m in yaw:
        assert m["eigenvalue"][0] < 0.0
        assert 0.002 < m["damping"] < 0.01
    reports = [loop_report(L) for L in loop_systems(cl, x_eq)]
    assert all(r.hurwitz for r in reports)
    assert {r.name for r in reports} == {"roll_pitch", "yaw", "xy", "z", "joint_1", "joint_2", "clik"}


def test_yaw_with_opposite_torque_sign_is_reported_unstable(model, setup):
    cfg, tgt, _, x0, x_eq = setup
    bad = _with_yaw_kp(cfg.gains, +3.0)
    cl = ClosedLoopCasadi(model, bad, target=tgt, dt=cfg.scenario.control_period)
    xe = find_equilibrium(cl, x_eq)
    reports = {r.name: r for r in (loop_report(L) for L in loop_systems(cl, xe))}
    assert not reports["yaw"].hurwitz and reports["yaw"].lyap is None
    assert reports["roll_pitch"].hurwitz and reports["xy"].hurwitz
    w = whole_loop(cl, xe, x0)
    assert not w["locally_asymptotically_stable"] and w["max_real_part"] > 0.5
    assert not w["sampled"]["stable"]


def test_fit_envelope_rate_recovers_a_decay():
    t = np.linspace(0, 50, 5001)
    e = np.exp(-0.2 * t) * (1.0 + 0.3 * np.cos(3 * t))
    fit = fit_envelope_rate(t, e)
    assert fit["rate"] == pytest.approx(0.2, rel=0.03)


def test_full_analysis_time_constant_agrees_with_simulation(model):
    r = analyse(model, stride=50)
    vis = r["whole"]["ee_visible_dominant"]
    env = r["envelope"]
    assert vis is not None and env["time_constant_s"] is not None
    assert env["time_constant_s"] == pytest.approx(vis["time_constant_s"], rel=0.25)
    for rep in r["loops"]:
        c = rep.condition
        assert c is not None and 0.0 <= c["fraction_holds"] <= 1.0
        assert c["bound"].startswith("||x|| >= 2 lambda_max(P)")


def test_cli_writes_report(tmp_path):
    out = tmp_path / "st"
    assert main(["--duration", "3", "--stride", "10", "--out", str(out), "--quiet"]) == 0
    d = json.loads((out / "stability.json").read_text())
    assert d["whole_loop"]["locally_asymptotically_stable"] is True
    assert not any(k.startswith("_") for k in d["whole_loop"])  # the Jacobians _Ac, _Ad stay out of the report
    assert (out / "stability.md").read_text().startswith("# Stability report")
    assert (out / "poles.png").stat().st_size > 1000


def test_cli_default_run_directory(tmp_path, monkeypatch):
    import re

    monkeypatch.chdir(tmp_path)
    assert main(["--duration", "0.5", "--stride", "50", "--quiet", "--no-plot"]) == 0
    assert main(["--duration", "0.5", "--stride", "50", "--quiet", "--no-plot"]) == 0
    names = sorted(p.name for p in (tmp_path / "runs").iterdir())
    assert len(names) == 2 and all(re.fullmatch(r"stability-\d{8}-\d{6}(-\d+)?", n) for n in names)
    assert main(["--duration", "0"]) == 2 and len(list((tmp_path / "runs").iterdir())) == 2  # bad input: nothing


def test_cli_wrong_yaw_sign(tmp_path):
    out = tmp_path / "bad"
    assert main(["--duration", "1", "--yaw-kp", "3", "--out", str(out), "--quiet", "--no-plot"]) == 0
    d = json.loads((out / "stability.json").read_text())
    assert d["whole_loop"]["locally_asymptotically_stable"] is False
    assert {lp["name"]: lp["hurwitz"] for lp in d["loops"]}["yaw"] is False


@pytest.mark.parametrize("argv", [["--stride", "0"], ["--q-scale", "-1"], ["--duration", "0"], ["--model", "/nonexistent"],
                                  ["--gains", "/nonexistent.toml"], ["--bogus"]])
def test_cli_bad_input_exits_2(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert argv[0] in err or argv[-1] in err, err  # the message names the option or the value


def test_cli_help(capsys):
    assert main(["--help"]) == 0
    assert "lambda_max(P)" in capsys.readouterr().out


def test_module_entry_point():
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "amv_codegen.cli.stability", "--stride", "0"], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr == "error: --stride must be >= 1, got 0\n"
    # the analysis module is a library: no command line of its own
    proc = subprocess.run([sys.executable, "-m", "amv_codegen.analysis.stability", "--stride", "0"], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout == "" and proc.stderr == ""


def test_composite_eq22_check(setup):
    from amv_codegen.analysis.stability import composite_check

    _, _, cl, _, x_eq = setup
    reports = [loop_report(L) for L in loop_systems(cl, x_eq)]
    c = composite_check(cl, x_eq, reports)
    assert c["applicable"] and c["coordinates_condition_number"] < 1e6
    assert c["min_eigenvalue_dVdt_matrix"] <= c["max_eigenvalue_dVdt_matrix"]
    assert isinstance(c["negative_definite"], bool)
    # the finding of the stability report: eq. (22) does not hold on the linearisation
    assert c["negative_definite"] is False and c["max_eigenvalue_dVdt_matrix"] > 0
    # with an unstable loop there is no P_i: reported not applicable
    bad = [loop_report(L) for L in loop_systems(cl, x_eq)]
    bad[1].lyap = None
    assert composite_check(cl, x_eq, bad)["applicable"] is False


# --------------------------------------------------------------------------- stable step (issue 12, item 9)


@pytest.fixture(scope="module")
def bounds(setup):
    from amv_codegen.analysis.stability import step_bounds

    _, _, cl, _, x_eq = setup
    return step_bounds(cl, x_eq)


@pytest.mark.parametrize("integrator", ["rk4", "euler"])
def test_step_bound_brackets_spectral_radius_one(setup, bounds, integrator):
    """Just below the bound the sampled map is stable, just above it is not (the scenario's control_every)."""
    _, _, cl, _, x_eq = setup
    b = bounds["by_integrator"][integrator]["dt_max_s"]
    assert b is not None and 1e-4 < b < 0.1
    assert cl.spectral_radius(x_eq, 0.999 * b, integrator=integrator) < 1.0
    assert cl.spectral_radius(x_eq, 1.001 * b, integrator=integrator) > 1.0
    # the map with a variable period is the sampled map of the closed loop at its own period
    rho = np.max(np.abs(np.linalg.eigvals(np.asarray(cl.step_jac(x_eq)))))
    assert cl.spectral_radius(x_eq, cl.dt) == pytest.approx(rho, rel=1e-12)


def test_euler_bound_lies_above_the_sampled_data_bound(bounds):
    """The artefact of issue 12: Euler stays stable at steps where the sampled-data loop (plant exact) is not."""
    ref = bounds["sampled_data"]["dt_max_s"]
    assert bounds["by_integrator"]["rk4"]["dt_max_s"] == pytest.approx(ref, rel=1e-3)  # rk4 is close to exact here
    assert bounds["by_integrator"]["euler"]["dt_max_s"] > 1.1 * ref
    assert 1e-3 < ref < 2e-3  # the published 1 ms step is stable, 2 ms is not


def test_step_warning_names_divergence_and_artefact(bounds):
    from amv_codegen.analysis.stability import step_warning

    ref = bounds["sampled_data"]["dt_max_s"]
    assert step_warning(bounds, 0.9 * ref, "rk4") is None and step_warning(bounds, 0.9 * ref, "euler") is None
    assert "expect the run to diverge" in step_warning(bounds, 1.05 * ref, "rk4")
    assert "artefact" in step_warning(bounds, 1.05 * ref, "euler")


def test_sim_cli_warns_above_the_bound_and_not_below(bounds, tmp_path, capsys):
    from amv_codegen.cli import sim as sim_cli

    b = bounds["by_integrator"]["rk4"]["dt_max_s"]
    common = ["--duration", "0.2", "--no-plots", "--quiet", "--integrator", "rk4"]
    sim_cli.main(common + ["--dt", f"{1.01 * b:.9f}", "--out", str(tmp_path / "above")])
    err = capsys.readouterr().err
    assert "warning: dt = " in err and "expect the run to diverge" in err
    assert sim_cli.main(common + ["--dt", f"{0.99 * b:.9f}", "--check-step", "--out", str(tmp_path / "below")]) == 0
    assert "warning" not in capsys.readouterr().err
    # clearly above the bound the run does diverge
    assert sim_cli.main(common + ["--dt", "0.0017", "--out", str(tmp_path / "diverges")]) == sim_cli.EXIT_DIVERGED


def test_sim_cli_warns_that_a_stable_euler_run_above_the_sampled_data_bound_is_an_artefact(bounds, tmp_path, capsys):
    from amv_codegen.cli import sim as sim_cli

    ref, own = bounds["sampled_data"]["dt_max_s"], bounds["by_integrator"]["euler"]["dt_max_s"]
    dt = 0.5 * (ref + own)
    assert sim_cli.main(["--duration", "0.5", "--no-plots", "--quiet", "--integrator", "euler", "--dt", f"{dt:.9f}",
                         "--out", str(tmp_path / "euler")]) == 0
    err = capsys.readouterr().err
    assert err.count("warning:") == 1 and "artefact" in err


def test_sim_step_check_runs_only_off_the_model_files_scenario(model):
    """The gate of cli.stepcheck: the model file's closed loop at its own or a shorter step is not re-checked."""
    from amv_codegen.cli.stepcheck import needs_step_check

    cfg = config_from_spec(model.spec)
    base = {"scenario": cfg.scenario, "gains": cfg.gains, "options": cfg.options}
    assert not needs_step_check(model, base)
    assert not needs_step_check(model, {**base, "scenario": dataclasses.replace(cfg.scenario, dt=0.5 * cfg.scenario.dt)})
    for change in ({"dt": 1.5 * cfg.scenario.dt}, {"integrator": "euler"}, {"control_every": 2},
                   {"ee_position_desired": (0.5, 0.5, 1.5)}):
        assert needs_step_check(model, {**base, "scenario": dataclasses.replace(cfg.scenario, **change)}), change
    assert needs_step_check(model, {**base, "gains": _with_yaw_kp(cfg.gains, -4.0)})


def test_cli_console_shows_the_findings(tmp_path, capsys):
    import re

    assert main(["--duration", "2", "--stride", "10", "--out", str(tmp_path / "st"), "--no-plot"]) == 0
    out = capsys.readouterr().out
    assert "eq. (22) FAILS: the summed Lyapunov derivative" in out and "not negative definite" in out
    # the 1000 s time constant is the yaw integral's mode, set by yaw.ki
    assert "time constant 1000 s" in out and "int_yaw" in out and "yaw.ki = 0.001" in out
    assert re.search(r"stable step dt.*rk4 1\.60 ms.*euler 2\.00 ms.*sampled-data loop .* 1\.60 ms", out)
    joint = next(line for line in out.splitlines() if line.strip().startswith("joint_1"))
    assert "bound holds on 0% of the run" in joint and "never exceeds" in joint and "quasi-statically" in joint
    assert not re.search(r"\d\.\d{5,}", out), out  # numbers rounded to what they mean
    d = json.loads((tmp_path / "st" / "stability.json").read_text())
    assert d["step_bounds"]["sampled_data"]["dt_max_s"] == pytest.approx(1.6e-3, rel=0.01)
    c = next(lp["condition"] for lp in d["loops"] if lp["name"] == "joint_1")
    assert c["max_ratio_x_over_U"] < c["required_ratio_x_over_U"] / 10


def test_cli_warns_when_the_scenarios_step_is_above_the_bound(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text('[scenario]\ndt = 0.0018\nintegrator = "euler"\n')
    assert main(["--duration", "0.5", "--stride", "10", "--scenario", str(f), "--out", str(tmp_path / "st"),
                 "--no-plot", "--quiet"]) == 0
    cap = capsys.readouterr()
    assert cap.out == "" and cap.err.startswith("warning: dt = 1.8 ms is above the stable step of the sampled-data loop")


def test_step_bound_of_an_unstable_loop_is_zero_and_warned(model, setup):
    from amv_codegen.analysis.stability import check_step

    cfg = config_from_spec(model.spec)
    res = check_step(model, _with_yaw_kp(cfg.gains, 3.0), cfg.scenario, options=cfg.options)
    assert res["bounds"]["by_integrator"]["rk4"]["dt_max_s"] == 0.0
    assert "unstable at every step" in res["warning"]
    assert check_step(model, cfg.gains, cfg.scenario, options=cfg.options)["warning"] is None
