"""A free-flyer run's log, figures and replay page carry its quaternion (issue 25)."""

from __future__ import annotations

import math

import numpy as np

from amv_codegen import replay, sim
from amv_codegen.laws import rotations as rot
from amv_codegen.replay import kinematics
from amv_codegen.sim import rundir
from amv_codegen.sim.logfile import read_log
from amv_codegen.spec.scenario import Scenario


def test_freeflyer_run_directory_stores_q_v_bit_for_bit_and_replays_from_them(model, tmp_path):
    res = sim.run(Scenario(duration=0.5, base_euler0=(0.2, 0.3, -0.2)), model=model, coordinates="freeflyer")
    out = tmp_path / "run"
    rundir.write_run(res, out, figures=True)
    arrays, meta = read_log(out)
    np.testing.assert_array_equal(arrays["q"], res.q)
    np.testing.assert_array_equal(arrays["v"], res.v)
    assert (out / "base_and_joints.png").stat().st_size > 0
    page = replay.write_replay(out, res, model=model)
    assert page.exists() and page.stat().st_size > 0
    zyx = sim.run(Scenario(duration=0.5, base_euler0=(0.2, 0.3, -0.2)), model=model, coordinates="zyx")
    assert zyx.q is None and "q" not in read_log(_write(zyx, tmp_path / "zyx"))[0]


def _write(res, out):
    rundir.write_run(res, out)
    return out


def test_replay_kinematics_take_the_base_from_q_at_pitch_90_deg(model):
    R = rot.euler_zyx_to_matrix([0.3, math.pi / 2 - 1e-9, 0.2])
    q = np.concatenate(([0.1, 0.2, 1.5], rot.matrix_to_quaternion(R), [0.4, -0.6]))
    chi, _ = rot.zyx_from_freeflyer(q, np.zeros(8))
    p_e, R_e = model.freeflyer.ee_pose(q)
    from_q = kinematics.vehicle_frames(model.spec, chi[None], q=q[None])
    from_chi = kinematics.vehicle_frames(model.spec, chi[None])
    np.testing.assert_allclose(from_q.base_R[0], R, rtol=0, atol=1e-15)
    np.testing.assert_allclose(from_q.ee_p[0], p_e, rtol=0, atol=1e-14)
    np.testing.assert_allclose(from_q.ee_R[0], R_e, rtol=0, atol=1e-14)
    # the plain Euler angles lose digits there (asin near 1): what the quaternion avoids; the free-flyer view
    # solves its pitch and roll from R near the gimbal lock (rot.GIMBAL_COS_PITCH), so its angles keep them
    assert np.abs(rot.euler_zyx_to_matrix(rot.matrix_to_euler_zyx(R)) - R).max() > 1e-10
    assert np.abs(from_chi.base_R[0] - R).max() < 1e-15
    # and the page of such a log builds (its kinematics checked against the logged end effector)
    rows = 3
    source = {"t": np.arange(rows) * 0.01, "chi": np.tile(chi, (rows, 1)), "q": np.tile(q, (rows, 1)),
              "ee_pos": np.tile(p_e, (rows, 1)), "ee_euler": np.tile(rot.matrix_to_euler_zyx(R_e), (rows, 1))}
    html = replay.replay_html(source, model)
    assert "<html" in html.lower()
