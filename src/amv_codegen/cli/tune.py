"""``amv-tune`` (``python -m amv_codegen.cli.tune``): tune the gains of the paper's controller.

The search, its cost and constraints are :mod:`amv_codegen.analysis.tune`;
this module parses and checks the options, provides the ``--parametric-inertia``
model of the robust checks (deriving one if needed: only the command line
runs derive), writes the run directory (``tune.json``, ``tune.md``,
``tuned_gains.toml``, ``stability_tuned/``) and prints a summary.

Exit status: :mod:`amv_codegen.cli.common` (0 tuned, 1 no feasible gain set,
2 bad input).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Sequence

from amv_codegen.analysis import tune as tuning
from amv_codegen.analysis.tune import CHEAP_FACTOR, Tuner, tuning_limits
from amv_codegen.cli.common import EXIT_BAD_INPUT, EXIT_FAILURE, EXIT_OK, BadInput, Parser, interruptible, parse_command_line, print_error
from amv_codegen.cli.stability import format_rho
from amv_codegen.sim.reports import json_safe
from amv_codegen.sim.rundir import RUNS_ROOT, new_run_dir
from amv_codegen.spec.config import ConfigError, gains_to_toml
from amv_codegen.spec import files

__all__ = ["PROG", "build_parser", "main"]

PROG = "python -m amv_codegen.cli.tune"
#: Sub-directory of the run directory that holds the derived ``--parametric-inertia`` model.
PARAMETRIC_DIR = "parametric_model"

_DESCRIPTION = f"""\
Tune the gains of the paper's hierarchical controller (same structure, no new terms).

Minimises J = normalised ISE of the EE position error + w_s * a log-scale
settling term + w_u * control effort (definitions: amv_codegen.analysis.tune)
on the scenario shortened to --horizon seconds, with the compiled closed loop,
subject to: the whole closed loop (CasADi linearisation at the target
equilibrium) Hurwitz with --margin, also sampled, on the nominal model and at
the corners of +-ROBUST arm mass and base inertia; actuator limits; no
divergence; a steady EE error at most 1.1 x the published gains'.  Then
validates the best gain set on the full scenario, on a 3 x 3 grid of arm
mass x base inertia and at four other targets (the tuning target's step turned
by 90, 180, 270 deg and twice as long: the limits are enforced at the tuning
target only, so an excess there is a warning), runs the stability report on it,
and writes into the run
directory (--out, default runs/tune-<YYYYmmdd-HHMMSS>/): tune.json, tune.md,
tuned_gains.toml and stability_tuned/ (the report of amv-stability for the
tuned gains).

The robust checks need a model derived with --parametric-inertia: pass it as
--model, or give --parametric-model DIR, or let the tool derive one into
<run directory>/{PARAMETRIC_DIR}/ (needs the derive package); without it they
are skipped and the report says so.  The published gains are never changed.
Nothing is written outside the run directory (the compiled-model cache is
$AMV_CODEGEN_CACHE or ~/.cache/amv_codegen).  A weak result (nothing better than
the published gains, a cost less than 10 % below theirs, or slower settling on the
full scenario) is a warning on stderr.
Exit status: 0 tuned, 1 no feasible gain set within the budget, 2 bad input.
"""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``amv-tune`` (its ``error`` raises :class:`~amv_codegen.cli.common.BadInput`)."""
    p = Parser(prog=PROG, description=_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", metavar="DIR", help="generated model directory (default: the bundled benchmark)")
    p.add_argument("--parametric-model", metavar="DIR",
                   help="the same model derived with --parametric-inertia (for the robust checks)")
    p.add_argument("--no-derive", action="store_true", help="do not derive a parametric model automatically")
    p.add_argument("--budget", type=int, default=400,
                   help="at most this many candidates are simulated (default 400; the published gains are the first); "
                   "with the robust checks each one runs the nominal model and two corners. Candidates the linear "
                   "stability check rejects are not simulated and not counted here; they are bounded apart, by "
                   f"{CHEAP_FACTOR} x BUDGET. The output gives both counts")
    p.add_argument("--horizon", type=float, default=20.0, help="simulated seconds per search evaluation (default 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of the search (default 0; the same seed gives the same search)")
    p.add_argument("--popsize", type=int, default=10, help="candidates per generation (default 10)")
    p.add_argument("--margin", type=float, default=0.05, help="required stability margin, 1/s (default 0.05)")
    p.add_argument("--settle-weight", type=float, default=0.1, help="w_s of the cost (default 0.1)")
    p.add_argument("--robust", type=float, default=0.2, help="+- relative arm mass / base inertia variation (default 0.2)")
    p.add_argument("--effort-weight", type=float, default=0.1, help="w_u of the cost (default 0.1)")
    p.add_argument("--tilt-max-deg", type=float, default=tuning.DEFAULT_TILT_DEG,
                   help=f"peak tilt limit, deg (default {tuning.DEFAULT_TILT_DEG:g})")
    p.add_argument("--thrust-range", type=float, nargs=2, metavar=("MIN", "MAX"),
                   default=tuning.DEFAULT_THRUST_FACTORS,
                   help=f"thrust range as multiples of m g (default {tuning.DEFAULT_THRUST_FACTORS[0]:g} "
                   f"{tuning.DEFAULT_THRUST_FACTORS[1]:g})")
    p.add_argument("--tau-xy", type=float, default=tuning.DEFAULT_TAU_XY, help="|tau_x|, |tau_y| limit, N m")
    p.add_argument("--tau-z", type=float, default=tuning.DEFAULT_TAU_Z, help="|tau_z| limit, N m")
    p.add_argument("--tau-joint", type=float, default=tuning.DEFAULT_TAU_JOINT, help="|joint torque| limit, N m")
    p.add_argument("--actuation", choices=("ideal", "rotors"), default="ideal",
                   help="the plant of the stability checks and the runs: the ideal wrench (default) or the model's "
                        "[[rotor]] tables (allocation, first-order motor lag, thrusts held over the period)")
    p.add_argument("--lag-robust", type=float, default=0.3,
                   help="with --actuation rotors: +- relative motor time constant of the stability checks (default 0.3)")
    p.add_argument("--out", metavar="DIR", help="run directory (default runs/tune-<YYYYmmdd-HHMMSS>)")
    p.add_argument("--no-stability-report", action="store_true", help="skip stability_tuned/")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors and warnings")
    return p


def _warn(message: str) -> None:
    """A warning line on stderr: the run goes on (without what the warning names)."""
    print(f"warning: {message}", file=sys.stderr)


def _import_roots(*packages: str) -> list[str]:
    """The ``sys.path`` entries this process imports ``packages`` from (for a child process to import the same)."""
    roots = []
    for name in packages:
        spec = importlib.util.find_spec(name)
        for loc in (spec.submodule_search_locations or []) if spec is not None else []:
            root = str(Path(loc).resolve().parent)
            if root not in roots:
                roots.append(root)
    return roots


def _derive_parametric(model, cache: Path):
    """The ``--parametric-inertia`` variant of ``model``, derived into ``cache/<name>/`` once.

    Parameters
    ----------
    model : Model
        A generated model; its ``model.toml`` is derived again.
    cache : Path
        Output root of derive (``<run directory>/parametric_model``); a
        model already there is loaded, not derived again.

    Returns
    -------
    Model or None
        None (after a warning on stderr) when derive is not installed, the
        model directory has no ``model.toml`` or the derivation fails.
    """
    from amv_codegen.runtime.model import GeneratedModelError, load_model

    target = cache / model.name
    if (target / "MANIFEST.json").exists():
        try:
            return load_model(target)
        except GeneratedModelError:  # derived for another contract, or edited: derive it again
            pass
    if not _run_derive(model, cache):
        return None
    try:
        return load_model(target)
    except (FileNotFoundError, ValueError, KeyError, OSError) as exc:
        _warn(f"cannot load the parametric model in {target} ({exc}); robust checks skipped")
        return None


def _run_derive(model, cache: Path) -> bool:
    """``python -m derive <model.toml> --out cache --parametric-inertia``; False after a warning if it cannot."""
    if importlib.util.find_spec("derive") is None:
        _warn("the derive package is not importable, so no --parametric-inertia model can be derived; "
              "robust checks skipped (give --parametric-model DIR)")
        return False
    if importlib.util.find_spec("sympy") is None:
        _warn("deriving the --parametric-inertia model needs the 'derive' extra (pip install 'amv-codegen[derive]'); "
              "robust checks skipped (give --parametric-model DIR)")
        return False
    src = Path(model.directory) / "model.toml"
    if not src.exists():
        _warn(f"{model.directory} has no model.toml to derive a --parametric-inertia model from; robust checks skipped")
        return False
    # derive runs as a separate process (it needs SymPy and fixes PYTHONHASHSEED itself); it is told
    # where this process found derive and amv_codegen instead of relying on the working directory
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(_import_roots("derive", "amv_codegen") + [p for p in [env.get("PYTHONPATH")] if p])
    with tempfile.TemporaryDirectory() as td:
        # a copy named after the model, so that the derived files name the same source file
        f = Path(td) / f"{model.name}.toml"
        shutil.copy(src, f)
        try:
            subprocess.run([sys.executable, "-m", "derive", str(f), "--out", str(cache), "--parametric-inertia", "--quiet"],
                           env=env, capture_output=True, text=True, check=True)
        except subprocess.CalledProcessError as exc:
            tail = (exc.stderr or exc.stdout or "").strip().splitlines()[-1:] or [f"exit status {exc.returncode}"]
            _warn(f"could not derive a --parametric-inertia model ({tail[0]}); robust checks skipped")
            return False
        except OSError as exc:
            _warn(f"could not run derive ({exc}); robust checks skipped")
            return False
    if not (cache / model.name / "MANIFEST.json").exists():
        _warn(f"derive wrote no {cache / model.name / 'MANIFEST.json'}; robust checks skipped")
        return False
    return True


def _markdown(d: dict) -> str:
    """``tune.md``: the report of a ``tune.json`` dict."""
    P, T = d["published"], d["tuned"]

    def f(x, fmt="{:.4g}"):
        if x is None:
            return "never (within the run)"
        if isinstance(x, list):
            return ", ".join(fmt.format(v) for v in x)
        return fmt.format(x)

    rows = [("time to stay under 1 cm (s)", "time_below_1cm_s"), ("time to stay under 1 mm (s)", "time_below_1mm_s"),
            ("final EE error (m)", "final_ee_err_m"), ("peak tilt (deg)", "peak_tilt_deg"),
            ("thrust min (N)", "thrust_min_N"), ("thrust max (N)", "thrust_max_N"),
            ("peak abs tau_x (N m)", "peak_abs_tau_x_Nm"), ("peak abs tau_y (N m)", "peak_abs_tau_y_Nm"),
            ("peak abs tau_z (N m)", "peak_abs_tau_z_Nm"), ("peak abs joint torques (N m)", "peak_abs_joint_torque_Nm")]
    L = [f"# Gain tuning: {d['model']}\n", d["cost_definition"] + "\n"]
    S = d["search"]
    L.append(f"search: {S['simulated_candidates']} simulated candidates (budget {S['budget_simulated_candidates']}) "
             f"+ {S['rejected_by_stability_check']} rejected by the stability check without a simulation, "
             f"horizon {S['horizon_s']:g} s, {S['wall_time_s']:.1f} s wall; margin {d['constraints']['margin_per_s']:g} 1/s; "
             f"limits {_limits_text(d['constraints']['actuator_limits'])}\n")
    if d.get("weak_result"):
        L.append(f"**{d['weak_result']}**\n")
    L.append("| | published | tuned |\n|---|---|---|")
    for label, k in rows:
        L.append(f"| {label} | {f(P['figures'].get(k))} | {f(T['figures'].get(k))} |")
    L.append(f"| max Re(lambda), whole loop (1/s) | {P['stability']['max_real_part']:.4g} | {T['stability']['max_real_part']:.4g} |")
    L.append(f"| sampled spectral radius | {format_rho(P['stability']['spectral_radius'])} | {format_rho(T['stability']['spectral_radius'])} |")
    L.append(f"| min damping ratio | {P['stability']['min_damping']:.4g} | {T['stability']['min_damping']:.4g} |")
    pc = (f"{f(P.get('search_cost'))} (infeasible: {P.get('search_reason')})" if P.get("cost") is None
          else f(P.get("cost")))
    L.append(f"| search cost J (horizon) | {pc} | {f(T.get('cost'))} |")
    sp = d.get("speedup_1cm")
    L.append(f"\n1 cm settling speed-up: **{f(sp)}x**\n")
    L.append("## Tuned gains\n\n```toml\n" + d["tuned_gains_toml"] + "```\n")
    L.append("## Other targets (full scenario, nominal model)\n")
    L.append("The search enforces the limits at the tuning target only; these targets turn its step from the "
             "initial EE position about the vertical or lengthen it.\n")
    L.append("| target | EE position (m) | peak tilt published (deg) | peak tilt tuned (deg) | 1 cm published | "
             "1 cm tuned | limits exceeded (tuned) |\n|---|---|---|---|---|---|---|")
    for c, p in zip(T.get("check_targets") or [], P.get("check_targets") or []):
        pos = ", ".join(f"{v:.3f}" for v in c["ee_position_desired"])
        L.append(f"| {c['label']} | {pos} | {f(p['figures'].get('peak_tilt_deg'), '{:.1f}')} | "
                 f"{f(c['figures'].get('peak_tilt_deg'), '{:.1f}')} | {f(p['figures'].get('time_below_1cm_s'), '{:.1f}')} | "
                 f"{f(c['figures'].get('time_below_1cm_s'), '{:.1f}')} | {'; '.join(c['limits_exceeded']) or 'none'} |")
    reach = d.get("tilt_limit_step_factor") or {}
    if reach.get("tuned"):
        L.append(f"\nThe peak tilt grows about linearly with the step: the tilt limit is reached for a step about "
                 f"{reach['tuned']:.1f}x as long as the tuning step with the tuned gains"
                 + (f", {reach['published']:.1f}x with the published ones." if reach.get("published") else "."))
    L.append("")
    rb = d.get("robust")
    if rb:
        L.append(f"## Robustness: arm mass x base inertia, +-{rb['variation']:.0%} (3 x 3 grid)\n")
        L.append("controller gravity feed-forward mass kept nominal; the model-based parts of the law "
                 "(kdd loop solve, CLIK Jacobians) see the varied model\n")
        L.append("| arm mass | base inertia | max Re (1/s) | rho | 1 cm (s) | peak tilt (deg) |\n|---|---|---|---|---|---|")
        for c in rb["grid"]:
            L.append(f"| x{c['arm_mass_scale']:g} | x{c['base_inertia_scale']:g} | {c['stability']['max_real_part']:.4g} | "
                     f"{format_rho(c['stability']['spectral_radius'])} | {f(c['figures'].get('time_below_1cm_s'))} | "
                     f"{f(c['figures'].get('peak_tilt_deg'))} |")
        w = rb["worst"]
        L.append(f"\nworst case: arm mass x{w['arm_mass_scale']:g}, base inertia x{w['base_inertia_scale']:g}: "
                 f"1 cm after {_s(w['figures'].get('time_below_1cm_s'))}, max Re {w['stability']['max_real_part']:.4g}; "
                 f"all stable: {rb['all_stable']}\n")
    else:
        L.append("## Robustness\n\nnot checked (no --parametric-inertia model)\n")
    st = d.get("stability_report")
    if st:
        L.append(f"## Stability report of the tuned gains\n\nwhole loop locally asymptotically stable: "
                 f"{st['locally_asymptotically_stable']}, all loops Hurwitz: {st['all_loops_hurwitz']}, "
                 f"dominant time constant {f(st['dominant_time_constant_s'])} s (stability_tuned/)\n")
    return "\n".join(L) + "\n"



def _check_args(args) -> str | None:
    """The error message of the first bad option value, or None."""
    if args.budget < 1:
        return f"--budget must be >= 1, got {args.budget}"
    if args.popsize < 2:
        return f"--popsize must be >= 2, got {args.popsize}"
    if not 0 <= args.seed < 2**32:
        return f"--seed must be in [0, 2^32), got {args.seed}"
    if not 0.0 < args.tilt_max_deg < 90.0:
        return f"--tilt-max-deg must be in (0, 90) deg, got {args.tilt_max_deg}"
    if not (math.isfinite(args.settle_weight) and args.settle_weight >= 0):
        return f"--settle-weight must be >= 0, got {args.settle_weight}"
    for name in ("horizon", "margin", "tilt_max_deg", "tau_xy", "tau_z", "tau_joint"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            return f"--{name.replace('_', '-')} must be > 0, got {v}"
    if not (math.isfinite(args.effort_weight) and args.effort_weight >= 0):
        return f"--effort-weight must be >= 0, got {args.effort_weight}"
    if not (0 <= args.robust < 1):
        return f"--robust must be in [0, 1), got {args.robust}"
    if not (0 <= args.lag_robust < 1):
        return f"--lag-robust must be in [0, 1), got {args.lag_robust}"
    lo, hi = args.thrust_range
    if not (0 <= lo < 1 < hi and math.isfinite(hi)):
        return f"--thrust-range must satisfy 0 <= MIN < 1 < MAX, got {lo} {hi}"
    if args.out is not None and Path(args.out).exists() and not Path(args.out).is_dir():
        return f"--out {args.out!r}: exists and is not a directory"
    return None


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
        :data:`~amv_codegen.cli.common.EXIT_OK`, :data:`~amv_codegen.cli.common.EXIT_FAILURE`
        (no feasible gain set) or :data:`~amv_codegen.cli.common.EXIT_BAD_INPUT`.
    """
    from amv_codegen.runtime.model import load_model

    parser = build_parser()
    args, status = parse_command_line(parser, argv)
    if args is None:
        return status
    problem = _check_args(args)
    if problem:
        print_error(problem)
        return EXIT_BAD_INPUT
    try:
        model = load_model(args.model)
    except (FileNotFoundError, NotADirectoryError, ValueError, KeyError, OSError) as exc:
        print_error(f"--model {args.model}: {exc}")
        return EXIT_BAD_INPUT
    if args.actuation == "rotors" and model.rotors is None:
        print_error(f"--actuation rotors: model {model.name!r} has no [[rotor]] tables (use ideal)")
        return EXIT_BAD_INPUT
    pmodel = model if model.inertial is not None else None
    if pmodel is None and args.parametric_model:
        try:
            pmodel = load_model(args.parametric_model)
        except (FileNotFoundError, NotADirectoryError, ValueError, KeyError, OSError) as exc:
            print_error(f"--parametric-model {args.parametric_model}: {exc}")
            return EXIT_BAD_INPUT
        if pmodel.inertial is None or pmodel.nq != model.nq:
            print_error(f"--parametric-model {args.parametric_model}: not a --parametric-inertia derive of the same model")
            return EXIT_BAD_INPUT

    out = Path(args.out) if args.out else None

    def run_dir() -> Path:
        # the default directory is made only when something is written into it
        nonlocal out
        if out is None:
            out = new_run_dir("tune")
        out.mkdir(parents=True, exist_ok=True)
        return out

    if pmodel is None and args.robust > 0 and not args.no_derive:
        try:
            cache = run_dir() / PARAMETRIC_DIR
        except OSError as exc:
            return _cannot_write(out, exc)
        pmodel = _derive_parametric(model, cache)
    return _tune(args, model, pmodel, run_dir)


def _cannot_write(out: Path | None, exc: OSError) -> int:
    """Report that the run directory (``out``, None: not made yet) cannot be written; the exit status."""
    print_error(f"--out {str(out or RUNS_ROOT)!r}: cannot write the run directory: {exc.strerror or exc}")
    return EXIT_BAD_INPUT


#: the option behind each field of the tuning limits
_LIMIT_OPTIONS = {"limits.tilt": "--tilt-max-deg", "limits.thrust": "--thrust-range",
                  "limits.body_moment": "--tau-xy/--tau-z", "limits.joint_torque": "--tau-joint"}


def _tilt_limit_factor(checks: list, tilt_max_deg: float) -> float | None:
    """The step length (x the tuning step) at which the peak tilt reaches the limit, extrapolated linearly
    from the longest check target (the PID's tilt demand is linear in the error until the limits act)."""
    scale = {label: sc for label, _, sc in tuning.CHECK_TARGETS}
    c = max(checks, key=lambda c: scale.get(c["label"], 0.0))
    tilt = c["figures"].get("peak_tilt_deg")
    if not tilt or scale.get(c["label"], 0.0) <= 1.0:
        return None
    return scale[c["label"]] * tilt_max_deg / tilt


def _limits_text(lim: dict) -> str:
    """``peak tilt 15 deg, thrust 10.3-31.0 N, ...`` of the ``Limits`` as a dict (SI units)."""
    parts = [f"peak tilt {math.degrees(lim['tilt']):.3g} deg", f"thrust {lim['thrust'][0]:.1f}-{lim['thrust'][1]:.1f} N"]
    bm = lim.get("body_moment")
    if bm:
        parts.append(f"|tau_x|, |tau_y| <= {bm[0]:g} N m, |tau_z| <= {bm[2]:g} N m")
    if lim.get("joint_torque") is not None:
        jt = lim["joint_torque"]
        parts.append(f"|tau_i| <= {', '.join(f'{v:g}' for v in jt) if isinstance(jt, list) else f'{jt:g}'} N m")
    return ", ".join(parts)


def _infeasible_reasons(history) -> str:
    """``"7 steady EE error too large, 3 actuator limits exceeded"``: why the simulated candidates were infeasible."""
    import collections

    kinds = collections.Counter()
    for e in history:
        if e.figures and not e.feasible:
            for part in e.reason.split("; "):
                kinds["steady EE error too large" if part.startswith("steady") else part.split(" (")[0]] += 1
    return ", ".join(f"{k} {what}" for what, k in kinds.most_common())


def _s(t) -> str:
    """A settling time, rounded to 0.1 s ("never" when the run does not settle)."""
    return "never (within the run)" if t is None else f"{t:.1f} s"


def _expected_seconds(tuner, budget: int, t_run: float, t_stab: float) -> float:
    """The search's and validation's wall time estimated from one measured candidate (s).

    An upper estimate: ``budget`` simulated candidates, each a run of every cost
    case (``t_run``) and a stability check (``t_stab``); the stability rejects, at
    most ``CHEAP_FACTOR`` per budgeted candidate, a check each; and the validation
    of two gain sets (the full scenario, the robust grid and the check targets,
    scaled from the search horizon to the scenario's duration).
    """
    per_case = t_run / max(len(tuner.cost_cases), 1) * tuner.scenario.duration / tuner.search_scenario.duration
    validation_runs = 1 + (9 if tuner.robust else 0) + len(tuning.CHECK_TARGETS)
    return budget * (t_run + (1 + CHEAP_FACTOR) * t_stab) + 2 * validation_runs * per_case


def _tune(args, model, pmodel, run_dir) -> int:
    """Search, validate, write the run directory (``run_dir()`` creates it) and print the summary."""
    from amv_codegen.analysis.stability import analyse
    from amv_codegen.cli.stability import write_report

    use = pmodel if pmodel is not None else model
    try:
        limits = tuning_limits(use.total_mass, use.gravity_accel, tilt_deg=args.tilt_max_deg,
                               thrust_factors=tuple(args.thrust_range), tau_xy=args.tau_xy, tau_z=args.tau_z,
                               tau_joint=args.tau_joint)
    except ConfigError as exc:  # the limits' own validation, reported under the options that set them
        option = _LIMIT_OPTIONS.get(exc.field, exc.field)
        print_error(f"{option}: {exc.problem} (got {exc.value!r} in SI units)")
        return EXIT_BAD_INPUT
    tuner = Tuner(use, horizon=args.horizon, margin=args.margin, limits=limits, effort_weight=args.effort_weight,
                  settle_weight=args.settle_weight,
                  robust=args.robust if pmodel is not None else None, actuation=args.actuation,
                  lag_robust=args.lag_robust)
    say = (lambda *a, **k: None) if args.quiet else (lambda *a, **k: print(*a, **k, flush=True))
    horizon = tuner.search_scenario.duration
    runs = "the nominal model and 2 robust corners" if len(tuner.cost_cases) > 1 else "the nominal model"
    say(f"search: at most {args.budget} simulated candidates (--budget), each {horizon:g} s on {runs}; "
        f"candidates the stability check rejects are not simulated (at most {CHEAP_FACTOR * args.budget})")
    width = len(str(args.budget))
    t0 = time.perf_counter()
    # the published gains' cost on the horizon, even when the search rejects them without a run (margin)
    pub_cost = tuner.run_cost(tuner.published)
    t_run = time.perf_counter() - t0
    pub_stable = tuner.stability(tuner.published)["stable_with_margin"]
    t_stab = time.perf_counter() - t0 - t_run
    say(f"published gains: J {pub_cost:.3g}" + ("" if pub_stable else
                                               " (infeasible for the search: they miss the stability margin)"))
    say(f"expected run time: at most about {_expected_seconds(tuner, args.budget, t_run, t_stab):.0f} s "
        f"(measured on the published gains: {t_run:.2f} s a simulated candidate, {t_stab:.2f} s a stability check)")

    def progress(used, best, improved):
        rej = tuner.search_stats["rejected_by_stability"]
        head = f"  [{used:>{width}}/{args.budget}]"
        if improved:
            t1 = best.figures.get("time_below_1cm_s")
            settle = (f"EE under 1 cm after {t1:.1f} s" if t1 is not None else
                      f"EE not under 1 cm within the {horizon:g} s horizon")
            say(f"{head} best J {best.cost:.4g}: {settle} ({rej} rejected by the stability check so far)")
        elif best is None:
            say(f"{head} no feasible candidate yet ({rej} rejected by the stability check so far)")
        else:
            say(f"{head} no improvement on J {best.cost:.4g} ({rej} rejected by the stability check so far)")

    try:
        best = tuner.search(args.budget, seed=args.seed, popsize=args.popsize, progress=progress)
    except RuntimeError as exc:
        why = _infeasible_reasons(tuner.history)
        print_error(f"tuning failed: {exc}{f'; why the simulated ones were infeasible: {why}' if why else ''}; a larger --budget "
                    f"or a smaller --margin may find one")
        return EXIT_FAILURE
    wall = time.perf_counter() - t0
    stats = dict(tuner.search_stats)
    pub_eval = tuner.history[0]
    weak = tuning.weak_result(best.cost, pub_cost, simulated=stats["simulated"], best_is_published=best is pub_eval)
    if weak:
        _warn(weak)
    if stats["stopped_by"] == "rejection limit":
        _warn(f"the search stopped after {stats['rejected_by_stability']} candidates rejected by the stability "
              f"check (the limit for --budget {args.budget}), with {stats['simulated']} simulated")
    n_targets = len(tuning.CHECK_TARGETS)
    say(f"validating the published and the tuned gains: full {tuner.scenario.duration:g} s scenario"
        f"{', 3 x 3 robust grid' if tuner.robust else ''}, {n_targets} other targets")
    pub = tuner.validate(tuner.published)
    pub["cost"] = pub_eval.cost if pub_eval.feasible else None
    pub["search_cost"] = pub_cost
    pub["search_feasible"] = pub_eval.feasible
    pub["search_reason"] = pub_eval.reason
    tuned = tuner.validate(best.gains)
    tuned["cost"] = best.cost
    t_pub, t_tun = pub["figures"].get("time_below_1cm_s"), tuned["figures"].get("time_below_1cm_s")
    d = {
        "model": model.name,
        "cost_definition": "J = int_0^T ||e||^2 dt / (||e(0)||^2 1s) + w_s int_0^T ln(1 + ||e||^2/(1 cm)^2) dt / 1s "
                           "+ w_u int_0^T sum_i ((c_i - c_i,hover)/c_i,max)^2 dt / T "
                           f"(w_s = {args.settle_weight}, w_u = {args.effort_weight}, T = {tuner.search_scenario.duration} s)",
        "constraints": {"margin_per_s": args.margin, "actuator_limits": dataclasses.asdict(limits),
                        "robust_corners_in_search": bool(tuner.robust)},
        "search": {"budget_simulated_candidates": args.budget, "simulated_candidates": stats["simulated"],
                   "rejected_by_stability_check": stats["rejected_by_stability"],
                   "max_rejected_by_stability_check": stats["max_rejected"], "stopped_by": stats["stopped_by"],
                   "evaluations": len(tuner.history), "feasible": int(sum(e.feasible for e in tuner.history)),
                   "generations": stats["generations"],
                   "horizon_s": tuner.search_scenario.duration, "seed": args.seed, "wall_time_s": wall},
        "weak_result": weak,
        "published": {"gains": tuner.published.as_dict(), **pub},
        "tuned": {"gains": best.gains.as_dict(), **tuned},
        "tuned_gains_toml": gains_to_toml(best.gains, comment="tuned by amv-tune (python -m amv_codegen.cli.tune); "
                                          "same structure as the paper's gains"),
        "speedup_1cm": (t_pub / t_tun) if (t_pub and t_tun) else None,
        "robust": None if not tuned["robust_grid"] else {"variation": tuner.robust, "grid": tuned["robust_grid"],
                                                         "worst": tuned["robust_worst"],
                                                         "all_stable": tuned["robust_all_stable"]},
    }
    if t_tun is None or (t_pub is not None and t_tun > t_pub):
        _warn(f"weak result: on the full {tuner.scenario.duration:g} s scenario the tuned gains bring the EE under "
              f"1 cm {'never' if t_tun is None else f'after {t_tun:.1f} s'}, the published ones after {_s(t_pub)}: "
              f"the {horizon:g} s search horizon does not show the settling; a longer --horizon may do better")
        d["weak_result"] = "; ".join(x for x in (d["weak_result"], "the tuned gains settle later than the published "
                                                 "ones on the full scenario") if x)
    d["tilt_limit_step_factor"] = {k: _tilt_limit_factor(v["check_targets"], args.tilt_max_deg)
                                   for k, v in (("published", pub), ("tuned", tuned))}
    over = [(c, p) for c, p in zip(tuned["check_targets"], pub["check_targets"]) if c["limits_exceeded"]]
    for c, p in over:
        x = ", ".join(f"{v:.2f}" for v in c["ee_position_desired"])
        theirs = "; ".join(p["limits_exceeded"]) if p["limits_exceeded"] else "within the limits"
        _warn(f"the tuned gains exceed the limits at the check target '{c['label']}' (EE at {x} m): "
              f"{'; '.join(c['limits_exceeded'])} (published gains there: {theirs}); the search enforces the "
              f"limits at the tuning target only")
    if not args.no_stability_report:
        say("stability report of the tuned gains (stability_tuned/)")
    report = None if args.no_stability_report else analyse(use, best.gains, stride=20, actuation=args.actuation)
    out = None
    try:
        out = run_dir()
        files.write_text(out / "tuned_gains.toml", d["tuned_gains_toml"])
        if report is not None:
            sd = write_report(report, out / "stability_tuned")
            w = sd["whole_loop"]
            d["stability_report"] = {"locally_asymptotically_stable": w["locally_asymptotically_stable"],
                                     "all_loops_hurwitz": sd["all_loops_hurwitz"],
                                     "dominant_time_constant_s": w["dominant_time_constant_s"],
                                     "sampled_spectral_radius": w["sampled"]["spectral_radius"]}
        d = json_safe(d)
        files.write_text(out / "tune.json", json.dumps(d, indent=1, allow_nan=False))
        files.write_text(out / "tune.md", _markdown(d))
    except OSError as exc:
        return _cannot_write(out, exc)
    tilt_lim = args.tilt_max_deg
    sp = d["speedup_1cm"]
    pace = "" if sp is None else (f" ({sp:.1f}x faster)" if sp >= 1 else f" ({1 / sp:.1f}x slower)")
    say(f"published: EE under 1 cm after {_s(t_pub)}; tuned: after {_s(t_tun)}{pace}; tuned peak tilt "
        f"{tuned['figures'].get('peak_tilt_deg', float('nan')):.1f} deg (limit {tilt_lim:g} deg)")
    tilts = ", ".join(f"{c['label']} {c['figures'].get('peak_tilt_deg', float('nan')):.1f}"
                      for c in tuned["check_targets"])
    say(f"tuned peak tilt at the other targets (deg): {tilts}")
    reach = d.get("tilt_limit_step_factor") or {}
    if reach.get("tuned"):
        theirs = f" ({reach['published']:.1f}x with the published ones)" if reach.get("published") else ""
        say(f"the peak tilt grows about linearly with the step: the {tilt_lim:g} deg limit is reached for a step about "
            f"{reach['tuned']:.1f}x as long as the tuning step with the tuned gains{theirs}")
    if d["robust"]:
        w = d["robust"]["worst"]
        say(f"robust +-{tuner.robust:.0%}: all stable {d['robust']['all_stable']}, worst: under 1 cm after "
            f"{_s(w['figures'].get('time_below_1cm_s'))} (arm mass x{w['arm_mass_scale']:g}, "
            f"base inertia x{w['base_inertia_scale']:g})")
    say(f"search: {stats['simulated']} simulated candidate{'s' * (stats['simulated'] != 1)} (--budget {args.budget}) + "
        f"{stats['rejected_by_stability']} rejected by the stability check without a simulation; {wall:.1f} s")
    say(f"wrote {out}")
    return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
