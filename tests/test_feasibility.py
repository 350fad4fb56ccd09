"""Hover feasibility after rotor failures (amv_codegen.analysis.feasibility, docs/rotors.md).

The hover wrench with the true centre of mass, read from the gravity kernel, against the one from
the model file's masses; the margin programme (HiGHS through CasADi) against scipy's linprog, on
Borinot and on a random tilted hexarotor; Borinot's single failures; the command line.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from scipy.optimize import linprog

from amv_codegen.analysis.feasibility import failure_table, hover_margin, hover_wrench, vehicle_com
from amv_codegen.cli import feasibility as cli
from amv_codegen.runtime.model import default_model_dir

BORINOT = str(default_model_dir().parent / "borinot")
PELICAN = str(default_model_dir())


def _linprog_margin(W, w, lo, hi, e, yaw):
    """The same programme written apart: variables [u, s], max s, with scipy's HiGHS."""
    nr = W.shape[1]
    rows = [r for r in range(6) if (yaw or r != 5) and (np.any(W[r] != 0) or w[r] != 0)]
    A_eq = np.c_[W[rows], np.zeros(len(rows))]
    A_ub, b_ub = [], []
    for i in range(nr):
        if e[i] > 0:
            row = np.zeros(nr + 1)
            row[i], row[nr] = -1.0, 1.0  # s - u_i <= -e lo
            A_ub.append(row)
            b_ub.append(-e[i] * lo[i])
            row = np.zeros(nr + 1)
            row[i], row[nr] = 1.0, 1.0  # u_i + s <= e hi
            A_ub.append(row)
            b_ub.append(e[i] * hi[i])
    bounds = [(None, None) if e[i] > 0 else (0.0, 0.0) for i in range(nr)] + [(None, None)]
    c = np.zeros(nr + 1)
    c[nr] = -1.0
    r = linprog(c, A_ub=np.array(A_ub), b_ub=np.array(b_ub), A_eq=A_eq, b_eq=w[rows], bounds=bounds, method="highs")
    return r.x[nr] if r.status == 0 else -math.inf


def test_the_hover_wrench_is_the_weight_and_its_moment_about_b_from_the_masses(borinot, quadx):
    """The gravity kernel's moment equals p_CoM x (m g e_z) with p_CoM from the model file's masses and
    the link_points kernel, at several arm configurations."""
    rng = np.random.default_rng(5)
    for m in (borinot, quadx):
        for _ in range(4):
            q = rng.uniform(-1.0, 1.0, m.n_joints)
            w = hover_wrench(m, q)
            weight = np.array([0.0, 0.0, m.total_mass * m.spec.gravity])
            np.testing.assert_allclose(w[:3], weight, rtol=1e-12)
            np.testing.assert_allclose(w[3:], np.cross(vehicle_com(m, q), weight), atol=1e-10)
    com = vehicle_com(borinot)
    assert com[0] == pytest.approx(5.85e-3, abs=1e-5) and com[1] == pytest.approx(-3.07e-3, abs=1e-5)


def test_the_margin_programme_equals_scipys_on_borinot_and_a_tilted_hexarotor(borinot):
    W = borinot.rotor_wrench_matrix()
    rs = borinot.rotors
    w = hover_wrench(borinot)
    rng = np.random.default_rng(2)
    # a tilted hexarotor: rotors on a 0.25 m circle, axes tilted 20 deg alternately, alternate spins
    Wt = np.zeros((6, 6))
    for i in range(6):
        a = i * math.pi / 3
        p = 0.25 * np.array([math.cos(a), math.sin(a), 0.0])
        t = math.radians(20.0) * (1 if i % 2 else -1)
        ax = np.array([-math.sin(a) * math.sin(t), math.cos(a) * math.sin(t), math.cos(t)])
        Wt[:, i] = np.concatenate((ax, np.cross(p, ax) + (1 if i % 2 else -1) * 0.017 * ax))
    wt = np.array([0.0, 0.0, 25.0, 0.05, -0.03, 0.0])
    cases = 0
    for Wm, wm in ((W, w), (Wt, wt)):
        for k in (0, 1, 2):
            for lost in itertools.combinations(range(6), k):
                e = np.ones(6)
                e[list(lost)] = 0.0
                if k == 1:
                    e[rng.integers(6)] = rng.choice([1.0, 0.5])  # now and then a partial rotor as well
                for yaw in (True, False):
                    got = hover_margin(Wm, wm, thrust_min=rs.thrust_min, thrust_max=rs.thrust_max, effectiveness=e,
                                       yaw=yaw)
                    want = _linprog_margin(Wm, wm, rs.thrust_min, rs.thrust_max, e, yaw)
                    if want == -math.inf:
                        assert got.s == -math.inf, (lost, yaw)
                    else:
                        assert got.s == pytest.approx(want, abs=1e-7), (lost, yaw)
                        u = got.thrusts
                        np.testing.assert_allclose(Wm @ u if yaw else (Wm @ u)[:5], wm if yaw else wm[:5], atol=1e-7)
                    cases += 1
    assert cases == 2 * 2 * 22


def test_borinot_hovers_after_losing_rotor_2_3_or_4_and_not_1_5_or_6(borinot):
    """With the CoM moment: single-failure margins +0.32, +0.68, +0.36 N for rotors 2, 3, 4 (yaw held);
    1, 5, 6 infeasible with yaw, feasible with yaw given up.  Without the moment (the hover wrench
    [m g, 0, 0, 0]) every single failure has margin 0: the moment is what decides."""
    single = {c.lost[0]: c for c in failure_table(borinot, max_failures=1) if len(c.lost) == 1}
    assert single[2].with_yaw.s == pytest.approx(0.316, abs=2e-3)
    assert single[3].with_yaw.s == pytest.approx(0.680, abs=2e-3)
    assert single[4].with_yaw.s == pytest.approx(0.364, abs=2e-3)
    assert [r for r, c in single.items() if c.verdict == "holds"] == [2, 3, 4]
    assert [r for r, c in single.items() if c.verdict == "spins"] == [1, 5, 6]
    rs = borinot.rotors
    flat = np.array([0.0, 0.0, borinot.total_mass * borinot.spec.gravity, 0.0, 0.0, 0.0])
    for r in range(6):
        e = np.ones(6)
        e[r] = 0.0
        s = hover_margin(borinot.rotor_wrench_matrix(), flat, thrust_min=rs.thrust_min, thrust_max=rs.thrust_max,
                         effectiveness=e).s
        assert abs(s) < 1e-9, r


def test_the_feasibility_command_writes_the_table_and_json(tmp_path, capsys):
    out, js = tmp_path / "table.md", tmp_path / "f.json"
    assert cli.main(["--model", BORINOT, "--out", str(out), "--json", str(js)]) == 0
    text = out.read_text()
    assert "| 3 | +0.6801 |" in text and "| 1, 4 | infeasible (rank) |" in text
    doc = json.loads(js.read_text())
    assert len(doc["cases"]) == 1 + 6 + 15
    assert [c["lost"] for c in doc["cases"] if c["verdict"] == "holds"] == [[], [2], [3], [4]]


@pytest.mark.parametrize("argv, what", [
    (["--model", PELICAN], "no [[rotor]] tables"),
    (["--model", BORINOT, "--q", "0.1"], "--q 0.1"),
    (["--model", BORINOT, "--max-failures", "3"], "--max-failures"),
    (["--model", "no/such/dir"], "--model no/such/dir"),
])
def test_bad_feasibility_input_is_one_line_and_exit_2(argv, what, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and what in err[0]
