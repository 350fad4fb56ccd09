"""``[controller] task``: the CLIK (10) on a selection of EE coordinates (Borinot: no EE roll)."""

from __future__ import annotations

import numpy as np
import pytest

from amv_codegen import sim
from amv_codegen.laws.clik import T_A_inv_times, _euler_zyx, clik_rate, task_rows
from amv_codegen.laws.hierarchy import HierarchicalController, Target
from amv_codegen.runtime import loop as compiled_loop
from amv_codegen.spec.config import ConfigError, ControllerOptions, Gains, config_from_spec
from amv_codegen.spec.limits import options_from_dict

NO_ROLL = ("x", "y", "z", "yaw", "pitch")


@pytest.mark.parametrize("task", [[], ["x", "x"], ["x", "roll_rate"], "xyz", [1, 2]])
def test_task_refuses_empty_repeated_or_unknown_coordinates(task):
    with pytest.raises(ConfigError) as exc:
        options_from_dict({"task": task}, source="m.toml")
    assert exc.value.field == "controller.task" and "m.toml" in str(exc.value)


def test_task_is_kept_in_pose_order_and_all_six_means_the_paper_path():
    assert ControllerOptions(task=["pitch", "x", "yaw", "z", "y"]).task == NO_ROLL
    assert task_rows(ControllerOptions().task) is None
    assert task_rows(NO_ROLL) == (0, 1, 2, 3, 4)


def test_borinot_loses_exactly_the_ee_roll(borinot):
    chi = np.zeros(borinot.nq)
    chi[2] = 2.0
    Jg, _ = borinot.jacobians(chi)
    Ja = np.array(T_A_inv_times(_euler_zyx(borinot.ee_pose(chi)[1]), Jg)).reshape(6, -1)
    U, s, _ = np.linalg.svd(Ja)
    assert s[-1] < 1e-12 and abs(abs(U[5, -1]) - 1.0) < 1e-12  # the left null vector is e_roll
    assert np.linalg.svd(Ja[:5], compute_uv=False)[-1] > 0.5  # without it: full rank


def test_selected_clik_rate_solves_the_selected_rows(borinot):
    rng = np.random.default_rng(3)
    rows = task_rows(NO_ROLL)
    for _ in range(5):
        chi = np.concatenate([[0.1, -0.2, 2.0], rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.5, 0.5, 2)])
        gamma_r = np.concatenate([chi[:4], chi[6:]])
        dsig = rng.uniform(-0.3, 0.3, 2)
        x_ed = np.concatenate([rng.uniform(-0.5, 0.5, 3) + [0, 0, 1.6], rng.uniform(-0.3, 0.3, 3)])
        ck = clik_rate(borinot, gamma_r, sigma_b=chi[4:6], dsigma_b=dsig, x_ed=x_ed, rows=rows)
        assert not ck.dls_active and ck.sigma_min > 1e-3
        # the EE's ZYX-angle rates (finite differences of the pose) under dgamma_r and dsigma_b are K e on the rows
        h = 1e-6

        def pose(g, sig):
            p, R = borinot.ee_pose(np.concatenate([g[:4], sig, g[4:]]))
            return np.concatenate([p, _euler_zyx(R)])

        rate = (pose(gamma_r + h * ck.dgamma_r, chi[4:6] + h * dsig) - pose(gamma_r - h * ck.dgamma_r, chi[4:6] - h * dsig)) / (2 * h)
        np.testing.assert_allclose(rate[list(rows)], ck.error[list(rows)], atol=1e-6)


def test_c_controller_equals_python_with_a_task(borinot):
    rng = np.random.default_rng(11)
    opts = ControllerOptions(task=NO_ROLL)
    py = HierarchicalController(borinot, Gains(), dt=1e-3, options=opts)
    cc = compiled_loop.CompiledController(borinot, Gains(), dt=1e-3, options=opts)
    for _ in range(10):
        chi = np.concatenate([rng.uniform(-0.2, 0.2, 2), [2.0], rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.5, 0.5, 2)])
        dchi = rng.uniform(-0.3, 0.3, borinot.nq)
        target = Target(position=rng.uniform(-0.3, 0.3, 3) + [0, 0, 1.6], euler=rng.uniform(-0.3, 0.3, 3))
        for ctrl in (py, cc):
            ctrl.reset(chi)
        for _ in range(2):
            op, oc = py.step(chi, dchi, target=target), cc.step(chi, dchi, target=target)
            for name in ("commands", "gamma_r", "ddchi"):
                np.testing.assert_allclose(getattr(oc, name), getattr(op, name), rtol=1e-11, atol=1e-11)
            np.testing.assert_allclose(cc.state.gamma_r, py.state.gamma_r, rtol=1e-12, atol=1e-12)
            assert oc.dls_active == op.dls_active is False
            assert abs(oc.sigma_min - op.sigma_min) < 1e-9
            chi = chi + 1e-3 * dchi


def test_borinot_bundled_scenario_converges_without_damped_least_squares(borinot):
    assert config_from_spec(borinot.spec).options.task == NO_ROLL  # the bundled model file's task
    r = sim.run(model=borinot)  # reach_0.5m, 60 s on the rotors
    assert r.status == "ok" and r.summary()["converged"] and not r.dls_active.any()
    t = r.settling_time(0.01)
    assert t is not None and t < 15.0  # 13.0 s; 33.4 s with all six coordinates and the former gains


def test_stability_and_tuner_checks_run_on_borinot(borinot):
    from amv_codegen.analysis.stability import analyse
    from amv_codegen.analysis.tune import Tuner

    r = analyse(borinot, run=False, with_step_bounds=False)
    w = r["whole"]
    assert w["equilibrium_family_dim"] == 1  # the CLIK's null space: the planar arm's elbow motion
    assert w["locally_asymptotically_stable"] and w["sampled"]["stable"]
    assert w["n_states"] - len(w["eigenvalues"]) == 1
    tuner = Tuner(borinot, horizon=1.0, robust=None)
    st = tuner.stability(tuner.published)
    assert np.isfinite(st["max_real_part"]) and st["max_real_part"] < 0.0
