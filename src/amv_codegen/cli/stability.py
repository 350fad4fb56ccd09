"""``amv-stability`` (``python -m amv_codegen.cli.stability``): the paper's stability section (eqs. 16-22), computed for a model and gains.

The analysis is :mod:`amv_codegen.analysis.stability`; this module checks the
options, runs it and writes into the run directory (``--out``, default
``runs/stability-<YYYYmmdd-HHMMSS>/``, :func:`amv_codegen.sim.rundir.new_run_dir`):

* ``stability.json`` -- everything (per-loop A, eigenvalues, P, lambda_max(P),
  lambda_min(Q), the eq. (20)/(21) check along the run; the whole loop's
  continuous and sampled eigenvalues, modes, dominant time constants; the
  fitted EE-error decay rate);
* ``stability.md`` -- the same as a readable report;
* ``poles.png`` -- pole map (whole loop, per loop, sampled map).

Exit status (:mod:`amv_codegen.cli.common`): 0 analysed (whatever the verdict),
1 the analysis failed, 2 bad input.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from amv_codegen.cli.common import EXIT_BAD_INPUT, EXIT_FAILURE, EXIT_OK, BadInput, Parser, interruptible, parse_command_line, print_error
from amv_codegen.sim.reports import json_safe
from amv_codegen.sim.rundir import RUNS_ROOT, new_run_dir
from amv_codegen.spec import files

__all__ = ["PROG", "main", "build_parser", "report_dict", "write_report", "findings", "format_rho"]

PROG = "python -m amv_codegen.cli.stability"

_DESCRIPTION = """\
Check the stability argument of the paper (eqs. 16-22) on the generated model.

Per loop (roll/pitch, yaw, x-y, z, each joint, CLIK) the closed loop is written
as dx = A x + U (eq. 16) from the model linearised at the target equilibrium
(hover at the target with the arm's static load); the report gives A's
eigenvalues, whether it is Hurwitz, P from A^T P + P A = -Q (Q = q I, default
I), lambda_max(P), lambda_min(Q) and checks the bound
||x|| >= 2 lambda_max(P) ||U|| / lambda_min(Q) (eq. 20 in its correct form; eq.
21 is the Q = I case) along a simulated run of the scenario, with U = dx/dt - A x.

The complete closed loop (vehicle + arm + all controller states) is linearised
with CasADi's Jacobians, continuous-time and as the sampled one-period map the
simulator runs; its eigenvalues give local asymptotic stability and the
dominant time constant, compared with the decay rate fitted to the simulated
EE error envelope.  Eq. (22) is checked on the linearisation: is the sum of
the loops' x^T P x a Lyapunov function of the coupled loop?

The stable integration step: the largest dt for which the sampled map
(period control_every * dt) has spectral radius < 1, for every integrator and
for the plant integrated exactly; a scenario whose dt is above it is warned
about on stderr (also with --quiet).  The console shows the main findings in a
few lines; stability.md and stability.json have everything.
"""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``amv-stability`` (its ``error`` raises :class:`~amv_codegen.cli.common.BadInput`)."""
    p = Parser(prog=PROG, description=_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", metavar="DIR", help="generated model directory (default: the bundled benchmark)")
    p.add_argument("--gains", metavar="FILE", help="gains TOML ([gains] or its sub-tables); default the model's (paper's)")
    p.add_argument("--scenario", metavar="FILE", help="scenario TOML (default: the model's [scenario], the paper's task)")
    p.add_argument("--duration", type=float, metavar="S", help="simulated time of the run used for U(t) and the fit")
    p.add_argument("--yaw-kp", type=float, metavar="K", help="override gains.yaw.kp (e.g. +3 to see the wrong sign)")
    p.add_argument("--q-scale", type=float, default=1.0, metavar="Q",
                   help="Q = Q_SCALE * I in every Lyapunov equation (default 1: the paper's eq. 21)")
    p.add_argument("--stride", type=int, default=1, metavar="K", help="use every K-th logged row for U(t) (default 1)")
    p.add_argument("--out", metavar="DIR", help="run directory (default runs/stability-<YYYYmmdd-HHMMSS>)")
    p.add_argument("--actuation", choices=("ideal", "rotors"), default="ideal",
                   help="the plant of the linearised loop and of the run: the ideal wrench of eq. (9) (default), or "
                        "the model's [[rotor]] tables: the controller's allocation to rotor thrusts, each a first-order "
                        "lag with the model's motor time constant, held over the control period; the report then "
                        "gives the largest motor time constant the loop tolerates")
    p.add_argument("--no-plot", action="store_true", help="skip poles.png")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors and warnings")
    return p


def _c(z, digits: int = 6) -> str:
    re, im = z
    if abs(im) < 1e-12:
        return f"{re:.{digits}g}"
    return f"{re:.{digits}g} {'+' if im >= 0 else '-'} {abs(im):.{digits}g}j"


def report_dict(r: dict) -> dict:
    """The JSON content of an :func:`amv_codegen.analysis.stability.analyse` result."""
    w = r["whole"]
    env = r["envelope"]
    vis = w["ee_visible_dominant"]
    cmp = None
    if env and env.get("time_constant_s") and vis and vis.get("time_constant_s"):
        cmp = {"linearised_ee_dominant_time_constant_s": vis["time_constant_s"],
               "fitted_time_constant_s": env["time_constant_s"],
               "ratio_fitted_over_linearised": env["time_constant_s"] / vis["time_constant_s"]}
    res = r["run"]
    cl = r["cl"]
    return json_safe({
        "model": cl.model.name,
        "actuation": cl.actuation,
        "gains": r["gains"].as_dict(),
        "scenario": r["scenario"].as_dict(),
        "equilibrium": dict(zip(cl.state_names(), r["equilibrium"].tolist())),
        "loops": [L.as_dict() for L in r["loops"]],
        "all_loops_hurwitz": all(L.hurwitz for L in r["loops"]),
        # whole_loop's private entries (_Ac, _Ad: the Jacobians themselves) are for callers, not the report
        "whole_loop": {k: v for k, v in w.items() if not k.startswith("_")},
        "composite_eq22": r.get("composite"),
        "step_bounds": r.get("step_bounds"),
        "lag_margin": r.get("lag_margin"),
        "envelope_fit": env,
        "time_constant_comparison": cmp,
        "run": None if res is None else {k: v for k, v in res.summary().items() if k != "notes"},
        "conventions": "bound ||x|| >= 2 lambda_max(P) ||U|| / lambda_min(Q) (CONVENTIONS.md, Stability); "
                       "eq. (21) of the paper is the Q = I case",
    })


def _ms(v) -> str:
    """A step in ms, 3 significant digits; None: not bounded."""
    if v is None:
        return "none found (stable over the scan)"
    return "unstable at every step" if v == 0 else f"{1e3 * v:#.3g} ms"


def format_rho(v) -> str:
    """A spectral radius; close to 1 written as ``1 - 1e-06`` so that the distance to 1 shows."""
    if v is None:
        return "-"
    if 0.99 < v < 1.0:
        return f"1 - {1.0 - v:.2g}"
    if 1.0 < v < 1.01:
        return f"1 + {v - 1.0:.2g}"
    return f"{v:.4g}"


def _g(v, digits: int = 2) -> str:
    """``v`` rounded to ``digits`` significant digits, written without an exponent from 1e-3 to 1e6 (``1000``, ``0.072``)."""
    r = float(f"{v:.{digits}g}")
    if r == 0 or not 1e-3 <= abs(r) < 1e6:
        return f"{r:.{digits}g}"
    return f"{r:f}".rstrip("0").rstrip(".")


def step_findings(d: dict) -> list[str]:
    """The step bounds of a :func:`report_dict` as one line, plus a warning line when the scenario's dt exceeds one."""
    sb = d.get("step_bounds")
    if not sb:
        return []
    from amv_codegen.analysis.stability import step_warning

    scn = d["scenario"]
    parts = ", ".join(f"{k} {_ms(v['dt_max_s'])}" for k, v in sb["by_integrator"].items())
    lines = [f"stable step dt, sampled map linearised at the target (control_every {sb['control_every']}): {parts}; sampled-data loop (plant integrated "
             f"exactly) {_ms(sb['sampled_data']['dt_max_s'])}; this scenario: {scn['integrator']} at "
             f"{1e3 * scn['dt']:.3g} ms"]
    if scn["integrator"] in sb["by_integrator"]:
        w = step_warning(sb, scn["dt"], scn["integrator"])
        if w:
            lines.append(f"warning: {w}")
    return lines


def findings(d: dict) -> list[str]:
    """The report's main findings as a few console lines (whole loop, slow modes, eq. 22, step bound, loops)."""
    w = d["whole_loop"]
    s = w["sampled"]
    out = [f"whole loop: {'locally asymptotically stable' if w['locally_asymptotically_stable'] else 'NOT stable'} "
           f"(max Re {_g(w['max_real_part'])} 1/s); sampled map {'stable' if s['stable'] else 'NOT stable'} "
           f"(spectral radius {format_rho(s['spectral_radius'])})"]
    dm = w.get("dominant_mode")
    vis = w.get("ee_visible_dominant")
    if dm and dm.get("time_constant_s") and w["locally_asymptotically_stable"]:
        line = (f"  slowest mode {_c(dm['eigenvalue'], 2)} 1/s (time constant {_g(dm['time_constant_s'])} s) "
                f"lives in {dm['state']}")
        if dm.get("set_by"):
            line += f": it sits at -ki of that loop ({dm['set_by']}), set by the integral gain alone"
        if vis is not dm:
            line += f"; the run does not excite it (EE contribution {dm['ee_contribution_m']:.1g} m)"
        out.append(line)
    if vis and vis.get("time_constant_s"):
        cmp = d.get("time_constant_comparison")
        fit = f" (fitted on the run: {cmp['fitted_time_constant_s']:.3g} s)" if cmp else ""
        out.append(f"  slowest mode in the EE position error: time constant {vis['time_constant_s']:.3g} s{fit}")
    cp = d.get("composite_eq22") or {}
    if cp.get("applicable"):
        if cp["negative_definite"]:
            out.append("eq. (22) holds locally: the summed Lyapunov derivative is negative definite")
        else:
            out.append(f"eq. (22) FAILS: the summed Lyapunov derivative dV/dt = z^T M z is not negative definite (max "
                       f"eigenvalue of M {_g(cp['max_eigenvalue_dVdt_matrix'])}, inter-loop coupling "
                       f"{_g(cp['coupling_norm'])}): the loops' Lyapunov functions do not prove the coupled loop stable; "
                       f"the eigenvalues above do")
    else:
        out.append(f"eq. (22) not checked: {cp.get('why')}")
    out.extend(step_findings(d))
    out.extend(lag_findings(d))
    out.append("per loop (eq. 16), bound ||x|| >= 2 lambda_max(P) ||U|| / lambda_min(Q) along the run:")
    for lp in d["loops"]:
        c = lp.get("condition") or {}
        line = f"  {lp['name']:<11} {'Hurwitz' if lp['hurwitz'] else 'NOT Hurwitz'}, max Re {_g(lp['max_real_part'])} 1/s"
        if c and c.get("fraction_holds") is not None:
            line += f", bound holds on {c['fraction_holds']:.0%} of the run"
            why = _why_bound_fails(c)
            if why:
                line += f": {why}"
        out.append(line)
    return out


def lag_findings(d: dict) -> list[str]:
    """The motor-lag margin and the rotor run's outcome of a :func:`report_dict` (``--actuation rotors``) as lines."""
    lm = d.get("lag_margin")
    if not lm:
        return []
    ms = lambda v: f"{1e3 * v:#.3g} ms"  # noqa: E731
    verdict = "stable" if lm["rho"] < 1.0 else "UNSTABLE"
    if lm["scale_max_stable"] is None:
        bound = f"unstable at every lag down to {lm['scanned_scales'][0]:g} x the model's"
    elif lm["scale_max_stable"] >= lm["scanned_scales"][1]:
        bound = f"stable up to {lm['scanned_scales'][1]:g} x the model's lag (the end of the scan)"
    else:
        bound = f"stable for motor time constants up to {ms(lm['time_constant_max_s'])}"
    lines = [f"motor lag ({ms(lm['time_constant_s'])}, allocation, thrusts held over the period): sampled loop {verdict} "
             f"(growth rate {_g(lm['growth_rate_1_s'])} 1/s); {bound}"]
    run = d.get("run")
    if run and run.get("actuation") == "rotors":
        if run["status"] != "ok":
            lines.append(f"  the simulated run on the rotors diverged: {run.get('divergence')}")
        elif lm["rho"] >= 1.0:
            lines.append(f"  the simulated run on the rotors stayed bounded over its {run['final_time_s']:g} s: the "
                         f"instability grows by e in {_g(1.0 / lm['growth_rate_1_s'])} s")
    return lines


def _why_bound_fails(c: dict) -> str | None:
    """Why the eq. (20) bound holds on (almost) none of the run, from the ratios along it; None when it holds somewhere."""
    if c["fraction_holds"] > 0.01 or c.get("max_ratio_x_over_U") is None:
        return None
    start = " and starts at its reference" if (c.get("initial_norm_x") or 0.0) < 1e-9 else ""
    return (f"it needs ||x|| >= {_g(c['required_ratio_x_over_U'])} ||U|| but the run never exceeds "
            f"{_g(c['max_ratio_x_over_U'])} ||U||: the loop is fast (its error follows U quasi-statically, "
            f"||A^-1|| = {_g(c['quasi_static_ratio'])}){start}, so this sufficient condition never applies; "
            f"the loop itself is Hurwitz")


def _markdown(d: dict) -> str:
    w = d["whole_loop"]
    L = []
    L.append(f"# Stability report: {d['model']}\n")
    L.append("Paper eqs. (16)-(22); bound in its correct form `||x|| >= 2 lambda_max(P) ||U|| / lambda_min(Q)` "
             "(eq. 21 is `Q = I`). `U = dx/dt - A x` along the simulated run.\n")
    L.append("## Whole closed loop (CasADi Jacobian at the target equilibrium)\n")
    L.append(f"- actuation: {d.get('actuation', 'ideal')}")
    L.append(f"- states: {w['n_states']} (chi, dchi, gamma_r, int_xy, int_z, int_yaw"
             f"{', the lagged rotor thrusts' if d.get('lag_margin') else ''})")
    if w.get("equilibrium_family_dim"):
        L.append(f"- the task leaves a {w['equilibrium_family_dim']}-dimensional family of equilibria (the CLIK's null "
                 f"space): its eigenvalues 0 (sampled: 1) are left out of the verdicts")
    L.append(f"- max Re(lambda) = {w['max_real_part']:.6g} 1/s -> "
             f"**{'locally asymptotically stable' if w['locally_asymptotically_stable'] else 'NOT stable'}**")
    if w["dominant_time_constant_s"]:
        dm = w.get("dominant_mode") or {}
        why = (f"; its largest state is {dm['state']}" if dm.get("state") else "") + (
            f", at -ki of that loop ({dm['set_by']}): the integral gain alone sets it" if dm.get("set_by") else "")
        L.append(f"- dominant time constant: {w['dominant_time_constant_s']:.4g} s (eigenvalue "
                 f"{_c(w['dominant_eigenvalue'])}{why})")
    s = w["sampled"]
    L.append(f"- sampled map (period {s['period_s']:g} s, {s['integrator']} x {s['control_every']}, ZOH): spectral radius {s['spectral_radius']:.12f} -> "
             f"{'stable' if s['stable'] else 'NOT stable'}")
    vis = w.get("ee_visible_dominant")
    if vis:
        L.append(f"- slowest mode visible in the EE position error: {_c(vis['eigenvalue'])}, "
                 f"time constant {vis['time_constant_s']:.4g} s")
    env = d.get("envelope_fit")
    if env and env.get("rate"):
        L.append(f"- fitted decay of the simulated EE error envelope ({env['t_start']:.1f}-{env['t_end']:.1f} s, "
                 f"r^2 {env['r2']:.3f}): rate {env['rate']:.4g} 1/s, time constant {env['time_constant_s']:.4g} s")
    cmp = d.get("time_constant_comparison")
    if cmp:
        L.append(f"- fitted / linearised time constant: {cmp['ratio_fitted_over_linearised']:.3f}")
    L.append("\n| eigenvalue | time constant (s) | damping | EE contribution (m) | largest state |\n|---|---|---|---|---|")
    for m in w["modes"]:
        tc = "-" if m["time_constant_s"] is None else f"{m['time_constant_s']:.4g}"
        dmp = "-" if m["damping"] is None else f"{m['damping']:.4g}"
        L.append(f"| {_c(m['eigenvalue'])} | {tc} | {dmp} | {m['ee_contribution_m']:.3g} | {m.get('state', '-')} |")
    cp = d.get("composite_eq22") or {}
    L.append("\n## Eq. (22): V_cl = sum of the loops' x_i^T P_i x_i on the linearised whole loop\n")
    if cp.get("applicable"):
        L.append(f"- dV_cl/dt = z^T M z, max eigenvalue of M = {cp['max_eigenvalue_dVdt_matrix']:.4g} -> "
                 f"**{'negative definite: eq. (22) holds locally' if cp['negative_definite'] else 'not negative definite: the loop-by-loop Lyapunov functions do not add up to one for the coupled loop'}**")
        L.append(f"- norm of the inter-loop coupling (off-diagonal blocks of A in loop coordinates): {cp['coupling_norm']:.4g}; "
                 f"condition number of the change of coordinates {cp['coordinates_condition_number']:.3g}")
    else:
        L.append(f"- not applicable: {cp.get('why')}")
    sb = d.get("step_bounds")
    if sb:
        L.append("\n## Stable integration step (sampled map linearised at the target)\n")
        L.append(f"Largest `dt` with spectral radius < 1 (control_every = {sb['control_every']}; every shorter step is stable):\n")
        L.append("| integrator | dt bound | rho just below | rho just above |\n|---|---|---|---|")
        rows = [(k, v) for k, v in sb["by_integrator"].items()]
        rows.append((f"sampled-data loop (plant integrated exactly: rk4 x {sb['sampled_data']['substeps']} per period)",
                     sb["sampled_data"]))
        for name, b in rows:
            L.append(f"| {name} | {_ms(b['dt_max_s'])} | {format_rho(b['rho_below'])} | {format_rho(b['rho_above'])} |")
        L.append("\nA step above the sampled-data bound but below an integrator's own bound runs without diverging "
                 "only through that integrator's error: its result is an artefact.")
        for line in step_findings(d)[1:]:  # the warning for the scenario's own step
            L.append(f"\n**{line}**")
    for line in lag_findings(d):
        L.append(f"\n**{line.strip()}**")
    L.append("\n## Loops, eq. (16)\n")
    L.append("| loop | eigenvalues of A | Hurwitz | lambda_max(P) | lambda_min(Q) | Lyapunov residual | "
             "bound holds (fraction of run) | failures |\n|---|---|---|---|---|---|---|---|")
    for lp in d["loops"]:
        ev = ", ".join(_c(z) for z in lp["eigenvalues"])
        c = lp.get("condition") or {}
        frac = "-" if not c else f"{c['fraction_holds']:.3f}"
        fails = "-" if not c else ("none" if c["holds_everywhere"] else
                                   f"{c['n_failure_intervals']} interval(s), {c['first_failure_s']:.3f}-{c['last_failure_s']:.3f} s")
        lmp = "-" if "lambda_max_P" not in lp else f"{lp['lambda_max_P']:.4g}"
        lmq = "-" if "lambda_min_Q" not in lp else f"{lp['lambda_min_Q']:.4g}"
        resid = "-" if "residual" not in lp else f"{lp['residual']:.2g} ({lp['relative_residual']:.1g} rel.)"
        L.append(f"| {lp['name']} | {ev} | {'yes' if lp['hurwitz'] else '**no**'} | {lmp} | {lmq} | {resid} | {frac} | {fails} |")
    L.append("")
    for lp in d["loops"]:
        L.append(f"### {lp['name']}\n\nstate `{lp['states']}`; {lp['equation']}\n")
        c = lp.get("condition")
        if c:
            L.append(f"- max ||U|| = {c['max_norm_U']:.4g}, max ||x|| = {c['max_norm_x']:.4g}, "
                     f"max bound 2 lambda_max(P)||U||/lambda_min(Q) = {c['max_ultimate_bound']:.4g}")
            if c.get("max_ratio_x_over_U") is not None:
                L.append(f"- ||x|| / ||U|| along the run: at most {_g(c['max_ratio_x_over_U'])} (median "
                         f"{_g(c['median_ratio_x_over_U'])}); the bound needs >= {_g(c['required_ratio_x_over_U'])}; "
                         f"quasi-static response ||A^-1|| = {_g(c['quasi_static_ratio'])}")
                why = _why_bound_fails(c)
                if why:
                    L.append(f"- the bound never holds: {why}")
            if c["failure_intervals_s"]:
                iv = ", ".join(f"[{a:.3f}, {b:.3f}]" for a, b in c["failure_intervals_s"][:8])
                L.append(f"- fails (V can grow) on: {iv}{' ...' if c['n_failure_intervals'] > 8 else ''}")
        elif not lp["hurwitz"]:
            L.append("- **A is not Hurwitz: no P > 0 solves the Lyapunov equation; the loop is unstable.**")
        L.append("")
    run = d.get("run")
    if run:
        L.append("## Run\n")
        L.append(f"status {run['status']}, duration {run['duration_s']} s, EE error under 1 cm after "
                 f"{run['time_below_1cm_s']} s, under 1 mm after {run['time_below_1mm_s']} s, "
                 f"peak tilt {math.degrees(run['peak_tilt_rad']):.3f} deg")
    return "\n".join(L) + "\n"


def _plot(r: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = r["whole"]
    fig, ax = plt.subplots(1, 3, figsize=(16, 5))
    ev = np.array([complex(a, b) for a, b in w["eigenvalues"]])
    for a in ax[:2]:
        a.scatter(ev.real, ev.imag, s=60, facecolors="none", edgecolors="k", label="whole loop")
        marks = "os^vD<>ph*"
        for i, L in enumerate(r["loops"]):
            a.scatter(L.eigenvalues.real, L.eigenvalues.imag, s=18, marker=marks[i % len(marks)], label=L.name)
        a.axvline(0.0, color="r", lw=0.8)
        a.grid(True, alpha=0.3)
        a.set_xlabel("Re (1/s)")
        a.set_ylabel("Im (rad/s)")
    ax[0].set_xscale("symlog", linthresh=0.01)
    ax[0].set_title("continuous poles (symlog Re)")
    ax[0].legend(fontsize=7)
    ax[1].set_xlim(-1.5, 0.1)
    ax[1].set_ylim(-1.5, 1.5)
    ax[1].set_title("slow poles")
    zd = np.array([complex(a, b) for a, b in w["sampled"]["eigenvalues"]])
    th = np.linspace(0, 2 * np.pi, 400)
    ax[2].plot(np.cos(th), np.sin(th), "r", lw=0.8)
    ax[2].scatter(zd.real, zd.imag, s=20, c="k")
    ax[2].set_aspect("equal")
    ax[2].grid(True, alpha=0.3)
    ax[2].set_title(f"sampled map (T = {w['sampled']['period_s']:g} s), rho = {w['sampled']['spectral_radius']:.9f}")
    fig.tight_layout()
    files.write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def write_report(r: dict, out: Path, *, plot: bool = True) -> dict:
    """Write ``stability.json``, ``stability.md`` and (``plot``) ``poles.png`` of an analysis into ``out``.

    Parameters
    ----------
    r : dict
        An :func:`amv_codegen.analysis.stability.analyse` result.
    out : Path
        The run directory; created with its parents if needed.
    plot : bool, optional
        Write ``poles.png``.

    Returns
    -------
    dict
        The content of ``stability.json`` (:func:`report_dict`).
    """
    out.mkdir(parents=True, exist_ok=True)
    d = report_dict(r)
    files.write_text(out / "stability.json", json.dumps(d, indent=1, allow_nan=False))
    files.write_text(out / "stability.md", _markdown(d))
    if plot:
        _plot(r, out / "poles.png")
    return d


@interruptible(PROG)
def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name; ``sys.argv[1:]`` by default.

    Returns
    -------
    int
        :data:`~amv_codegen.cli.common.EXIT_OK` (whatever the verdict),
        :data:`~amv_codegen.cli.common.EXIT_FAILURE` (the analysis failed) or
        :data:`~amv_codegen.cli.common.EXIT_BAD_INPUT`.
    """
    parser = build_parser()
    args, status = parse_command_line(parser, argv)
    if args is None:
        return status
    from amv_codegen.analysis.stability import analyse
    from amv_codegen.runtime.model import load_model
    from amv_codegen.spec.config import ConfigError, config_from_spec, load_config, load_gains

    try:
        if args.stride < 1:
            raise BadInput(f"--stride must be >= 1, got {args.stride}")
        if not (math.isfinite(args.q_scale) and args.q_scale > 0):
            raise BadInput(f"--q-scale must be > 0, got {args.q_scale}")
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
            raise BadInput(f"--duration must be > 0, got {args.duration}")
        if args.yaw_kp is not None and not math.isfinite(args.yaw_kp):
            raise BadInput("--yaw-kp must be finite")
        if args.out is not None and Path(args.out).exists() and not Path(args.out).is_dir():
            raise BadInput(f"--out {args.out!r}: exists and is not a directory")
        try:
            model = load_model(args.model)
        except (FileNotFoundError, NotADirectoryError, ValueError, KeyError, OSError) as exc:
            raise BadInput(f"--model {args.model}: {exc}") from None
        if args.actuation == "rotors" and model.rotors is None:
            raise BadInput(f"--actuation rotors: model {model.name!r} has no [[rotor]] tables (use ideal)")
        try:
            cfg = config_from_spec(model.spec)
            if args.scenario:
                cfg = load_config(args.scenario, base=cfg)
            gains = load_gains(args.gains, base=cfg.gains) if args.gains else cfg.gains
            scn = cfg.scenario
            if args.duration is not None:
                scn = dataclasses.replace(scn, duration=args.duration)
            if args.yaw_kp is not None:
                gains = dataclasses.replace(gains, yaw=dataclasses.replace(gains.yaw, kp=args.yaw_kp))
        except (ConfigError, FileNotFoundError, OSError) as exc:
            raise BadInput(str(exc)) from None
    except BadInput as exc:
        print_error(exc)
        return EXIT_BAD_INPUT
    t0 = time.perf_counter()
    try:
        r = analyse(model, gains, scenario=scn, Q=args.q_scale, stride=args.stride, options=cfg.options,
                    actuation=args.actuation)
    except ConfigError as exc:  # the scenario the analysis simulates (its size, its target)
        print_error(exc)
        return EXIT_BAD_INPUT
    except (RuntimeError, np.linalg.LinAlgError) as exc:
        print_error(f"analysis failed: {exc}")
        return EXIT_FAILURE
    out = Path(args.out) if args.out else None
    try:
        if out is None:  # made only now: a failed analysis leaves no directory behind
            out = new_run_dir("stability")
        d = write_report(r, out, plot=not args.no_plot)
    except OSError as exc:
        print_error(f"--out {str(out or RUNS_ROOT)!r}: cannot write the run directory: {exc.strerror or exc}")
        return EXIT_BAD_INPUT
    lines = findings(d)
    for line in lines:  # a warning (the scenario's step above its bound) is shown even with --quiet
        if line.startswith("warning: "):
            print(line, file=sys.stderr)
    if not args.quiet:
        for line in lines:
            if not line.startswith("warning: "):
                print(line)
        print(f"wrote {out} (stability.md has the details; {time.perf_counter() - t0:.1f} s)")
    return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
