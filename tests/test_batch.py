"""``amv_codegen.sim.run_batch``: N closed-loop runs over threads equal N serial runs, bit for bit.

Correctness only; the batch throughput is measured by ``python -m bench`` (bench/batch.py).
"""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import replace

import numpy as np
import pytest

from amv_codegen.contract import layouts
from amv_codegen.spec.config import ConfigError, Gains
from amv_codegen.sim import BatchResult, run, run_batch
from amv_codegen.runtime import loop as compiled_loop

pytestmark = pytest.mark.tools("cc")

#: Every array of a run's log, in Result's vocabulary (what log="all" keeps).
FIELDS = tuple(a.name for a in layouts.LOG_ARRAYS)
TARGETS = [[0.77587, 0.5, 1.3816], [0.70, 0.45, 1.30], [0.80, 0.55, 1.42, 0.2, 0.0, 0.0], [0.75, 0.48, 1.35]]


def _serial(model, i, duration, **kw):
    return run(model=model, target=TARGETS[i], duration=duration, backend="c", **kw)


def test_batch_equals_serial_runs_bit_for_bit(model):
    res = run_batch(targets=TARGETS, model=model, duration=0.5, log="all", threads=2)
    assert isinstance(res, BatchResult) and len(res) == len(TARGETS)
    assert res.status == ["ok"] * len(TARGETS) and res.stop_reason == ["done"] * len(TARGETS)
    for i in range(len(TARGETS)):
        r = _serial(model, i, 0.5)
        assert res.rows[i] == r.t.size
        assert np.array_equal(res.chi[i], r.chi[-1]) and np.array_equal(res.dchi[i], r.dchi[-1])
        assert np.array_equal(res.ee_pos[i], r.ee_pos[-1])
        assert res.t_final[i] == pytest.approx(r.t[-1], abs=1e-12)
        assert set(res.logs) == set(FIELDS)
        for name in FIELDS:  # the same names, types and values as the Result (also the derived EE errors)
            got = res.logs[name][i, : res.rows[i]]
            want = getattr(r, name)
            assert got.dtype == want.dtype and np.array_equal(got.reshape(want.shape), want), name


def test_log_names_are_the_result_vocabulary(model):
    res = run_batch(targets=TARGETS[:2], model=model, duration=0.2, log=("ee_pos_err", "saturated"))
    assert set(res.logs) == {"ee_pos_err", "saturated"}  # the EE pose it is computed from is not returned
    assert res.logs["saturated"].dtype == bool
    r = _serial(model, 1, 0.2)
    assert np.array_equal(res.logs["ee_pos_err"][1, : res.rows[1]], r.ee_pos_err)
    # the C member's name is not a second vocabulary: refused, with the name to use
    with pytest.raises(ValueError, match="'saturation' is the array 'saturated'"):
        run_batch(targets=TARGETS[:1], model=model, duration=0.05, log=("saturation",))


def test_settling_times_per_run_equal_the_results(model):
    # 70 s: the paper's target settles under 1 cm at ~63 s, not yet under 1 mm; the last run diverges (5 ms step)
    scen = [{"target": TARGETS[0]}, {"target": TARGETS[1]}, {"target": TARGETS[2]}, {"target": TARGETS[3], "dt": 0.005}]
    res = run_batch(scen, model=model, duration=70.0, log=("ee_pos_err",))
    assert res.status[3] == "diverged"
    for threshold in (0.01, 0.001, 0.5):
        got = res.settling_time(threshold)
        assert got.shape == (4,)
        for i, item in enumerate(scen):
            want = run(model=model, duration=70.0, **item).settling_time(threshold)
            if want is None:
                assert np.isnan(got[i]), (threshold, i)
            else:
                assert got[i] == want, (threshold, i)
    t_1cm = res.settling_time(0.01)
    assert 60.0 < t_1cm[0] < 65.0 and np.isnan(t_1cm[3]) and np.isnan(res.settling_time(0.001)[0])
    with pytest.raises(ValueError, match="ee_pos_err"):
        run_batch(targets=TARGETS[:1], model=model, duration=0.05).settling_time(0.01)


def test_thread_count_does_not_change_results(model):
    targets = [TARGETS[i % len(TARGETS)] for i in range(9)]
    g0 = Gains()
    stiff = replace(g0, z=replace(g0.z, kp=1.2 * g0.z.kp))
    gains = [g0 if i % 2 else stiff for i in range(9)]
    a = run_batch(targets=targets, gains=gains, model=model, duration=0.3, threads=1, log=("ee_pos",))
    b = run_batch(targets=targets, gains=gains, model=model, duration=0.3, threads=2, log=("ee_pos",))
    c = run_batch(targets=targets, gains=gains, model=model, duration=0.3, threads=7, log=("ee_pos",))
    assert a.threads == 1 and b.threads == 2 and c.threads == 7
    for other in (b, c):
        assert np.array_equal(a.chi, other.chi) and np.array_equal(a.dchi, other.dchi)
        assert np.array_equal(a.logs["ee_pos"], other.logs["ee_pos"])
    # identical scenarios give identical results, wherever they ran
    assert np.array_equal(a.chi[0], a.chi[4]) and np.array_equal(c.chi[0], c.chi[8])
    # and the gains reached C: scenario 1 (published) differs from a stiff-z run of the same target
    assert not np.array_equal(a.chi[1], run_batch(targets=[targets[1]], gains=[stiff], model=model, duration=0.3).chi[0])
    assert np.array_equal(a.chi[1], run(model=model, target=targets[1], gains=g0, duration=0.3).chi[-1])


def test_mixed_scenarios_payloads_and_durations(model):
    scen = [
        {"target": TARGETS[1], "payload": 0.2},
        {"target": TARGETS[2], "payload": [0.1, 0.0, 0.0, 0.02], "duration": 0.2},
        {"duration": 0.4, "integrator": "semi_implicit_euler"},
        None,
    ]
    res = run_batch(scen, model=model, duration=0.3, log=("chi",))
    assert res.rows.tolist() == [301, 201, 401, 301]
    assert res.logs["chi"].shape == (4, 401, model.nq)
    refs = [
        run(model=model.with_payload(0.2), target=TARGETS[1], duration=0.3),
        run(model=model.with_payload(0.1, [0.0, 0.0, 0.02]), target=TARGETS[2], duration=0.2),
        run(model=model, duration=0.4, integrator="semi_implicit_euler"),
        run(model=model, duration=0.3),
    ]
    for i, r in enumerate(refs):
        assert np.array_equal(res.chi[i], r.chi[-1])
        assert np.array_equal(res.logs["chi"][i, : res.rows[i]], r.chi)
    assert not np.array_equal(res.chi[0], run_batch(targets=[TARGETS[1]], model=model, duration=0.3).chi[0])


def test_divergence_is_reported_like_serial(model):
    # dt = 5 ms destabilises the sampled wrist loop of the published gains
    res = run_batch(targets=TARGETS[:2], model=model, duration=20.0, dt=0.005)
    r = run(model=model, target=TARGETS[0], duration=20.0, dt=0.005)
    assert r.status == "diverged"
    assert res.status[0] == "diverged" and res.stop_reason[0] != "done"
    assert res.rows[0] == r.t.size


def test_shapes_and_defaults(model):
    res = run_batch(targets=TARGETS[:3], model=model, duration=0.05)
    assert res.chi.shape == (3, model.nq) and res.dchi.shape == (3, model.nq)
    assert res.ee_pos.shape == (3, 3) and res.ee_pos_err.shape == (3, 3) and res.targets.shape == (3, 6)
    assert res.logs == {} and res.n_ok == 3
    assert res.ee_pos_err_norm.shape == (3,)
    assert res.rows.tolist() == [51, 51, 51]
    assert 1 <= res.threads <= 3


def test_errors(model):
    with pytest.raises(ValueError, match="give scenarios"):
        run_batch(model=model)
    with pytest.raises(ValueError, match="no scenarios"):
        run_batch([], model=model)
    with pytest.raises(ValueError, match="different lengths"):
        run_batch(targets=TARGETS[:2], payloads=[0.1], model=model)
    with pytest.raises(ValueError, match="threads"):
        run_batch(targets=TARGETS[:1], model=model, threads=0)
    with pytest.raises(ValueError, match="unknown array"):
        run_batch(targets=TARGETS[:1], model=model, log=("nope",))
    with pytest.raises(ValueError, match="unknown key"):
        run_batch([{"tagret": [1, 2, 3]}], model=model)
    with pytest.raises(ValueError, match="payload"):
        run_batch(payloads=[[1.0, 2.0]], model=model)
    with pytest.raises(ValueError, match="payload mass"):
        run_batch(payloads=[-1.0], model=model)
    with pytest.raises(ConfigError):
        run_batch(targets=[[1.0, 2.0]], model=model)
    with pytest.raises(ConfigError):
        run_batch(targets=TARGETS[:1], model=model, integrator="leapfrog")
    with pytest.raises(ValueError, match="GiB"):
        run_batch(targets=TARGETS[:1] * 1000, model=model, duration=200.0, log="all")


@pytest.mark.tools("nm")
def test_generated_code_has_no_writable_static_data(model):
    """What makes concurrent rollouts safe: no static mutable state in the compiled loop (checkout slots, caches)."""
    nm = shutil.which("nm")
    lib = compiled_loop.load_loop(model).library
    out = subprocess.run([nm, str(lib)], capture_output=True, text=True, check=True).stdout
    writable = [line.split()[-1] for line in out.splitlines() if len(line.split()) == 3 and line.split()[1] in "dDbBcCsSgG"]
    ours = [s for s in writable if not (s.startswith("_") or s.startswith("completed."))]
    assert ours == [], f"writable static data in the generated loop: {ours}"


def test_cli_batch_writes_final_states(tmp_path, model):
    from amv_codegen.cli.sim import main

    tfile = tmp_path / "targets.txt"
    tfile.write_text("# x y z [yaw pitch roll]\n0.77587 0.5 1.3816\n0.7, 0.45, 1.30\n\n0.8 0.55 1.42 0.2 0 0  # attitude\n")
    out = tmp_path / "run"
    assert main(["--batch", str(tfile), "--duration", "0.2", "--threads", "2", "--out", str(out), "--quiet"]) == 0
    data = np.load(out / "batch.npz")
    assert data["chi"].shape == (3, model.nq) and list(data["status"]) == ["ok"] * 3
    for i, tg in enumerate([TARGETS[0], TARGETS[1], TARGETS[2]]):
        r = run(model=model, target=tg, duration=0.2)
        assert np.array_equal(data["chi"][i], r.chi[-1])
    import json

    summary = json.loads((out / "batch_summary.json").read_text())
    assert summary["runs"] == 3 and summary["ok"] == 3 and summary["threads"] == 2


@pytest.mark.parametrize("argv_tail, text, match", [
    (["--threads", "2"], None, "--threads applies to --batch only"),
    (["--target", "1", "2", "3"], "1 2 3\n", "do not combine"),
    (["--backend", "python"], "1 2 3\n", "do not combine"),
    ([], "1 2\n", "line 1"),
    ([], "a b c\n", "expected numbers"),
    ([], "# nothing\n", "no targets"),
])
def test_cli_batch_bad_input(tmp_path, capsys, argv_tail, text, match):
    from amv_codegen.cli.sim import EXIT_BAD_INPUT, main

    argv = list(argv_tail)
    if text is not None:
        f = tmp_path / "t.txt"
        f.write_text(text)
        argv = ["--batch", str(f), *argv]
    assert main([*argv, "--out", str(tmp_path / "o"), "--quiet"]) == EXIT_BAD_INPUT
    assert match in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_cli_batch_default_run_directory(tmp_path, monkeypatch):
    import re

    from amv_codegen.cli.sim import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "t.txt").write_text("0.77587 0.5 1.3816\n")
    assert main(["--batch", "t.txt", "--duration", "0.05", "--quiet"]) == 0
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert re.fullmatch(r"paper-batch-\d{8}-\d{6}(-\d+)?", run_dir.name)
    assert sorted(p.name for p in run_dir.iterdir()) == ["RUN.json", "batch.npz", "batch_summary.json"]


def test_per_run_motor_time_constants_are_each_the_sim_run_of_the_same_conditions():
    kw = dict(model="pelican_2dof_quadx", actuation="rotors", duration=0.3)
    conds = [{"motor": {"time_constant": t}} for t in (0.01, 0.05, 0.1)]
    b = run_batch(conditions=conds, **kw)
    for i, c in enumerate(conds):
        np.testing.assert_array_equal(b.chi[i], run(conditions=c, **kw).chi[-1])
    assert np.abs(b.chi[0] - b.chi[2]).max() > 1e-4  # other motors, other states
