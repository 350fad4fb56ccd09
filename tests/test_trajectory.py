"""Trajectories (issue 15): the reference kinds, eq. (10)'s error dynamics, both loops on a trajectory."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from amv_codegen.laws.clik import chi_from_gamma, clik_rate, gamma_from_chi
from amv_codegen.laws.rotations import matrix_to_euler_zyx, wrap_angle
from amv_codegen.runtime.loop import load_loop, pack_reference
from amv_codegen.sim import runspec
from amv_codegen.sim.compiled_loop import prepare_run
from amv_codegen.sim.core import run
from amv_codegen.spec.config import ConfigError, Scenario, load_config
from amv_codegen.spec.trajectory import (CircleTrajectory, LissajousTrajectory, SampledTrajectory, WaypointTrajectory,
                                         load_csv, load_trajectory, trajectory_from_dict)

#: the paper's EE target: the trajectories below move about it
CENTER = (0.77587, 0.5, 1.3816)


def _waypoints(**kw):
    return trajectory_from_dict({"kind": "waypoints", "waypoint": [
        {"t": 0.0, "position": list(CENTER)},
        {"t": 1.5, "position": [0.85, 0.55, 1.40], "euler": [0.10, 0.05, -0.05]},
        {"t": 3.0, "position": [0.80, 0.60, 1.36], "euler": [0.20, -0.05, 0.05]},
        {"t": 4.0, "position": [0.80, 0.60, 1.36], "euler": [0.20, -0.05, 0.05]},
        {"t": 5.5, "position": list(CENTER)},
    ]}, **kw)


def _numeric_rate(tr, times):
    x, dx = tr.sample(times)
    return np.gradient(x, times, axis=0), dx


# --------------------------------------------------------------------------- the kinds


@pytest.mark.parametrize("tr", [
    CircleTrajectory(center=CENTER, radius=0.2, period=20.0, phase=0.3, plane="zx", euler=(0.1, 0.0, 0.0), start=1.0,
                     turns=0.4),
    LissajousTrajectory(center=CENTER, amplitude=(0.2, 0.1, 0.05), frequency=(0.05, 0.1, 0.2), phase=(0, 1, 2),
                        start=1.0, duration=6.0),
    _waypoints(),
], ids=["circle", "lissajous", "waypoints"])
def test_rates_are_the_derivative_of_the_pose_and_the_ends_hold(tr):
    t = np.linspace(1.2, 6.8, 56001) if tr.kind != "waypoints" else np.linspace(0.01, 5.49, 54801)
    num, dx = _numeric_rate(tr, t)
    assert np.abs(num - dx)[1:-1].max() < 1e-6
    first, last = tr.breakpoints()[0], tr.breakpoints()[-1]
    x_out, dx_out = tr.sample([first - 5.0, first - 0.1, last + 0.1, last + 50.0])
    x_in, _ = tr.sample([first, first, last, last])
    np.testing.assert_array_equal(x_out, x_in)
    np.testing.assert_array_equal(dx_out, np.zeros((4, 6)))


def test_waypoint_curve_passes_the_waypoints_continuous_through_acceleration():
    tr = _waypoints()
    x, dx = tr.sample(tr.t)
    np.testing.assert_allclose(x, tr.pose, atol=1e-15)
    assert np.all(dx[[0, -1]] == 0.0)
    # a hold (two equal waypoints) is flown at rest, without overshoot
    hold = tr.sample(np.linspace(3.0, 4.0, 101))[0]
    np.testing.assert_allclose(hold, np.tile(tr.pose[2], (101, 1)), atol=1e-15)
    # acceleration: finite differences of the rate have no jump at the knots
    h = 1e-5
    for tk in tr.t[1:-1]:
        _, d = tr.sample([tk - 2 * h, tk - h, tk + h, tk + 2 * h])
        a_left, a_right = (d[1] - d[0]) / h, (d[3] - d[2]) / h
        np.testing.assert_allclose(a_left, a_right, atol=1e-3)
    # at an interior waypoint a coordinate that keeps its direction (y) moves at the slope of the
    # parabola through the waypoint and its neighbours; one that turns (x, z) stops there
    h_a, h_b = 1.5, 1.5
    s_a, s_b = (0.55 - 0.5) / h_a, (0.60 - 0.55) / h_b
    assert dx[1, 1] == pytest.approx((h_b * s_a + h_a * s_b) / (h_a + h_b), abs=1e-15)
    assert dx[1, 0] == 0.0 and dx[1, 2] == 0.0


def test_csv_pose_is_linear_between_rows_and_rates_come_from_the_columns_or_the_curve(tmp_path):
    f = tmp_path / "ref.csv"
    f.write_text("# a comment\nt,x,y,z,yaw,pitch,roll\n0,0.7,0.5,1.3,0,0,0\n1,0.9,0.5,1.3,0.2,0,0\n\n3,0.9,0.7,1.3,0.2,0,0\n")
    tr = load_csv(f)
    x, dx = tr.sample([0.5, 2.0])
    np.testing.assert_allclose(x, [[0.8, 0.5, 1.3, 0.1, 0, 0], [0.9, 0.6, 1.3, 0.2, 0, 0]], atol=1e-15)
    ref = WaypointTrajectory(t=tr.t, pose=tr.pose)
    np.testing.assert_array_equal(dx, ref.sample([0.5, 2.0])[1])
    g = tmp_path / "rates.csv"
    g.write_text("t,x,y,z,yaw,pitch,roll,dx,dy,dz,dyaw,dpitch,droll\n0,0,0,1,0,0,0,1,0,0,0,0,0\n2,2,0,1,0,0,0,3,0,0,0,0,0\n")
    _, dx = load_csv(g).sample([1.0, 3.0])
    np.testing.assert_allclose(dx[:, 0], [2.0, 0.0])


@pytest.mark.parametrize("text, field", [
    ("", "<header>"),
    ("t,x,y,z,yaw,pitch\n0,0,0,1,0,0\n", "line 1 (header)"),
    ("t,x,y,z,yaw,pitch,roll,speed\n", "line 1 (header)"),
    ("t,x,y,z,yaw,pitch,roll,dx\n0,0,0,1,0,0,0,1\n", "line 1 (header)"),
    ("t,x,y,z,yaw,pitch,roll\n", "<rows>"),
    ("t,x,y,z,yaw,pitch,roll\n0,0,0,1,0,0,0\n1,0,0,one,0,0,0\n", "line 3, column z"),
    ("t,x,y,z,yaw,pitch,roll\n0,0,0,1,0,0,0\n1,0,0,1,0,0\n", "line 3"),
    ("t,x,y,z,yaw,pitch,roll\n0,0,0,1,0,0,0\n0,0,0,1,0,0,0\n", "line 3, column t"),
    ("t,x,y,z,yaw,pitch,roll\n0,0,0,1,0,nan,0\n", "line 2, column pitch"),
    ("t,x,y,z,yaw,pitch,roll\n0,0,0,1,0,1.6,0\n", "line 2"),
    ("t,x,y,z,yaw,pitch,roll\n0,0,0,5000,0,0,0\n", "line 2"),
])
def test_csv_errors_are_one_line_naming_file_line_and_column(tmp_path, text, field):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_csv(f)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(str(f)) and info.value.field == field


@pytest.mark.parametrize("table, field", [
    ({"kind": "spiral"}, "trajectory.kind"),
    ({"kind": "circle", "radius": -1.0}, "trajectory.radius"),
    ({"kind": "circle", "plane": "xx"}, "trajectory.plane"),
    ({"kind": "circle", "speed": 1.0}, "trajectory.speed"),
    ({"kind": "lissajous", "frequency": [1.0, 100.0, 0.0], "amplitude": [0.1, 0.2, 0.0]}, "trajectory.frequency"),
    ({"kind": "waypoints", "waypoint": []}, "trajectory.waypoint"),
    ({"kind": "waypoints", "waypoint": [{"t": 1.0, "position": [0, 0, 1]}, {"t": 1.0, "position": [0, 0, 1]}]},
     "trajectory.waypoint.t[1]"),
    ({"kind": "waypoints", "waypoint": [{"t": 0.0}]}, "trajectory.waypoint[0].position"),
    ({"kind": "file", "file": "missing.csv"}, "<file>"),
    ({"kind": "circle", "feedforward": "yes"}, "trajectory.feedforward"),
])
def test_bad_trajectory_tables_are_one_line_errors(tmp_path, table, field):
    with pytest.raises(ConfigError) as info:
        trajectory_from_dict(table, source=tmp_path / "s.toml", base_dir=tmp_path)
    assert "\n" not in str(info.value) and info.value.field == field


def test_scenario_file_trajectory_reads_a_csv_relative_to_the_file(tmp_path, model):
    d = tmp_path / "task"
    d.mkdir()
    (d / "ref.csv").write_text("t,x,y,z,yaw,pitch,roll\n0,0.77587,0.5,1.3816,0,0,0\n2,0.8,0.5,1.3816,0,0,0\n")
    (d / "scn.toml").write_text('[scenario]\nduration = 1.0\n[trajectory]\nkind = "file"\nfile = "ref.csv"\n')
    cfg = load_config(d / "scn.toml")
    assert isinstance(cfg.trajectory, SampledTrajectory) and cfg.trajectory.path == str(d / "ref.csv")
    r = run(d / "scn.toml", model=model)
    np.testing.assert_allclose(r.reference[:, 0], 0.77587 + np.clip(r.t, 0, 2) / 2 * (0.8 - 0.77587), atol=1e-12)
    assert r.summary()["trajectory"] == "file"
    assert isinstance(load_trajectory(d / "scn.toml"), SampledTrajectory)
    with pytest.raises(ConfigError, match="target or a trajectory"):
        run(d / "scn.toml", model=model, target=CENTER)


# --------------------------------------------------------------------------- eq. (10) alone


def test_clik_alone_follows_a_trajectory_with_error_dynamics_minus_K_e(model):
    """Perfect inner loops (gamma = gamma_r, the base level): eq. (10) integrated alone gives de = -K e.

    ``e(t) = x_ed(t) - FK(gamma_r(t))`` must be ``e(0) exp(-k_i t)`` per component, whatever the
    trajectory does, with the feed-forward; without it the error does not decay (a lag ``dx_ed / K``).
    """
    k = np.array([1.0, 2.0, 0.5, 1.5, 3.0, 0.8])
    tr = _waypoints()
    chi0 = np.array([0.0, 0.0, 2.0, 0.2, 0.0, 0.0, 0.3, -0.4])
    sigma = np.zeros(2)

    def pose(gamma):
        p, R = model.ee_pose(chi_from_gamma(gamma, sigma))
        return np.concatenate((p, matrix_to_euler_zyx(R)))

    def error(gamma, t):
        x = tr.sample([t])[0][0]
        e = x - pose(gamma)
        e[3:] = wrap_angle(e[3:])
        return e

    def rhs(gamma, t, ff):
        x, dx = (a[0] for a in tr.sample([t]))
        return clik_rate(model, gamma, sigma_b=sigma, dsigma_b=np.zeros(2), x_ed=x, dx_ed=dx if ff else None,
                         k=k).dgamma_r

    h, T = 2e-3, 5.5
    for ff in (True, False):
        g = gamma_from_chi(chi0)
        e0 = error(g, 0.0)
        worst = 0.0
        for i in range(int(round(T / h))):
            t = i * h  # RK4 on d(gamma_r)/dt of eq. (10)
            k1 = rhs(g, t, ff)
            k2 = rhs(g + 0.5 * h * k1, t + 0.5 * h, ff)
            k3 = rhs(g + 0.5 * h * k2, t + 0.5 * h, ff)
            k4 = rhs(g + h * k3, t + h, ff)
            g = g + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            if (i + 1) % 50 == 0:
                tt = (i + 1) * h
                worst = max(worst, float(np.abs(error(g, tt) - e0 * np.exp(-k * tt)).max()))
        if ff:
            assert np.abs(e0).min() > 0.05  # a real initial error in every component
            assert worst < 1e-9  # 1.3e-12 on the host (RK4, h = 2 ms)
        else:
            assert worst > 1e-2  # the set-point law on a moving target lags


# --------------------------------------------------------------------------- both loops


def test_compiled_and_python_loops_agree_on_a_trajectory(model):
    tr = _waypoints()
    rc = run(model=model, trajectory=tr, duration=3.0)
    rp = run(model=model, trajectory=tr, duration=3.0, backend="python")
    assert rc.status == rp.status == "ok"
    np.testing.assert_array_equal(rc.reference, rp.reference)
    for name in ("chi", "dchi", "gamma_r", "thrust", "body_moment", "joint_torque", "ee_pos_err", "ee_euler_err"):
        assert np.abs(getattr(rc, name) - getattr(rp, name)).max() < 1e-9, name
    # the errors are against the reference of each period
    np.testing.assert_allclose(rc.ee_pos_err, rc.reference[:, :3] - rc.ee_pos, atol=0)
    x, dx = tr.sample(rc.t)
    np.testing.assert_array_equal(rc.reference, x)
    np.testing.assert_array_equal(rc.reference_rate, dx)


def test_a_constant_trajectory_is_the_set_point_bit_for_bit(model):
    """The reference path (has_rate with a zero rate) keeps the set point's arithmetic, in both loops."""
    hold = WaypointTrajectory(t=[0.0], pose=[CENTER + (0.0, 0.0, 0.0)])
    for backend, duration in (("c", 20.0), ("python", 1.0)):
        a = run(model=model, duration=duration, backend=backend)
        b = run(model=model, duration=duration, backend=backend, trajectory=hold)
        for name in ("chi", "dchi", "gamma_r", "thrust", "ee_pos_err", "ee_euler_err"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert a.reference is None and b.reference.shape == (a.t.size, 6)


def test_rollout_reference_refuses_a_period_past_the_reference(model):
    loop = load_loop(model)
    scn = Scenario(duration=0.01)
    chi0 = np.array([0.0, 0.0, 2.0, 0, 0, 0, 0, 0])
    params, config, sim, N = prepare_run(loop, model, None, scn, chi0, np.zeros(8))
    x, dx = _waypoints().sample(np.arange(N) * scn.control_period)
    log = loop.new_log(N)
    short = pack_reference(x[:4], dx[:4])
    assert loop.rollout(params, config, None, sim, log, N, reference=short) == "bad_argument"
    assert int(sim[loop.sim_layout.offsets["k"]]) == 4
    with pytest.raises(ValueError, match="C-contiguous"):
        loop.rollout(params, config, None, sim, log, N, reference=pack_reference(x, dx)[:, :6])


@pytest.mark.parametrize("kind", ["circle", "lissajous"])
def test_feedforward_lowers_the_tracking_error_at_the_benchmark(model, kind):
    if kind == "circle":
        tr = CircleTrajectory(center=CENTER, radius=0.2, period=20.0, start=20.0)
    else:
        tr = LissajousTrajectory(center=CENTER, amplitude=(0.2, 0.2, 0.1), frequency=(0.05, 0.1, 0.05), start=20.0)
    rms = {}
    for ff in (True, False):
        r = run(model=model, trajectory=replace(tr, feedforward=ff), duration=80.0)
        seg = r.summary()["tracking_segments"]
        assert [s["t_from"] for s in seg] == [0.0, 20.0]
        rms[ff] = seg[-1]["ee_pos_err_rms_m"]
    assert rms[True] < 0.95 * rms[False]


def test_the_reference_counts_in_the_run_memory_check(model, monkeypatch):
    from amv_codegen.contract import layouts

    scn = Scenario(duration=10.0)
    log_only = layouts.log_row_bytes(2) * scn.n_periods
    monkeypatch.setattr(runspec, "MAX_RUN_LOG_BYTES", log_only + 1)
    run(model=model, duration=0.01)  # the set point fits (sanity of the bound)
    with pytest.raises(ConfigError, match="GiB"):
        run(model=model, scenario=scn, trajectory=_waypoints())


def test_sim_cli_flies_a_trajectory_file(tmp_path):
    import json

    from amv_codegen.cli.sim import main

    f = tmp_path / "circle.toml"
    f.write_text(f'[trajectory]\nkind = "circle"\ncenter = {list(CENTER)}\nradius = 0.1\nperiod = 10.0\nturns = 0.3\n')
    out = tmp_path / "run"
    assert main(["--trajectory", str(f), "--duration", "4", "--out", str(out), "--no-plots", "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["trajectory"] == "circle" and s["ee_pos_err_max_m"] >= s["ee_pos_err_rms_m"] > 0.0
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y,z,yaw,pitch,roll\n0,0,0,1,0,0,x\n")
    assert main(["--trajectory", str(bad), "--out", str(tmp_path / "r2"), "--quiet"]) == 2
    assert not (tmp_path / "r2").exists()
    assert main(["--trajectory", str(f), "--target", "1", "2", "3", "--out", str(tmp_path / "r3"), "--quiet"]) == 2


# --------------------------------------------------------------------------- payload events

GRASP = {"t": 1.0, "payload_mass": 0.3, "payload_com": [0.02, 0.0, 0.0]}
RELEASE = {"t": 2.0, "payload_mass": 0.0}


def test_payload_events_agree_between_the_loops_and_change_the_plant_at_their_period(model):
    gc = {"gravity_compensation": True}  # the arm holds the payload: its weight reaches the base at once
    rc = run(model=model, duration=3.0, events=[GRASP, RELEASE], trajectory=_waypoints(), options=gc)
    rp = run(model=model, duration=3.0, events=[GRASP, RELEASE], trajectory=_waypoints(), options=gc,
             backend="python")
    base = run(model=model, duration=3.0, trajectory=_waypoints(), options=gc)
    for name in ("chi", "dchi", "thrust", "body_moment", "joint_torque"):
        assert np.abs(getattr(rc, name) - getattr(rp, name)).max() < 1e-9, name
    k1, k2 = rc.at(1.0), rc.at(2.0)
    # up to the grasp the run is the one without events, bit for bit; from it on it differs
    np.testing.assert_array_equal(rc.chi[:k1 + 1], base.chi[:k1 + 1])
    np.testing.assert_array_equal(rc.thrust[:k1], base.thrust[:k1])
    # the controller knows the payload: its gravity feed-forward thrust rises by m g at the grasp
    g = model.gravity_accel
    assert rc.thrust[k1] - base.thrust[k1] == pytest.approx(0.3 * g, rel=0.02)
    assert abs(rc.thrust[k2] - base.thrust[k2]) < 0.1 * 0.3 * g < abs(rc.thrust[k2 - 1] - base.thrust[k2 - 1])
    s = rc.summary()
    assert [e["t"] for e in s["events"]] == [1.0, 2.0]
    assert [seg["t_from"] for seg in s["tracking_segments"]] == [0.0, 1.0, 1.5, 2.0]


def test_an_unknown_payload_is_a_disturbance_for_the_python_loop_and_refused_in_c(model):
    unknown = dict(GRASP, known=False)
    gc = {"gravity_compensation": True}
    ru = run(model=model, duration=2.0, events=[unknown], backend="python", options=gc)
    rk = run(model=model, duration=2.0, events=[GRASP], backend="python", options=gc)
    k1 = ru.at(1.0)
    base = run(model=model, duration=2.0, backend="python", options=gc)
    # the controller does not know it: no feed-forward step, the thrust rises only through the z feedback
    assert abs(ru.thrust[k1] - base.thrust[k1]) < 1e-3 < rk.thrust[k1] - base.thrust[k1]
    # known, the grasp hardly moves the base; unknown, it is a disturbance the feedback takes time to reject
    dz_known = np.abs(rk.chi[k1:, 2] - base.chi[k1:, 2]).max()
    dz_unknown = np.abs(ru.chi[k1:, 2] - base.chi[k1:, 2]).max()
    assert dz_unknown > 10.0 * dz_known
    with pytest.raises(ConfigError, match="Python loop") as info:
        run(model=model, duration=2.0, events=[unknown])
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("events, field", [
    ({"t": 1.0}, "event"),
    ([{"t": 1.0}], "event[0].payload_mass"),
    ([{"t": -1.0, "payload_mass": 0.1}], "event[0].t"),
    ([{"t": 1.0, "payload_mass": -0.1}], "event[0].payload_mass"),
    ([{"t": 1.0, "payload_mass": 0.1, "payload_com": [0, 0]}], "event[0].payload_com"),
    ([{"t": 1.0, "payload_mass": 0.1, "grip": True}], "event[0].grip"),
    ([{"t": 1.0, "payload_mass": 0.1}, {"t": 1.0, "payload_mass": 0.0}], "event.t"),
    ([{"t": 1.0001, "payload_mass": 0.1}, {"t": 1.0004, "payload_mass": 0.0}], "event.t"),  # one period
])
def test_bad_events_are_one_line_errors(model, events, field):
    with pytest.raises(ConfigError) as info:
        run(model=model, duration=2.0, events=events)
    assert "\n" not in str(info.value) and info.value.field == field


def test_the_bundled_pick_and_place_grasps_and_releases_within_a_centimetre(model):
    from pathlib import Path

    import amv_codegen

    scn = Path(amv_codegen.__file__).parent / "scenarios" / "pick_and_place.toml"
    r = run(scn, model=model)
    assert r.status == "ok" and r.trajectory.kind == "waypoints" and [e.t for e in r.events] == [50.0, 115.0]
    for t_event, place in ((50.0, (0.77587, 0.5, 1.3816)), (115.0, (0.5, -0.3, 1.3816))):
        k = r.at(t_event)
        np.testing.assert_array_equal(r.reference[k, :3], place)
        assert np.linalg.norm(r.ee_pos_err[k]) < 0.01
    assert np.linalg.norm(r.ee_pos_err[-1]) < 0.01
    assert r.summary()["saturated_periods"] == 0 and r.converged()


# --------------------------------------------------------------------------- reference rates (beyond the paper)


def test_reference_rates_agree_between_the_loops_and_cut_the_tracking_error(model):
    from pathlib import Path

    tuned = Path(__file__).resolve().parents[1] / "bench" / "results" / "tuned_gains.toml"
    on = {"reference_rates": True}
    tr = CircleTrajectory(center=CENTER, radius=0.2, period=20.0, start=20.0)
    rc = run(model=model, trajectory=tr, duration=22.0, options=on)
    rp = run(model=model, trajectory=tr, duration=22.0, options=on, backend="python")
    for name in ("chi", "dchi", "gamma_r", "thrust", "body_moment", "joint_torque"):
        assert np.abs(getattr(rc, name) - getattr(rp, name)).max() < 1e-9, name
    rms = {}
    for opt in (on, {}):
        r = run(model=model, trajectory=tr, duration=60.0, options=opt, gains=tuned)
        rms[bool(opt)] = r.summary()["tracking_segments"][-1]["ee_pos_err_rms_m"]
    assert rms[True] < 0.5 * rms[False]


def test_reference_rates_off_is_the_default_and_changes_nothing(model):
    a = run(model=model, duration=5.0)
    b = run(model=model, duration=5.0, options={"reference_rates": False})
    c = run(model=model, duration=5.0, options={"reference_rates": True})
    np.testing.assert_array_equal(a.chi, b.chi)
    assert np.abs(a.chi - c.chi).max() > 1e-3
    with pytest.raises(ConfigError, match="true or false"):
        run(model=model, duration=1.0, options={"reference_rates": "yes"})


def test_run_batch_flies_a_trajectory_scenario_as_sim_run(model, tmp_path):
    from amv_codegen.sim import run_batch

    f = tmp_path / "circle.toml"
    f.write_text(f'[scenario]\nduration = 1.0\n[trajectory]\nkind = "circle"\ncenter = {list(CENTER)}\n')
    b = run_batch(scenarios=[f, f], model=model, log=("chi", "ee_pos_err"))
    r = run(f, model=model)
    for i in range(2):
        np.testing.assert_array_equal(b.logs["chi"][i], r.chi)
        np.testing.assert_array_equal(b.logs["ee_pos_err"][i], r.ee_pos_err)


def test_stability_closed_loop_honours_reference_rates(model):
    """The CasADi closed loop of analysis.stability takes one period as the simulator does, with the option."""
    from amv_codegen.analysis.stability import ClosedLoopCasadi
    from amv_codegen.laws.hierarchy import Target
    from amv_codegen.spec.limits import ControllerOptions

    cl = ClosedLoopCasadi(model, target=Target(CENTER), options=ControllerOptions(reference_rates=True))
    r = run(model=model, duration=0.002, options={"reference_rates": True}, limits={"thrust": False, "tilt": False},
            backend="python")
    x0 = np.concatenate((r.chi[0], r.dchi[0], r.gamma_r[0], np.zeros(4)))
    x1 = np.asarray(cl.step(x0)).ravel()
    np.testing.assert_allclose(x1[:16], np.concatenate((r.chi[1], r.dchi[1])), rtol=0, atol=1e-12)
    np.testing.assert_allclose(x1[16:22], r.gamma_r[1], rtol=0, atol=1e-12)
