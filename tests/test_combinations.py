"""The closed loop's features together (issues 15 and 16): conditions with a trajectory and payload
events, trajectories and events on the rotor plant, in both loops and through the scenario file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from amv_codegen import sim
from amv_codegen.runtime.model import load_model

pytestmark = pytest.mark.tools("cc")

GENERATED = Path(__file__).resolve().parents[1] / "generated"
CENTER = (0.77587, 0.5, 1.3816)
CIRCLE = {"kind": "circle", "center": list(CENTER), "radius": 0.1, "period": 4.0, "start": 0.2}
EVENTS = [{"t": 0.6, "payload_mass": 0.3, "payload_com": [0.0, 0.0, 0.05]}, {"t": 1.2, "payload_mass": 0.0}]
#: every kind of condition (a delay destabilises the paper's joint loop within 0.1 s: not here)
CONDITIONS = {
    "wind": {"kind": "dryden", "velocity": [3.0, 1.0, 0.0], "intensity": [1.0, 0.8, 0.5], "altitude": 10.0, "seed": 3},
    "drag": {"coefficients": [0.1, 0.1, 0.2]},
    "sensing": {"position": 0.001, "attitude": 0.001, "velocity": 0.01, "angular_rate": 0.01, "seed": 5,
                "quantum": {"position": 1e-4}},
    "fault": [{"kind": "impulse", "t": 0.5, "impulse": [0.5, 0.0, 0.0]},
              {"kind": "force", "t": 0.9, "duration": 0.3, "force": [0.0, 1.0, 0.0], "moment": [0.0, 0.0, 0.1]},
              {"kind": "joint_lock", "t": 1.4, "joint": 2},
              {"kind": "joint_torque_limit", "t": 0.2, "joint": 1, "limit": 0.5}],
}
FIELDS = ("chi", "dchi", "chi_measured", "dchi_measured", "gamma_r", "thrust", "body_moment", "joint_torque",
          "ee_pos_err", "ee_euler_err")


def _agree(a, b, names, tol=1e-9):
    assert a.status == b.status == "ok"
    assert a.t.size == b.t.size
    for name in names:
        assert np.abs(getattr(a, name) - getattr(b, name)).max() < tol, name


@pytest.mark.parametrize("kw", [dict(trajectory=CIRCLE), dict(events=EVENTS), dict(trajectory=CIRCLE, events=EVENTS)],
                         ids=["trajectory", "events", "both"])
def test_conditions_with_a_trajectory_or_events_agree_between_the_loops(model, kw):
    c = sim.run(model=model, duration=2.0, conditions=CONDITIONS, **kw)
    p = sim.run(model=model, duration=2.0, conditions=CONDITIONS, backend="python", **kw)
    _agree(c, p, FIELDS)
    # the conditions act (the flight differs from the clean one), the reference is the trajectory's
    clean = sim.run(model=model, duration=2.0, **kw)
    assert np.abs(clean.chi - c.chi).max() > 1e-3
    assert not np.array_equal(c.chi_measured, c.chi)
    if "trajectory" in kw:
        np.testing.assert_array_equal(c.reference, clean.reference)
        np.testing.assert_allclose(c.ee_pos_err, c.reference[:, :3] - c.ee_pos, atol=0)
    # a run split into calls (progress; events split it too) reads the same rows and the same delay ring
    s = sim.run(model=model, duration=2.0, conditions=CONDITIONS, progress=lambda f: None, **kw)
    np.testing.assert_array_equal(s.chi, c.chi)


def test_delay_with_a_trajectory_and_events_is_exact_across_the_pauses(model):
    """The delay ring lives across the rollout's pauses at the events: the measurement is the state d periods
    back.  (With the paper's gains a delay destabilises the wrist loop in ~0.06 s, docs/conditions.md: the
    run is kept shorter.)"""
    d = 3
    cond = {"sensing": {"delay": d}}
    events = [{"t": 0.01, "payload_mass": 0.3}, {"t": 0.03, "payload_mass": 0.0}]
    c = sim.run(model=model, duration=0.045, trajectory=CIRCLE, events=events, conditions=cond)
    p = sim.run(model=model, duration=0.045, trajectory=CIRCLE, events=events, conditions=cond, backend="python")
    _agree(c, p, FIELDS)
    np.testing.assert_array_equal(c.chi_measured[d:], c.chi[:-d])
    np.testing.assert_array_equal(c.dchi_measured[d:], c.dchi[:-d])
    np.testing.assert_array_equal(c.chi_measured[:d], np.repeat(c.chi[:1], d, axis=0))


def test_the_payload_reaches_the_plant_under_conditions(model):
    """With still-air conditions (a torque limit nothing reaches) the grasp changes the plant as without them."""
    idle = {"fault": [{"kind": "joint_torque_limit", "t": 0.0, "joint": 1, "limit": 1e6}]}
    gc = {"gravity_compensation": True}
    for backend in ("c", "python"):
        a = sim.run(model=model, duration=1.5, events=EVENTS, options=gc, backend=backend)
        b = sim.run(model=model, duration=1.5, events=EVENTS, options=gc, conditions=idle, backend=backend)
        assert np.abs(a.chi - b.chi).max() < 1e-9, backend
        none = sim.run(model=model, duration=1.5, options=gc, conditions=idle, backend=backend)
        assert np.abs(none.chi - b.chi).max() > 1e-4, backend


def test_a_scenario_file_combines_trajectory_events_and_conditions_in_the_cli(tmp_path, model):
    from amv_codegen.cli import sim as cli

    f = tmp_path / "gusty_pick.toml"
    f.write_text(
        "[scenario]\nduration = 1.5\n"
        f'[trajectory]\nkind = "circle"\ncenter = {list(CENTER)}\nradius = 0.1\nperiod = 4.0\n'
        "[[event]]\nt = 0.6\npayload_mass = 0.3\n"
        '[wind]\nkind = "constant"\nvelocity = [2.0, 0.0, 0.0]\n'
        "[drag]\ncoefficients = [0.1, 0.1, 0.2]\n"
        "[sensing]\nposition = 0.001\nseed = 2\n")
    out = tmp_path / "run"
    assert cli.main(["--scenario", str(f), "--quiet", "--no-plots", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "ok"
    assert s["conditions"]["wind"]["velocity"] == [2.0, 0.0, 0.0] and s["conditions"]["sensing"]["position"] == 0.001
    assert s["trajectory"] is not None and [e["t"] for e in s["events"]] == [0.6]
    r = sim.run(f, model=model)
    p = sim.run(f, model=model, backend="python")
    _agree(r, p, FIELDS)
    log, _ = sim.read_log(out / "log.npz")
    np.testing.assert_array_equal(log["chi"], r.chi)


# --------------------------------------------------------------------------- the rotor plant


@pytest.fixture(scope="module", params=["pelican_2dof_quadx", "borinot"])
def rotor_model(request):
    return load_model(GENERATED / request.param)


ROTOR_FIELDS = ("chi", "dchi", "gamma_r", "thrust", "body_moment", "joint_torque", "rotor_thrust",
                "rotor_thrust_cmd", "achieved_wrench", "ee_pos_err")


@pytest.mark.parametrize("kw", [dict(trajectory=CIRCLE), dict(events=EVENTS), dict(trajectory=CIRCLE, events=EVENTS)],
                         ids=["trajectory", "events", "both"])
def test_the_c_rotor_rollout_flies_trajectories_and_events_as_the_python_loop(rotor_model, kw, recwarn):
    c = sim.run(model=rotor_model, duration=2.0, **kw)
    assert c.actuation == "rotors"
    assert not [w for w in recwarn if "Python loop" in str(w.message)]  # no fallback
    p = sim.run(model=rotor_model, duration=2.0, backend="python", **kw)
    _agree(c, p, ROTOR_FIELDS)
    assert np.array_equal(c.rotor_saturation, p.rotor_saturation)
    clean = sim.run(model=rotor_model, duration=2.0)
    assert np.abs(clean.chi - c.chi).max() > 1e-4
    if "trajectory" in kw:
        np.testing.assert_allclose(c.ee_pos_err, c.reference[:, :3] - c.ee_pos, atol=0)
    s = sim.run(model=rotor_model, duration=2.0, progress=lambda f: None, **kw)
    np.testing.assert_array_equal(s.chi, c.chi)
    np.testing.assert_array_equal(s.rotor_thrust, c.rotor_thrust)


def test_a_constant_trajectory_on_the_rotor_plant_is_the_set_point_bit_for_bit(rotor_model):
    from amv_codegen.spec.trajectory import WaypointTrajectory

    a = sim.run(model=rotor_model, duration=2.0)
    hold = WaypointTrajectory(t=[0.0], pose=[tuple(a.target)])
    b = sim.run(model=rotor_model, duration=2.0, trajectory=hold)
    for name in ("chi", "dchi", "gamma_r", "thrust", "rotor_thrust", "ee_pos_err"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_an_unknown_payload_on_the_rotor_plant_still_needs_the_python_loop(rotor_model):
    from amv_codegen.spec.config import ConfigError

    with pytest.raises(ConfigError, match="Python loop"):
        sim.run(model=rotor_model, duration=1.0, events=[dict(EVENTS[0], known=False)])


# --------------------------------------------------------------------------- run_batch


#: conditions of the rotor plant: wind, base and rotor drag, noise and a partial rotor fault
ROTOR_CONDITIONS = {
    "wind": {"kind": "dryden", "velocity": [2.0, 1.0, 0.0], "intensity": [0.8, 0.6, 0.4], "altitude": 10.0, "seed": 7},
    "drag": {"coefficients": [0.1, 0.1, 0.2], "rotor": 0.01},
    "sensing": {"position": 0.001, "velocity": 0.01, "seed": 8},
    "fault": [{"kind": "rotor", "t": 0.8, "rotor": 1, "effectiveness": 0.8},
              {"kind": "force", "t": 0.3, "duration": 0.2, "force": [0.5, 0.0, 0.0]}],
}


@pytest.mark.parametrize("kw", [dict(trajectory=CIRCLE), dict(trajectory=CIRCLE, events=EVENTS)],
                         ids=["trajectory", "trajectory+events"])
def test_the_c_rotor_rollout_flies_conditions_with_trajectories_and_events_as_the_python_loop(rotor_model, kw,
                                                                                              recwarn):
    c = sim.run(model=rotor_model, duration=2.0, conditions=ROTOR_CONDITIONS, **kw)
    assert c.actuation == "rotors"
    assert not [w for w in recwarn if "Python loop" in str(w.message)]  # no fallback
    p = sim.run(model=rotor_model, duration=2.0, backend="python", conditions=ROTOR_CONDITIONS, **kw)
    _agree(c, p, ROTOR_FIELDS + ("chi_measured", "dchi_measured"))
    # the conditions act: the same task without them flies otherwise
    clean = sim.run(model=rotor_model, duration=2.0, **kw)
    assert np.abs(clean.chi - c.chi).max() > 1e-4
    # the fault: rotor 1 (column 0) produces 0.8 of its (lagged, clipped) thrust from t = 0.8 s
    k = int(np.searchsorted(c.t, 0.8))
    ratio = c.rotor_thrust[k + 20:, 0].sum() / c.rotor_thrust_cmd[k + 20:, 0].sum()
    assert abs(ratio - 0.8) < 0.05


def _same_as_run(b, i, r, names):
    assert b.status[i] == r.status and b.rows[i] == r.t.size
    for name in names:
        np.testing.assert_array_equal(b.logs[name][i][:b.rows[i]], getattr(r, name), err_msg=f"run {i}: {name}")
    np.testing.assert_array_equal(b.chi[i], r.chi[-1])
    np.testing.assert_array_equal(b.targets[i], r.target if r.reference is None else r.reference[-1])


BATCH_LOGS = ("chi", "dchi", "thrust", "joint_torque", "chi_measured", "dchi_measured", "ee_pos_err", "ee_euler_err")


def test_run_batch_flies_per_run_trajectories_and_conditions_as_sim_run(model):
    """Each entry bit for bit the single run: per-run lists (None = none), one for all, scenario-dict keys."""
    circles = [dict(CIRCLE, radius=r) for r in (0.05, 0.1)]
    trajectories = [circles[0], None, circles[1], circles[1]]
    winds = [None, {"wind": {"kind": "constant", "velocity": [2.0, 0.0, 0.0]}, "drag": {"coefficients": 0.1}},
             {"sensing": {"position": 0.001, "seed": 1}}, {"sensing": {"position": 0.001, "seed": 2}}]
    b = sim.run_batch(model=model, trajectories=trajectories, conditions=winds, duration=1.0, threads=2,
                      log=BATCH_LOGS)
    for i in range(4):
        _same_as_run(b, i, sim.run(model=model, duration=1.0, trajectory=trajectories[i], conditions=winds[i]),
                     BATCH_LOGS)
    # the seeds differ: so do the runs
    assert not np.array_equal(b.logs["chi_measured"][2], b.logs["chi_measured"][3])
    # one Dryden wind for all, the runs differing in their targets; per-run settings in scenario dicts
    gust = {"wind": {"kind": "dryden", "velocity": [2.0, 0.0, 0.0], "intensity": [0.5, 0.5, 0.3], "seed": 4},
            "drag": {"coefficients": 0.1}}
    targets = [[0.7, 0.5, 1.4], [0.8, 0.45, 1.35]]
    b2 = sim.run_batch(model=model, targets=targets, conditions=gust, duration=0.5, log=BATCH_LOGS)
    for i in range(2):
        _same_as_run(b2, i, sim.run(model=model, duration=0.5, target=targets[i], conditions=gust), BATCH_LOGS)
    b3 = sim.run_batch([{"trajectory": CIRCLE, "conditions": gust}, {"target": targets[0]}], model=model,
                       duration=0.5, log=BATCH_LOGS)
    _same_as_run(b3, 0, sim.run(model=model, duration=0.5, trajectory=CIRCLE, conditions=gust), BATCH_LOGS)
    _same_as_run(b3, 1, sim.run(model=model, duration=0.5, target=targets[0]), BATCH_LOGS)
    # a run of b3 without either is the plain batch's, bit for bit
    plain = sim.run_batch(targets=targets[:1], model=model, duration=0.5, log=BATCH_LOGS)
    np.testing.assert_array_equal(plain.logs["chi"][0], b3.logs["chi"][1])


def test_run_batch_flies_a_scenario_files_trajectory_and_conditions(model, tmp_path):
    f = tmp_path / "circle.toml"
    f.write_text(f'[scenario]\nduration = 0.5\n[trajectory]\nkind = "circle"\ncenter = {list(CENTER)}\n'
                 '[wind]\nkind = "constant"\nvelocity = [1.0, 0.0, 0.0]\n[drag]\ncoefficients = 0.2\n')
    b = sim.run_batch(scenarios=[f, f], model=model, log=BATCH_LOGS)
    r = sim.run(f, model=model)
    for i in range(2):
        _same_as_run(b, i, r, BATCH_LOGS)


def test_run_batch_refuses_what_it_cannot_fly(model, tmp_path):
    from amv_codegen.spec.config import ConfigError

    f = tmp_path / "grasp.toml"
    f.write_text("[scenario]\nduration = 0.5\n[[event]]\nt = 0.2\npayload_mass = 0.3\n")
    with pytest.raises(ConfigError, match="payload events") as info:
        sim.run_batch(scenarios=[f, f], model=model)
    assert info.value.path == str(f)
    with pytest.raises(ConfigError, match="runs\\[1\\].target.*not both"):
        sim.run_batch(targets=[None, [0.7, 0.5, 1.4]], trajectories=CIRCLE, model=model, duration=0.1)
    with pytest.raises(ValueError, match="different lengths"):
        sim.run_batch(targets=[[0.7, 0.5, 1.4]] * 2, conditions=[None] * 3, model=model, duration=0.1)


def test_run_batch_flies_conditions_and_trajectories_on_the_rotor_plant_as_sim_run(rotor_model):
    trajectories = [CIRCLE, None, CIRCLE]
    conditions = [ROTOR_CONDITIONS, ROTOR_CONDITIONS, None]
    logs = ("chi", "dchi", "thrust", "chi_measured", "ee_pos_err")
    b = sim.run_batch(model=rotor_model, trajectories=trajectories, conditions=conditions, duration=1.0, threads=2,
                      log=logs)
    for i in range(3):
        r = sim.run(model=rotor_model, duration=1.0, trajectory=trajectories[i], conditions=conditions[i])
        _same_as_run(b, i, r, logs)
        np.testing.assert_array_equal(b.rotor_thrust[i], r.rotor_thrust[-1])


def test_run_batch_flies_rotor_drag_on_the_ideal_plant_of_a_rotor_model_as_sim_run(rotor_model):
    """Rotor drag acts at the rotors with either actuation: an ideal-plant batch of a model with rotors flies it too."""
    conditions = [{"wind": {"kind": "constant", "velocity": [3.0, 0.0, 0.0]}, "drag": {"rotor": 0.05}}, None]
    logs = ("chi", "dchi", "thrust")
    b = sim.run_batch(model=rotor_model, conditions=conditions, duration=0.5, threads=2, log=logs, actuation="ideal")
    assert b.actuation == "ideal" and b.rotor_thrust is None
    for i in range(2):
        r = sim.run(model=rotor_model, duration=0.5, conditions=conditions[i], actuation="ideal")
        _same_as_run(b, i, r, logs)
    # the drag moved the flight
    assert np.abs(b.logs["chi"][0, :b.rows[0]] - b.logs["chi"][1, :b.rows[1]]).max() > 1e-6


def test_run_batch_flies_trajectories_on_the_rotor_plant_as_sim_run(rotor_model):
    trajectories = [CIRCLE, None, dict(CIRCLE, radius=0.05)]
    b = sim.run_batch(model=rotor_model, trajectories=trajectories, duration=1.0, threads=2,
                      log=("chi", "dchi", "thrust", "ee_pos_err"))
    assert b.actuation == "rotors"
    for i in range(3):
        r = sim.run(model=rotor_model, duration=1.0, trajectory=trajectories[i])
        _same_as_run(b, i, r, ("chi", "dchi", "thrust", "ee_pos_err"))
        np.testing.assert_array_equal(b.rotor_thrust[i], r.rotor_thrust[-1])
