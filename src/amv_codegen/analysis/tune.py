"""Gain tuning of the hierarchical controller (same structure, no new terms); the command line is :mod:`amv_codegen.cli.tune`.

Search space
    The gains of eqs. (10)-(15) (:class:`amv_codegen.spec.config.Gains`), searched
    in log scale between the bounds of :data:`PARAMETERS`, keeping the signs
    of the published gains (yaw ``kp < 0``, ``xy kp = [+k, -k]``) and
    tying the two x-y channels and the six CLIK gains together (one value
    each); the joint ``kp`` stays 1 (only the product ``kp kp1`` matters).

Cost (documented, dimensionless), on the scenario shortened to ``horizon`` s::

    J = int_0^T ||e||^2 dt / (||e(0)||^2 * 1 s)                          (ISE of the EE position, normalised)
      + w_s int_0^T ln(1 + ||e||^2 / e_s^2) dt / 1 s                      (squared error on a log scale: settling)
      + w_u int_0^T sum_i ((c_i(t) - c_i,hover) / c_i,max)^2 dt / T       (control effort, relative to the limits)

    ``e = p_ed - p_e``; ``e_s = 1 cm``; ``c = [thrust, tau_x, tau_y, tau_z,
    tau_1..tau_n]``; ``c_hover = [m g, 0, ...]``; ``c_max`` the actuator
    limits below (thrust: ``thrust_max - m g``).  The plain ISE is dominated
    by the unavoidable initial error; the log term (``~ ||e||^2 / e_s^2``
    below 1 cm, ``~ 2 ln(||e|| / e_s)`` above) rewards reaching and staying
    under 1 cm early, which is what the settling figure measures.

Constraints (a candidate violating one is never returned)
    * whole closed loop (CasADi linearisation at the target equilibrium,
      :mod:`amv_codegen.analysis.stability`) Hurwitz with a margin:
      ``max Re(lambda) <= -margin``, and the sampled one-period map stable
      with the same margin, ``rho <= exp(-margin T_c)``; checked on the
      nominal model and, when a model derived with ``--parametric-inertia``
      is available, at the four corners of +-``robust`` arm mass and base inertia;
    * actuator limits over the run: peak tilt, thrust range, ``|tau_x|,
      |tau_y|``, ``|tau_z|``, joint torques (:func:`tuning_limits`);
    * the simulation does not diverge;
    * the steady EE error at the equilibrium (the arm sags under gravity:
      the joint PD has no gravity compensation) at most ``steady_factor``
      (1.1) times the published gains' (no trading accuracy for speed).

    With a parametric model the cost is the *worst* of the nominal run and
    the two diagonal corners (arm mass and base inertia both +robust, both
    -robust), and the limits must hold on all three (``robust_cost``).

Search
    A (mu/mu, lambda) evolution strategy in the normalised log-parameter cube,
    started at the published gains, with a deterministic seed; every
    evaluation runs the compiled closed loop (C backend).  The best feasible
    candidate is validated on the full scenario, on the +-robust grid of arm
    mass x base inertia (3 x 3) when a parametric model is available, and
    compared with the published gains (1 cm settling, peak tilt, thrust,
    moments, joint torques).

The published defaults (:class:`Gains`, the model files) are never changed;
``amv-tune`` writes the tuned gains to ``tuned_gains.toml`` in its run directory
(:func:`amv_codegen.spec.config.gains_to_toml`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from amv_codegen.spec.config import ClikGains, ControllerOptions, Gains, JointGains, Limits, RollPitchGains, Scenario, XYGains, YawGains, ZGains, config_from_spec
from amv_codegen.laws.hierarchy import Target
from amv_codegen.sim.result import settling_time

__all__ = [
    "PARAMETERS",
    "tuning_limits",
    "Evaluation",
    "Tuner",
    "gains_from_params",
    "params_from_gains",
    "perturbed_inertial",
    "simulate",
    "CHECK_TARGETS",
    "check_targets",
    "limit_excess",
    "WEAK_IMPROVEMENT",
    "weak_result",
]

#: (name, lower, upper) magnitudes; searched in log scale.
PARAMETERS = (
    ("rp_kp", 0.5, 200.0),
    ("rp_kd", 0.01, 10.0),
    ("yaw_kp", 0.1, 50.0),
    ("yaw_ki", 1e-4, 2.0),
    ("yaw_kd", 1e-3, 10.0),
    ("xy_kp", 0.5, 50.0),
    ("xy_ki", 1e-3, 2.0),
    ("xy_kd", 0.05, 20.0),
    ("xy_kdd", 1e-3, 5.0),
    ("z_kp", 1.0, 200.0),
    ("z_ki", 1e-3, 2.0),
    ("z_kd", 0.05, 20.0),
    ("z_kdd", 1e-3, 5.0),
    ("joint_kp1", 5.0, 200.0),
    ("joint_kd", 0.005, 1.0),
    ("clik_k", 0.1, 20.0),
)
_NAMES = [p[0] for p in PARAMETERS]
#: Cost of a candidate that misses the stability margin: STABILITY_PENALTY * (1 + violation in 1/s).
STABILITY_PENALTY = 1e6
#: Stability-rejected candidates allowed per unit of budget before they count (see :meth:`Tuner.search`).
CHEAP_FACTOR = 50
#: A tuned cost less than this fraction below the published gains' is reported as a weak result.
WEAK_IMPROVEMENT = 0.1
#: ``e_s`` of the cost's log term, m.
SETTLE_SCALE = 0.01
_LO = np.log(np.array([p[1] for p in PARAMETERS]))
_HI = np.log(np.array([p[2] for p in PARAMETERS]))


def params_from_gains(gains: Gains) -> np.ndarray:
    """Magnitudes of the searched parameters (order of :data:`PARAMETERS`)."""
    def one(v) -> float:  # a tied value: the common value, or the mean of unequal ones
        a = np.atleast_1d(np.asarray(v, dtype=float))
        return float(a[0]) if np.all(a == a[0]) else float(np.mean(a))

    jkp1 = one(gains.joint.kp1) * one(gains.joint.kp)
    return np.array([
        gains.roll_pitch.kp, gains.roll_pitch.kd, abs(gains.yaw.kp), gains.yaw.ki, gains.yaw.kd,
        one(np.abs(gains.xy.kp)), one(gains.xy.ki), one(gains.xy.kd), one(gains.xy.kdd),
        gains.z.kp, gains.z.ki, gains.z.kd, gains.z.kdd,
        jkp1, one(gains.joint.kd), one(gains.clik.k),
    ], dtype=float)


def gains_from_params(v) -> Gains:
    """A :class:`Gains` of the published structure and signs from parameter magnitudes."""
    d = dict(zip(_NAMES, (float(x) for x in v)))
    return Gains(
        roll_pitch=RollPitchGains(kp=d["rp_kp"], kd=d["rp_kd"]),
        yaw=YawGains(kp=-d["yaw_kp"], ki=d["yaw_ki"], kd=d["yaw_kd"]),
        xy=XYGains(kp=(d["xy_kp"], -d["xy_kp"]), ki=(d["xy_ki"],) * 2, kd=(d["xy_kd"],) * 2, kdd=(d["xy_kdd"],) * 2),
        z=ZGains(kp=d["z_kp"], ki=d["z_ki"], kd=d["z_kd"], kdd=d["z_kdd"]),
        joint=JointGains(kp=1.0, kp1=d["joint_kp1"], kd=d["joint_kd"]),
        clik=ClikGains(k=(d["clik_k"],) * 6),
    )


def _to_unit(v) -> np.ndarray:
    return (np.log(np.asarray(v, float)) - _LO) / (_HI - _LO)


def _from_unit(z) -> np.ndarray:
    return np.exp(_LO + np.clip(z, 0.0, 1.0) * (_HI - _LO))


#: The acceptance limits of a tuned run (Pelican-class; the published run peaks well below them):
#: peak tilt (deg), thrust range as multiples of ``m_total g``, ``|tau_x|, |tau_y|``, ``|tau_z|`` and
#: ``|tau_i|`` (N m).  :func:`tuning_limits` turns them into a :class:`~amv_codegen.spec.config.Limits`.
DEFAULT_TILT_DEG = 15.0
DEFAULT_THRUST_FACTORS = (0.5, 1.5)
DEFAULT_TAU_XY = 2.0
DEFAULT_TAU_Z = 0.5
DEFAULT_TAU_JOINT = 1.0


def tuning_limits(m_total: float, g: float, *, tilt_deg: float = DEFAULT_TILT_DEG,
                  thrust_factors=DEFAULT_THRUST_FACTORS, tau_xy: float = DEFAULT_TAU_XY, tau_z: float = DEFAULT_TAU_Z,
                  tau_joint: float = DEFAULT_TAU_JOINT) -> Limits:
    """The limits a tuned run must respect, as the one limits type of the package.

    Parameters
    ----------
    m_total : float
        kg.
    g : float
        Gravity, m/s^2 (the thrust range is ``thrust_factors * m_total g``).
    tilt_deg : float
        Peak tilt, deg (the ``tilt`` limit, rad, bounds the demands in a controller with limits on).

    Returns
    -------
    Limits
        Used by :class:`Tuner` as acceptance constraints on the unlimited run.
    """
    lo, hi = thrust_factors
    mg = m_total * g
    return Limits(thrust=(lo * mg, hi * mg), body_moment=(tau_xy, tau_xy, tau_z), tilt=math.radians(tilt_deg),
                  joint_torque=tau_joint)


def perturbed_inertial(model, arm_mass_scale: float = 1.0, base_inertia_scale: float = 1.0) -> np.ndarray:
    """Inertial parameters of a ``--parametric-inertia`` model with the arm's mass (and its link inertias,
    same geometry) and the base inertia tensor scaled."""
    if model.inertial is None:
        raise ValueError("the model was derived with baked inertial parameters; use --parametric-inertia")
    p = np.asarray(model.manifest["inertial_defaults"], dtype=float).copy()
    p[1:7] *= base_inertia_scale
    for i in range(model.n_joints):
        o = 7 + 10 * i
        p[o] *= arm_mass_scale           # mass
        p[o + 4:o + 10] *= arm_mass_scale  # inertia about the CoM (com unchanged)
    return p


def simulate(model, gains: Gains, scenario: Scenario, *, m_total: float | None = None,
             options: ControllerOptions | None = None, rotors: bool = False, limits: Limits | None = None) -> dict:
    """One run of the compiled closed loop; the controller's gravity feed-forward mass may differ from the plant's.

    ``options``, ``limits``: the controller's (``[controller]``, e.g. its CLIK task, and ``[limits]``; default
    the defaults, :func:`~amv_codegen.spec.limits.default_limits`);
    ``rotors``: fly the model's rotor plant (allocation, motor lag; the generated rotor rollout).

    Returns
    -------
    dict
        ``t``, ``ee_err`` (N, 3), ``tilt`` (N,), ``commands`` (N, 4 + n), ``status`` ("ok"/"diverged").
    """
    from amv_codegen.runtime.loop import available, load_loop, pack_target
    from amv_codegen.sim.compiled_loop import prepare_run
    from amv_codegen.sim.runspec import initial_state as _initial_state

    if not available(model):
        raise RuntimeError("tuning needs the compiled closed loop (a C compiler and the generated controller C)")
    loop = load_loop(model)
    n = int(model.n_joints)
    scn = scenario
    tgt = Target(scn.ee_position_desired, scn.ee_euler_desired)
    chi0, dchi0 = _initial_state(scn, n, None)
    plant = "rotors" if rotors else "ideal"
    if rotors and not loop.has_rotor_plant:
        raise RuntimeError(f"{model.directory}: the generated C has no rotor plant")
    params, config, sim, N = prepare_run(loop, model, gains, scn, chi0, dchi0, m_total=m_total, options=options,
                                         limits=limits, plant=plant)
    log = loop.new_log(N, plant)
    reason = loop.rollout(params, config, pack_target(tgt), sim, log, N)
    if reason in ("numerical_error", "bad_argument") or reason.startswith("unknown"):
        return {"status": "diverged", "reason": reason, "t": np.zeros(0)}
    rows = int(sim[loop.sim_layout.offsets["k"]])
    chi = log["chi"][:rows]
    cmd = np.hstack([log["thrust"][:rows, None], log["body_moment"][:rows], log["joint_torque"][:rows].reshape(rows, n)])
    return {
        "status": "ok" if reason == "done" else "diverged",
        "reason": reason,
        "t": log["t"][:rows].copy(),
        "ee_err": np.asarray(tgt.x_ed[:3]) - log["ee_pos"][:rows],
        "tilt": np.arccos(np.clip(np.cos(chi[:, 4]) * np.cos(chi[:, 5]), -1.0, 1.0)),
        "commands": cmd,
    }


def run_figures(run: dict, m_total: float, g: float) -> dict:
    """1 cm / 1 mm settling, peaks of tilt, thrust, moments and joint torques of a :func:`simulate` run."""
    if run["status"] != "ok" or run["t"].size == 0:
        return {"status": run["status"], "reason": run.get("reason")}
    en = np.linalg.norm(run["ee_err"], axis=1)
    c = run["commands"]
    return {
        "status": "ok",
        "time_below_1cm_s": settling_time(run["t"], en, 0.01),
        "time_below_1mm_s": settling_time(run["t"], en, 0.001),
        "final_ee_err_m": float(en[-1]),
        "peak_tilt_deg": float(np.degrees(run["tilt"].max())),
        "thrust_min_N": float(c[:, 0].min()),
        "thrust_max_N": float(c[:, 0].max()),
        "hover_thrust_N": float(m_total * g),
        "peak_abs_tau_x_Nm": float(np.abs(c[:, 1]).max()),
        "peak_abs_tau_y_Nm": float(np.abs(c[:, 2]).max()),
        "peak_abs_tau_z_Nm": float(np.abs(c[:, 3]).max()),
        "peak_abs_joint_torque_Nm": np.abs(c[:, 4:]).max(axis=0).tolist(),
    }


#: Other end-effector targets the tuned gains are checked at: the tuning target's step from the initial EE
#: position turned about the vertical (its height change kept) and lengthened.  The search enforces the
#: limits at the tuning target only; the peak tilt grows with the length of the step.
#: (label, turn about the vertical in deg, length factor)
CHECK_TARGETS = (("step turned 90 deg", 90.0, 1.0), ("step turned 180 deg", 180.0, 1.0),
                 ("step turned 270 deg", 270.0, 1.0), ("step 2x as long", 0.0, 2.0))


def check_targets(model, scenario: Scenario) -> list[tuple[str, np.ndarray]]:
    """``[(label, EE position target (3,), m)]`` of :data:`CHECK_TARGETS` for a scenario."""
    from amv_codegen.sim.runspec import initial_state as _initial_state

    chi0, _ = _initial_state(scenario, int(model.n_joints), None)
    ee0 = np.asarray(model.ee_pose(chi0)[0], float)
    d = np.asarray(scenario.ee_position_desired, float) - ee0
    out = []
    for label, deg, scale in CHECK_TARGETS:
        c, s_ = math.cos(math.radians(deg)), math.sin(math.radians(deg))
        step = np.array([c * d[0] - s_ * d[1], s_ * d[0] + c * d[1], d[2]]) * scale
        out.append((label, ee0 + step))
    return out


def limit_excess(figures: dict, limits: Limits, lo, hi) -> list[str]:
    """The limits a run of :func:`run_figures` exceeds, each as ``"peak tilt 19.3 deg > 15 deg"``.

    ``lo``, ``hi``: the command bounds (``actuator.command_bounds(limits, n)``: thrust, tau_x, tau_y, tau_z, joints).
    """
    if figures.get("status") != "ok":
        return [f"the run {figures.get('status')} ({figures.get('reason')})"]
    out = []
    tilt = math.degrees(limits.tilt)
    if figures["peak_tilt_deg"] > tilt:
        out.append(f"peak tilt {figures['peak_tilt_deg']:.1f} deg > {tilt:.3g} deg")
    if figures["thrust_max_N"] > hi[0]:
        out.append(f"thrust {figures['thrust_max_N']:.1f} N > {hi[0]:.1f} N")
    if figures["thrust_min_N"] < lo[0]:
        out.append(f"thrust {figures['thrust_min_N']:.1f} N < {lo[0]:.1f} N")
    for k, name in ((1, "tau_x"), (2, "tau_y"), (3, "tau_z")):
        v = figures[f"peak_abs_{name}_Nm"]
        if v > hi[k]:
            out.append(f"|{name}| {v:.2g} N m > {hi[k]:.2g} N m")
    for j, tau in enumerate(figures["peak_abs_joint_torque_Nm"]):
        if np.isfinite(hi[4 + j]) and tau > hi[4 + j]:
            out.append(f"|tau_{j + 1}| {tau:.2g} N m > {hi[4 + j]:.2g} N m")
    return out


def weak_result(best_cost: float, published_cost: float, *, simulated: int, best_is_published: bool) -> str | None:
    """Why a search result is weak (nothing better than the published gains, or less than
    :data:`WEAK_IMPROVEMENT` below their cost), or None."""
    if best_is_published:
        return (f"the search found nothing better than the published gains in {simulated} simulated candidate{'s' * (simulated != 1)}: "
                "the tuned gains are the published ones; a larger --budget may find better")
    if math.isfinite(published_cost) and published_cost > 0:
        gain = (published_cost - best_cost) / published_cost
        if gain < WEAK_IMPROVEMENT:
            return (f"weak result: the tuned cost J is only {100 * gain:.0f}% below the published gains' "
                    f"({best_cost:.3g} vs {published_cost:.3g}) after {simulated} simulated candidate{'s' * (simulated != 1)}; "
                    "a larger --budget may find better")
    return None


@dataclass
class Evaluation:
    """One candidate: parameters, cost, feasibility and why not."""

    params: np.ndarray
    cost: float
    feasible: bool
    reason: str
    stability: dict
    figures: dict

    @property
    def gains(self) -> Gains:
        return gains_from_params(self.params)


class Tuner:
    """Cost, constraints and the search (see the module docstring).

    Parameters
    ----------
    model : Model
        Nominal model (a ``--parametric-inertia`` one enables the robust corners).
    scenario : Scenario, optional
        Default the model's ``[scenario]``.
    horizon : float
        Simulated seconds per search evaluation.
    margin : float
        Required stability margin, 1/s.
    limits : Limits, optional
        What a run must respect (peak tilt, thrust range, moments, joint torques);
        checked on the run, not applied by the controller.  Default :func:`tuning_limits`.
    effort_weight : float
        ``w_u`` of the cost.
    robust : float or None
        Relative +- variation of arm mass and base inertia checked during the
        search (corners) and after it (3 x 3 grid); ``None`` or 0: skip.
    settle_weight : float
        ``w_s`` of the cost.
    robust_cost : bool
        Minimise the worst cost over nominal and the two diagonal corners.
    actuation : {"ideal", "rotors"}
        The plant of the stability checks and of the runs: the ideal wrench, or the model's rotors
        (allocation, motor lag, held thrust commands; :class:`~amv_codegen.analysis.stability.ClosedLoopCasadi`).
    lag_robust : float
        With ``actuation="rotors"``: the stability checks (margin included) also at motor time constants
        ``1 -+ lag_robust`` times the model's, and the mass/inertia corners at ``1 + lag_robust`` (the
        longer lag is the harder case).  The runs fly the model's own time constants: the generated
        rotor rollout bakes them in.
    """

    def __init__(self, model, scenario: Scenario | None = None, *, horizon: float = 20.0, margin: float = 0.05,
                 limits: Limits | None = None, effort_weight: float = 0.1, robust: float | None = 0.2,
                 settle_weight: float = 0.1, robust_cost: bool = True, steady_factor: float = 1.1,
                 actuation: str = "ideal", lag_robust: float = 0.3):
        from amv_codegen.analysis.stability import ClosedLoopCasadi

        self.model = model
        cfg = config_from_spec(model.spec)
        self.published = cfg.gains
        self.options = cfg.options
        self.controller_limits = cfg.limits  # what the controller clips (the model's [limits]), not self.limits
        self.actuation = actuation
        self.lag_robust = float(lag_robust) if actuation == "rotors" else 0.0
        #: what every closed loop of the checks shares beside its model and gains
        self._cl_kw = {"options": self.options, "actuation": actuation}
        self.scenario = cfg.scenario if scenario is None else scenario
        self.horizon = float(horizon)
        self.margin = float(margin)
        self.effort_weight = float(effort_weight)
        self.settle_weight = float(settle_weight)
        self.m_total = float(model.total_mass)
        self.g = float(model.gravity_accel)
        self.limits = limits if limits is not None else tuning_limits(self.m_total, self.g)
        if self.limits.thrust is None or self.limits.body_moment is None or self.limits.tilt is None:
            raise ValueError("the tuner needs thrust, body_moment and tilt limits (see tuning_limits)")
        self.search_scenario = dataclasses.replace(self.scenario, duration=min(self.horizon, self.scenario.duration))
        tgt = Target(self.scenario.ee_position_desired, self.scenario.ee_euler_desired)
        self.target = tgt
        #: the sampled map of the stability checks: the scenario's control period, integrator and control_every
        self.sampling = {"dt": self.scenario.control_period, "control_every": self.scenario.control_every,
                         "integrator": self.scenario.integrator}
        self.robust = float(robust) if (robust and model.inertial is not None) else 0.0
        self.checks = [("nominal", ClosedLoopCasadi(model, self.published, target=tgt, **self.sampling, **self._cl_kw))]
        lag_hi = 1.0 + self.lag_robust
        for sc in ((1.0 - self.lag_robust, lag_hi) if self.lag_robust else ()):
            self.checks.append((f"motor lag x{sc:g}", ClosedLoopCasadi(model, self.published, target=tgt, **self.sampling,
                                                                      **self._cl_kw, time_constant_scale=sc)))
        if self.robust:
            for am in (1 - self.robust, 1 + self.robust):
                for bi in (1 - self.robust, 1 + self.robust):
                    mp = model.with_inertial(perturbed_inertial(model, am, bi))
                    self.checks.append((f"arm_mass x{am:g}, base_inertia x{bi:g}" + (f", motor lag x{lag_hi:g}" if self.lag_robust else ""),
                                        ClosedLoopCasadi(mp, self.published, target=tgt, m_total=self.m_total, **self.sampling,
                                                         **self._cl_kw, time_constant_scale=lag_hi)))
        #: (name, model, controller feed-forward mass) of the runs whose worst cost is minimised
        self.cost_cases = [("nominal", model, None)]
        if self.robust and robust_cost:
            for am, bi in ((1 + self.robust, 1 + self.robust), (1 - self.robust, 1 - self.robust)):
                self.cost_cases.append((f"arm_mass x{am:g}, base_inertia x{bi:g}",
                                        model.with_inertial(perturbed_inertial(model, am, bi)), self.m_total))
        n = int(model.n_joints)
        chi0 = np.concatenate([self.scenario.base_position0, self.scenario.base_euler0, np.zeros(n)])
        self._x0_parts = (chi0, np.zeros(6 + n), np.concatenate([chi0[:4], chi0[6:]]), [0, 0], 0, 0)
        self._x0 = self.checks[0][1].pack(*self._x0_parts)
        self._lo, self._hi = model.actuator.command_bounds(self.limits, n)
        self._cmax = self._hi.copy()
        self._cmax[0] -= self.m_total * self.g  # the effort is measured from hover
        self._cmax[~np.isfinite(self._cmax)] = 1.0  # a command without a limit is weighted in its own unit
        self.history: list[Evaluation] = []
        #: steady EE error allowed at the equilibrium (the arm sags without gravity compensation):
        #: ``steady_factor`` x the published gains' worst one
        st_pub = self.stability(self.published)
        self.max_steady_error = float(steady_factor * st_pub["steady_ee_error_m"]) if math.isfinite(
            st_pub["steady_ee_error_m"]) and st_pub["steady_ee_error_m"] > 0 else 1e-3

    # ---------------------------------------------------------------- pieces
    def _simulate(self, model, gains: Gains, scenario: Scenario, *, m_total: float | None = None) -> dict:
        """:func:`simulate` with the tuner's controller options and actuation."""
        return simulate(model, gains, scenario, m_total=m_total, options=self.options, rotors=self.actuation == "rotors",
                        limits=self.controller_limits)

    def stability(self, gains: Gains, cl=None) -> dict:
        """Whole-loop margins on the nominal model and the robust corners."""
        from amv_codegen.analysis.stability import find_equilibrium, off_family

        out = {"max_real_part": -math.inf, "spectral_radius": 0.0, "cases": {}}
        for name, c in (self.checks if cl is None else [("model", cl)]):
            c.set_gains(gains)
            try:
                xe = find_equilibrium(c, self._x0 if c.nx == self._x0.size else c.pack(*self._x0_parts))
                N = c.equilibrium_family(xe)  # a task's null space: its modes 0 (sampled: 1) are not margins
                ev = np.linalg.eigvals(off_family(c.jac(xe), N))
                rho = float(np.max(np.abs(np.linalg.eigvals(off_family(np.asarray(c.step_jac(xe)), N)))))
                mr = float(np.max(ev.real))
                p_e = c.model.ee_pose(xe[:c.nq])[0]
                steady = float(np.linalg.norm(np.asarray(self.target.x_ed[:3]) - p_e))
                lam = ev[np.argmax(ev.real)]
                damp = ev[np.abs(ev.imag) > 1e-9]
                zeta = float(np.min(-damp.real / np.abs(damp))) if damp.size else 1.0
            except (RuntimeError, np.linalg.LinAlgError):
                mr, rho, zeta, lam, steady = math.inf, math.inf, -math.inf, complex(math.inf, 0.0), math.inf
            out["cases"][name] = {"max_real_part": mr, "spectral_radius": rho, "min_damping": zeta,
                                  "steady_ee_error_m": steady,
                                  "dominant_eigenvalue": [float(np.real(lam)), float(np.imag(lam))]}
            out["max_real_part"] = max(out["max_real_part"], mr)
            out["spectral_radius"] = max(out["spectral_radius"], rho)
            out["steady_ee_error_m"] = max(out.get("steady_ee_error_m", 0.0), steady)
        Tc = self.scenario.control_period
        out["stable_with_margin"] = bool(out["max_real_part"] <= -self.margin
                                         and out["spectral_radius"] <= math.exp(-self.margin * Tc))
        return out

    def cost_of_run(self, run: dict) -> tuple[float, float]:
        """``(J, limit violation >= 0)`` of a :func:`simulate` run (see the module docstring)."""
        if run["status"] != "ok":
            return math.inf, math.inf
        t, e, c = run["t"], run["ee_err"], run["commands"]
        dt = float(t[1] - t[0]) if t.size > 1 else self.scenario.control_period
        e2 = np.sum(e * e, axis=1)
        e0 = max(float(e2[0]), 1e-12)
        ise = float(np.sum(e2) * dt / e0) + self.settle_weight * float(np.sum(np.log1p(e2 / SETTLE_SCALE ** 2)) * dt)
        hover = np.zeros(c.shape[1])
        hover[0] = self.m_total * self.g
        effort = float(np.sum(((c - hover) / self._cmax) ** 2) * dt / max(t[-1], dt))
        lo, hi = self._lo, self._hi
        viol = 0.0
        viol += max(0.0, run["tilt"].max() / self.limits.tilt - 1.0)
        viol += max(0.0, c[:, 0].max() / hi[0] - 1.0)
        viol += max(0.0, 1.0 - c[:, 0].min() / lo[0])
        viol += max(0.0, max(np.abs(c[:, 1]).max() / hi[1], np.abs(c[:, 2]).max() / hi[2]) - 1.0)
        viol += max(0.0, np.abs(c[:, 3]).max() / hi[3] - 1.0)
        if c.shape[1] > 4 and np.all(np.isfinite(hi[4:])):
            viol += max(0.0, (np.abs(c[:, 4:]) / hi[4:]).max() - 1.0)
        return ise + self.effort_weight * effort, viol

    def evaluate(self, params, *, scenario: Scenario | None = None) -> Evaluation:
        """Stability first (cheap), then the compiled run, cost and limits."""
        params = np.asarray(params, float)
        gains = gains_from_params(params)
        st = self.stability(gains)
        if not st["stable_with_margin"]:
            # graded penalty so that the search is steered toward the stable region
            Tc = self.scenario.control_period
            viol = max(0.0, st["max_real_part"] + self.margin)
            if math.isfinite(st["spectral_radius"]) and st["spectral_radius"] > 0:
                viol += max(0.0, math.log(st["spectral_radius"]) / Tc + self.margin)
            else:
                viol = math.inf
            ev = Evaluation(params, STABILITY_PENALTY * (1.0 + min(viol, 1e6)), False, f"stability margin (max Re {st['max_real_part']:.3g}, "
                                                     f"rho {st['spectral_radius']:.9f})", st, {})
            self.history.append(ev)
            return ev
        scn = self.search_scenario if scenario is None else scenario
        J, viol, figs = -math.inf, 0.0, {}
        for name, mdl, mt in self.cost_cases:
            run = self._simulate(mdl, gains, scn, m_total=mt)
            Ji, vi = self.cost_of_run(run)
            J, viol = max(J, Ji), max(viol, vi)
            if name == "nominal":
                figs = run_figures(run, self.m_total, self.g)
            if not math.isfinite(Ji):
                break
        steady = max(0.0, st["steady_ee_error_m"] / self.max_steady_error - 1.0)
        if not math.isfinite(J):
            ev = Evaluation(params, math.inf, False, f"run diverged ({run.get('reason')})", st, figs)
        elif viol > 0 or steady > 0:
            why = []
            if viol > 0:
                why.append(f"actuator limits exceeded (relative excess {viol:.3g})")
            if steady > 0:
                why.append(f"steady EE error {st['steady_ee_error_m']:.3g} m > {self.max_steady_error:.3g} m")
            ev = Evaluation(params, J + 1e3 * (viol + steady), False, "; ".join(why), st, figs)
        else:
            ev = Evaluation(params, J, True, "ok", st, figs)
        self.history.append(ev)
        return ev

    # ---------------------------------------------------------------- search
    def search(self, budget: int = 200, *, seed: int = 0, sigma0: float = 0.12, popsize: int = 10,
               progress=None) -> Evaluation:
        """(mu/mu, lambda)-ES from the published gains; returns the best *feasible* evaluation.

        Parameters
        ----------
        budget : int
            At most this many candidates are *simulated* (each one: the
            nominal run and, with the robust corners, two more runs); the
            published gains are the first.  Candidates the cheap stability
            check (milliseconds, no simulation) rejects are counted apart and
            bounded by ``CHEAP_FACTOR * budget``; the search stops at whichever
            bound it reaches first.  The counts are in :attr:`search_stats`.
        progress : callable, optional
            ``progress(simulated, best, improved)`` after a candidate that improves
            the best feasible one (``improved`` True), and at the end of each
            quarter of the search (of the budget or of the rejection bound,
            whichever is further) in which nothing improved (``improved``
            False; ``best`` None while nothing is feasible).

        Raises
        ------
        RuntimeError
            No feasible candidate within the budget.

        Notes
        -----
        The published gains are the first evaluation, so the result is never
        worse than them under the same cost (if they are feasible).
        """
        rng = np.random.default_rng(seed)
        p0 = np.clip(params_from_gains(self.published), np.exp(_LO), np.exp(_HI))
        max_rejected = CHEAP_FACTOR * budget
        stats = {"budget": int(budget), "simulated": 0, "rejected_by_stability": 0, "max_rejected": max_rejected,
                 "generations": 0, "stopped_by": "budget"}
        self.search_stats = stats
        best = None
        # progress: the quarter of the search reached (by simulations or by rejections, whichever is
        # further) and whether anything was reported since the previous quarter
        mark = {"quarter": 0, "reported": False}

        def record(ev):
            nonlocal best
            stats["simulated" if ev.figures else "rejected_by_stability"] += 1
            improved = ev.feasible and (best is None or ev.cost < best.cost)
            if improved:
                best = ev
                mark["reported"] = True
                if progress is not None:
                    progress(stats["simulated"], best, True)
            q = int(4 * max(stats["simulated"] / budget, stats["rejected_by_stability"] / max_rejected))
            if q > mark["quarter"]:
                if not mark["reported"] and progress is not None:
                    progress(stats["simulated"], best, False)
                mark.update(quarter=q, reported=False)

        def exhausted() -> bool:
            if stats["simulated"] >= budget:
                return True
            if stats["rejected_by_stability"] >= max_rejected:
                stats["stopped_by"] = "rejection limit"
                return True
            return False

        first = self.evaluate(p0)
        record(first)
        mean = _to_unit(p0)
        score_mean = first.cost
        sigma = sigma0
        mu = max(1, popsize // 3)
        w = np.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
        w /= w.sum()
        while not exhausted():
            lam = popsize
            Z = rng.standard_normal((lam, mean.size))
            cand = np.clip(mean + sigma * Z, 0.0, 1.0)
            evs = []
            for z in cand:  # one at a time: the budget is never exceeded, even inside a generation
                if exhausted():
                    break
                evs.append(self.evaluate(_from_unit(z)))
                record(evs[-1])
            stats["generations"] += 1
            if len(evs) < lam:
                break
            order = np.argsort([e.cost for e in evs])
            top = [i for i in order[:mu] if math.isfinite(evs[i].cost) and (evs[i].feasible or not evs[order[0]].feasible)]
            if not top:
                sigma *= 0.7
                continue
            ww = w[:len(top)] / w[:len(top)].sum()
            new_mean = np.sum(ww[:, None] * cand[top], axis=0)
            if evs[order[0]].cost < score_mean:
                sigma = min(0.3, sigma * 1.15)
                score_mean = evs[order[0]].cost
            else:
                sigma = max(0.01, sigma * 0.85)
            mean = new_mean
            if best is not None:  # pull the mean toward the best so far (elitism)
                mean = 0.7 * mean + 0.3 * _to_unit(best.params)
        if best is None:
            raise RuntimeError(f"no feasible gain set found within the budget ({stats['simulated']} simulated "
                               f"candidates, {stats['rejected_by_stability']} rejected by the stability check)")
        return best

    def run_cost(self, gains: Gains) -> float:
        """The search cost ``J`` of a gain set on the search horizon, whatever its feasibility (worst of the cost cases).

        The comparison the command line makes with the published gains, which
        the search itself may reject without a simulation (stability margin).
        """
        J = -math.inf
        for _, mdl, mt in self.cost_cases:
            J = max(J, self.cost_of_run(self._simulate(mdl, gains, self.search_scenario, m_total=mt))[0])
        return J

    # ---------------------------------------------------------------- validation
    def validate(self, gains: Gains) -> dict:
        """Full-scenario figures, stability margins and the +-robust grid (3 x 3) of a gain set."""
        from amv_codegen.analysis.stability import ClosedLoopCasadi

        nominal = run_figures(self._simulate(self.model, gains, self.scenario), self.m_total, self.g)
        st = self.stability(gains, cl=self.checks[0][1])
        grid = []
        if self.robust:
            for am in (1 - self.robust, 1.0, 1 + self.robust):
                for bi in (1 - self.robust, 1.0, 1 + self.robust):
                    mp = self.model.with_inertial(perturbed_inertial(self.model, am, bi))
                    cl = ClosedLoopCasadi(mp, gains, target=self.target, m_total=self.m_total, **self.sampling,
                                          **self._cl_kw, time_constant_scale=1.0 + self.lag_robust)
                    s = self.stability(gains, cl=cl)["cases"]["model"]
                    f = run_figures(self._simulate(mp, gains, self.scenario, m_total=self.m_total), self.m_total, self.g)
                    grid.append({"arm_mass_scale": am, "base_inertia_scale": bi, "stability": s, "figures": f})
        worst = None
        if grid:
            def key(c):
                t = c["figures"].get("time_below_1cm_s")
                return (c["stability"]["max_real_part"] >= 0 or c["figures"].get("status") != "ok",
                        math.inf if t is None else t)
            worst = max(grid, key=key)
        return {"figures": nominal, "stability": st["cases"]["model"], "robust_grid": grid, "robust_worst": worst,
                "check_targets": self.check_at_targets(gains),
                "robust_all_stable": all(c["stability"]["max_real_part"] < 0 and c["stability"]["spectral_radius"] < 1
                                         and c["figures"].get("status") == "ok" for c in grid) if grid else None}

    def check_at_targets(self, gains: Gains) -> list[dict]:
        """The full scenario at each of :func:`check_targets` (nominal model): figures and the limits exceeded."""
        out = []
        for label, pos in check_targets(self.model, self.scenario):
            scn = dataclasses.replace(self.scenario, ee_position_desired=tuple(float(v) for v in pos))
            f = run_figures(self._simulate(self.model, gains, scn), self.m_total, self.g)
            out.append({"label": label, "ee_position_desired": pos.tolist(), "figures": f,
                        "limits_exceeded": limit_excess(f, self.limits, self._lo, self._hi)})
        return out
