"""The controller integrals are logged per period, identically by both backends."""

import numpy as np

from amv_codegen import sim


def test_integrals_are_logged_and_agree_between_backends(tmp_path):
    rc = sim.run(duration=2.0, backend="c")
    rp = sim.run(duration=2.0, backend="python")
    assert rc.integrals.shape == (rc.t.size, 4)
    assert np.abs(rc.integrals - rp.integrals).max() < 1e-9
    st = rc.final_state
    assert np.allclose(rc.integrals[-1], [st.int_xy[0], st.int_xy[1], st.int_z, st.int_yaw], rtol=0, atol=1e-15)
    # the x-y integral accumulates error * dt: positive x error at the start (target ahead)
    assert rc.integrals[1, 0] > 0 and abs(rc.integrals[1, 0] - 2 * rc.integrals[0, 0]) < 1e-4
    from amv_codegen.sim.logfile import read_log
    from amv_codegen.sim.rundir import write_run

    write_run(rc, tmp_path, csv=True)
    z = read_log(tmp_path / "log.npz")[0]
    assert np.array_equal(z["integrals"], rc.integrals)
    header = (tmp_path / "log.csv").read_text().splitlines()[0]
    assert "integrals_3" in header
