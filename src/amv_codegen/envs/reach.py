"""The reach task as a Gymnasium vector environment stepped in compiled C (docs/rl.md).

:class:`ReachVectorEnv` flies ``num_envs`` copies of one generated model.  Its ``action_mode`` says what the
policy commands: ``"reference"`` a bounded correction of the end-effector pose reference of the paper's
hierarchical controller (eq. (10)-(15)), which runs inside C at the control rate; ``"wrench"`` the
normalised body wrench and joint torques of eq. (9) (the controller off); ``"thrust"`` the normalised rotor
thrusts and joint torques (the controller off, rotor plant).  The action is held for ``frame_skip``
control periods.  One :meth:`~ReachVectorEnv.step` is one C call, ``amv_env_step`` (``runtime/csrc/env.c``):
for every environment, over a pool of threads, the action clipped and mapped, the periods of the generated
``amv_<model>_env_step_packed`` continuing its packed sim row in place (it returns the end-effector pose of
the state reached), then the observation, reward and flags.  Every buffer is allocated once, in
``__init__``.  Domain randomisation (:mod:`amv_codegen.envs.randomize`) gives each environment its own
packed parameters and conditions per episode; :mod:`amv_codegen.envs.render` draws frames and writes an
episode's replay page.

:class:`ReachEnv` is the single environment (a one-environment vector), for ``gymnasium.make``.
"""

from __future__ import annotations

import ctypes
import math
import os
import weakref

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
    from gymnasium.vector import AutoresetMode
    from gymnasium.vector.utils import batch_space
    _VectorEnv, _Env, _NEXT_STEP = gymnasium.vector.VectorEnv, gymnasium.Env, AutoresetMode.NEXT_STEP
except ImportError:  # the optional extra `rl`: the module imports (the runtime's walk), the environments refuse
    gymnasium = None
    _VectorEnv, _Env, _NEXT_STEP = object, object, "NextStep"

from amv_codegen.contract import layouts, names
from amv_codegen.contract.actuators import IdealWrench
from amv_codegen.envs.randomize import Randomizer, randomization_from
from amv_codegen.envs.render import DEFAULT_SIZE, EpisodeRecorder, Renderer, write_episode_replay
from amv_codegen.laws.hierarchy import Target
from amv_codegen.runtime.compiled import CSRC, compile_library
from amv_codegen.runtime.loop import load_loop, pack_target
from amv_codegen.sim.compiled_loop import pack_spec
from amv_codegen.sim.runspec import build_run_spec

__all__ = ["ReachVectorEnv", "ReachEnv", "observation_names", "action_names", "require_gymnasium", "ACTION_NAMES",
           "ACTION_MODES"]

#: The reference mode's action entries (the EE pose reference correction, normalised to [-1, 1]).
ACTION_NAMES = ("dx", "dy", "dz", "dyaw", "dpitch", "droll")

#: action_mode -> the C's open_kind (AMV_<MODEL>_OPEN_*: where a period's commands come from).
ACTION_MODES = {"reference": 0, "wrench": 1, "thrust": 2}

#: Periods the rollout may run in one episode: larger than any episode (the config's horizon).
_HORIZON = 2.0**52

#: Fewest environments stepped over more than one thread by default.
_MIN_THREADED = 256

#: The C's stop codes (an environment is terminated on any but done and paused; bad_argument raises).
_STOP = {name: code for name, code, _ in layouts.STOP_REASONS}


def action_names(action_mode: str, n_joints: int, n_rotors: int = 0) -> tuple[str, ...]:
    """The action's entries of ``action_mode`` (each normalised to [-1, 1]; docs/rl.md).

    ``"reference"``: :data:`ACTION_NAMES`; ``"wrench"``: ``fz, mx, my, mz, tau1..taun``; ``"thrust"``:
    ``f1..f<n_rotors>, tau1..taun``.
    """
    taus = tuple(f"tau{i + 1}" for i in range(int(n_joints)))
    if action_mode == "reference":
        return ACTION_NAMES
    if action_mode == "wrench":
        return ("fz", "mx", "my", "mz") + taus
    if action_mode == "thrust":
        return tuple(f"f{i + 1}" for i in range(int(n_rotors))) + taus
    raise ValueError(f"action_mode must be one of {', '.join(map(repr, ACTION_MODES))}, got {action_mode!r}")


def observation_names(n_joints: int, actions=ACTION_NAMES) -> list[str]:
    """The names of the observation's entries, in order (docs/rl.md).

    ``e_p`` (3, m: goal position - EE position), ``e_o`` (3, rad: goal ZYX angles - EE ZYX angles, each
    wrapped to [-pi, pi)), ``v_b`` (3, m/s: base velocity, world frame), ``eta_b`` (3, rad: base yaw,
    pitch, roll), ``deta_b`` (3, rad/s: their rates), ``q`` (n, rad), ``dq`` (n, rad/s), ``a_prev`` (the
    action of the step that led here, normalised, one entry per name of ``actions``).
    """
    n = int(n_joints)
    return ([f"e_p_{c}" for c in "xyz"] + [f"e_o_{c}" for c in ("yaw", "pitch", "roll")]
            + [f"v_b_{c}" for c in "xyz"] + ["psi", "theta", "phi"] + ["dpsi", "dtheta", "dphi"]
            + [f"q{i + 1}" for i in range(n)] + [f"dq{i + 1}" for i in range(n)]
            + [f"a_prev_{a}" for a in actions])


def require_gymnasium() -> None:
    """ImportError naming the extra unless Gymnasium is installed."""
    if gymnasium is None:
        raise ImportError("the reinforcement-learning environments need Gymnasium (the 'rl' extra): "
                          "pip install 'amv-codegen[rl]'")


def _positive(name: str, value, *, integer: bool = False):
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool) if integer else \
        isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value <= 0:
        raise ValueError(f"{name} must be a positive {'integer' if integer else 'finite number'}, got {value!r}")
    return int(value) if integer else float(value)


def _ranges(name: str, value, size: int) -> np.ndarray:
    a = np.broadcast_to(np.asarray(value, dtype=float), (size,)).copy()
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"{name} must be {size} finite numbers >= 0, got {value!r}")
    return a


class _EnvJob(ctypes.Structure):
    """``amv_env_job`` of ``runtime/csrc/env.c``: one step of every environment (its fields in order)."""

    _vp, _lg, _d = ctypes.c_void_p, ctypes.c_long, ctypes.c_double
    _fields_ = [("step", _vp), ("n", _lg), ("params", _vp), ("n_params", _lg), ("params_stride", _lg),
                ("config", _vp), ("target", _vp), ("target_stride", _lg), ("x_ed_offset", _lg), ("sim", _vp),
                ("sim_stride", _lg), ("scalars", _vp), ("arrays", _vp), ("arrays_stride", _lg), ("nq", _lg),
                ("n_joints", _lg), ("frame_skip", _lg), ("open_kind", _lg), ("action_dim", _lg),
                ("action_in", _vp), ("action", _vp), ("command", _vp), ("ee", _vp), ("sc", _vp), ("nsc", _lg),
                ("offset", _vp), ("scale", _vp),
                ("goal", _vp), ("restart", _vp), ("obs", _vp), ("obs_dim", _lg), ("reward", _vp),
                ("terminated", _vp), ("truncated", _vp), ("steps", _vp), ("max_episode_steps", _lg),
                ("status", _vp), ("stop_paused", _lg), ("stop_done", _lg), ("stop_bad_argument", _lg),
                ("w_pos", _d), ("w_att", _d), ("w_rate", _d), ("crash_penalty", _d), ("cos_max_tilt", _d),
                ("max_distance", _d), ("threads", _lg), ("pool", _vp)]


_ENV_LIB: list = []


def env_library() -> ctypes.CDLL:
    """``runtime/csrc/env.c`` compiled (``-O3 -pthread``, cached) and bound; RuntimeError without a C compiler."""
    if _ENV_LIB:
        return _ENV_LIB[0]
    path = compile_library([CSRC / "env.c"], tag="env", extra_flags=("-pthread",))
    if path is None:
        raise RuntimeError("the reach environment needs a C compiler (set CC or install gcc)")
    lib = ctypes.CDLL(str(path))
    lib.amv_env_step.restype = ctypes.c_int
    lib.amv_env_step.argtypes = [ctypes.POINTER(_EnvJob)]
    lib.amv_env_pool_size.restype = ctypes.c_long
    lib.amv_env_pool_size.argtypes = []
    lib.amv_env_pool_start.restype = ctypes.c_int
    lib.amv_env_pool_start.argtypes = [ctypes.c_void_p, ctypes.c_int]
    lib.amv_env_pool_stop.restype = None
    lib.amv_env_pool_stop.argtypes = [ctypes.c_void_p]
    _ENV_LIB.append(lib)
    return lib


def _stop_pool(lib, buf) -> None:
    lib.amv_env_pool_stop(ctypes.addressof(buf))


class ReachVectorEnv(_VectorEnv):
    """``num_envs`` reach tasks of one generated model, stepped together in C.

    Parameters
    ----------
    num_envs : int
        Environments stepped per call.
    model : str or Path
        A bundled model name (``"pelican_2dof"``, ``"pelican_2dof_quadx"``, ``"borinot"``) or a generated
        model directory; its ``[scenario]`` gives the nominal goal, initial state, gains and control period.
    actuation : {"ideal", "rotors"}
        The plant: the commanded wrench held over the period, or the rotors' thrusts (docs/rotors.md).
    frame_skip : int
        Control periods per environment step (one period = the scenario's ``dt``).
    max_episode_steps : int
        Steps after which an episode is truncated.
    action_mode : {"reference", "wrench", "thrust"}
        ``"reference"``: the action (6) corrects the EE pose reference of the paper's controller,
        ``x_ed = goal + a * action_scale``.  ``"wrench"`` (4 + n): the commands of eq. (9), ``[fz, mx, my,
        mz, tau]``, each ``mid + a * half`` of its range (``fz`` in the ``[limits]`` thrust range, default
        [0, 2 m g]: a = 0 is hover; moments and torques within ``max_moment`` / ``max_joint_torque`` where
        ``[limits]`` sets none), the controller off; on the rotor plant they are allocated to the rotors as
        the controller's are.  ``"thrust"`` (NR + n, rotor plant only): each rotor's thrust in its
        ``[thrust_min, thrust_max]`` and the joint torques, the controller off.
    action_scale : float or array_like, shape (6,)
        The reference mode's correction of a full action (m for x, y, z; rad for yaw, pitch, roll).
    max_moment, max_joint_torque : float
        N m: the wrench and thrust modes' command of a full action where ``[limits]`` sets no bound.
    goal_range : float or array_like, shape (6,)
        Each reset draws the goal uniformly in ``nominal +- goal_range`` (m, rad).
    init_range : float or array_like, shape (6 + n,)
        Each reset draws the initial ``chi`` uniformly in ``chi0 +- init_range`` (m, rad; at rest).
    w_pos, w_att, w_rate : float
        Reward weights (docs/rl.md): ``-w_pos |e_p| - w_att |e_o| - w_rate |a - a_prev|^2``.
    crash_penalty : float
        Subtracted from the reward of a terminating step.
    max_tilt : float
        Terminate when the base tilt ``arccos(cos theta cos phi)`` exceeds it, rad.
    max_distance : float
        Terminate when ``|e_p|`` exceeds it, m.
    threads : int, optional
        Threads of the step (default: the CPU count from 256 environments on, else 1).  The results are the
        same bit for bit whatever the count.
    integrator : {"rk4", "euler", "semi_implicit_euler"}, optional
        The plant's integrator (default: the model's ``[scenario]``, RK4 for the bundled models).  RK4
        evaluates the forward dynamics four times per period, the Euler methods once.
    randomize : Randomization or mapping, optional
        Domain randomisation per environment and per reset (:class:`~amv_codegen.envs.randomize.Randomization`:
        payload, inertial parameters, wind, noise, delay, motor time constant; docs/rl.md), drawn from a
        generator seeded by :meth:`reset`'s seed.  None: every episode flies the nominal model and ``conditions``.
    conditions : Conditions or mapping, optional
        The real conditions every environment flies (as :func:`amv_codegen.sim.run`'s ``conditions``:
        wind, drag, sensing, motors, faults over the model's scenario), the base of the randomised ones.
    render_mode : {None, "rgb_array"}
        ``"rgb_array"``: :meth:`render` returns images of the vehicles (matplotlib Agg, no display).
    render_size : (int, int)
        ``(width, height)`` of a frame, pixels.
    render_envs : sequence of int
        The environments :meth:`render` draws (default the first).
    record_envs : sequence of int, optional
        The environments whose episodes are recorded (one row per step) for :meth:`write_replay`;
        default the first with ``render_mode="rgb_array"``, else none.

    Notes
    -----
    Per-environment run parameters reach the C step as they reach ``amv_batch_rollout``: the randomiser's
    ``params`` holds one packed parameter row per environment when it draws a payload or the inertial
    parameters of a ``--parametric-inertia`` model (``params_stride`` its width), else one shared row
    (stride 0: unpacked once per chunk of environments instead of once per environment); its
    ``scalar_ptrs`` / ``array_ptrs`` hold the addresses of each environment's conditions (NULL = none, the
    conditions' arrays indexed by the packed row's period ``k``).
    """

    metadata = {"autoreset_mode": _NEXT_STEP, "render_modes": ["rgb_array"]}

    def __init__(self, num_envs: int = 1, *, model="pelican_2dof", actuation: str = "ideal", frame_skip: int = 10,
                 max_episode_steps: int = 500, action_mode: str = "reference", action_scale=0.2,
                 max_moment: float = 1.0, max_joint_torque: float = 1.0,
                 goal_range=(0.3, 0.3, 0.3, 0.0, 0.0, 0.0),
                 init_range=0.0, w_pos: float = 1.0, w_att: float = 0.1, w_rate: float = 0.01,
                 crash_penalty: float = 10.0, max_tilt: float = math.radians(60.0), max_distance: float = 2.0,
                 threads: int | None = None, integrator: str | None = None, randomize=None, conditions=None,
                 render_mode: str | None = None, render_size=DEFAULT_SIZE, render_envs=(0,), record_envs=None):
        require_gymnasium()
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {', '.join(map(repr, ACTION_MODES))}, got {action_mode!r}")
        self.num_envs = N = _positive("num_envs", num_envs, integer=True)
        self.frame_skip = _positive("frame_skip", frame_skip, integer=True)
        self.max_episode_steps = _positive("max_episode_steps", max_episode_steps, integer=True)
        self.threads = _positive("threads", ((os.cpu_count() or 1) if N >= _MIN_THREADED else 1) if threads is None
                                 else threads, integer=True)
        self.w_pos, self.w_att, self.w_rate = (float(w) for w in (w_pos, w_att, w_rate))
        self.crash_penalty = float(crash_penalty)
        self.cos_max_tilt = math.cos(_positive("max_tilt", max_tilt))
        self.max_distance = _positive("max_distance", max_distance)
        self.action_mode = action_mode
        self.spec_run = spec = build_run_spec(model=model, actuation=actuation, integrator=integrator,
                                                  conditions=conditions)
        self.model = spec.model
        self.actuation = spec.actuation
        if action_mode == "thrust" and self.actuation != "rotors":
            raise ValueError(f"action_mode 'thrust' needs the rotor plant (actuation='rotors' on a model with "
                             f"[[rotor]] tables), got actuation {self.actuation!r}")
        self.control_period = spec.scenario.control_period
        self.loop = loop = load_loop(self.model)
        n = self.n_joints = int(self.model.n_joints)
        nq = self.nq = 6 + n
        self.action_scale = _ranges("action_scale", action_scale, 6)
        self.goal_range = _ranges("goal_range", goal_range, 6)
        self.init_range = _ranges("init_range", init_range, nq)
        self.goal_nominal = np.asarray(spec.target.x_ed, dtype=float).copy()
        self.chi_nominal = np.asarray(spec.chi0, dtype=float).copy()
        rotors = loop._generated_rotors or ()
        self.action_names = action_names(action_mode, n, len(rotors))
        # the commands of a full action: command = offset + scale * a (the reference mode: x_ed = goal + scale a)
        self.command_low, self.command_high = self._command_range(spec, rotors, _positive("max_moment", max_moment),
                                                                  _positive("max_joint_torque", max_joint_torque))
        ad = len(self.action_names)
        # (the reference mode's range is +-action_scale: offset 0, scale action_scale, exactly)
        offset = 0.5 * (self.command_low + self.command_high)
        scale = 0.5 * (self.command_high - self.command_low)

        params, config, sim0, _ = pack_spec(loop, spec)
        cfg = layouts.rollout_config_layout()
        config[cfg.offsets["n_periods"]] = _HORIZON  # an episode ends by the step's flags, never at this horizon
        # each environment's parameters and conditions (one shared row without randomisation)
        self.randomizer = dr = Randomizer(spec, loop, randomization_from(randomize), num_envs=N,
                                          n_periods=self.max_episode_steps * self.frame_skip + 1)
        self._dr_rng = np.random.default_rng()
        self._params = dr.params
        self._config = config
        self._sim0 = sim0  # the nominal initial row (the plant's own state at its start)
        lay = loop.sim_layout
        self._k_off = lay.offsets["k"]
        self._ctrl = slice(lay.offsets["gamma_r"], lay.size)  # controller state .. k
        self._sim = np.tile(sim0, (N, 1))
        self._next_sim = np.tile(sim0, (N, 1))  # the next episode's first row of an environment that ended
        tl = layouts.target_layout()
        self._target = np.tile(pack_target(Target(self.goal_nominal[:3], self.goal_nominal[3:])), (N, 1))
        self._x_ed = self._target[:, tl.offsets["x_ed"]:tl.offsets["x_ed"] + 6]  # a view: the flown reference
        self._goal = np.tile(self.goal_nominal, (N, 1))
        self._next_goal = self._goal.copy()
        self._status = np.zeros(N, dtype=np.intc)
        self._action_in = np.zeros((N, ad))
        self._prev_action = np.zeros((N, ad))  # the C replaces it by the step's clipped action
        self._command = np.zeros((N, ad))
        self._ee = np.zeros((N, 6))  # the EE pose [p_e; yaw, pitch, roll] of the state reached (the C's)
        nsc = loop._lib[names.c_prefix(self.model.name) + "env_sc_size"]
        nsc.restype = ctypes.c_long
        self._sc = np.zeros((N, nsc()))  # the sines and cosines of its angles, carried from step to step
        self._offset, self._scale = offset, scale
        self._steps = np.zeros(N, dtype=np.int64)
        self._autoreset = np.zeros(N, dtype=bool)
        self._restart = np.zeros(N, dtype=bool)  # the C's: not flown this call (an autoreset, or a reset)
        self._terminated = np.zeros(N, dtype=bool)
        self._truncated = np.zeros(N, dtype=bool)
        self._ended = np.zeros(N, dtype=bool)
        self._reward = np.zeros(N)
        self._obs = np.zeros((N, len(observation_names(n, self.action_names))))
        n_arr = len(layouts.CONDITIONS_ARRAYS)
        cond = dr.has_conditions  # every environment's conditions (the randomiser's pointers; NULL = none)
        self._lib = env_library()
        self._rng = np.random.default_rng()
        addr = lambda a: a.ctypes.data  # noqa: E731
        self._job = _EnvJob(
            ctypes.cast(loop._env_step, ctypes.c_void_p).value, N, addr(self._params), params.size, dr.params_stride,
            addr(config), addr(self._target), self._target.shape[1], tl.offsets["x_ed"], addr(self._sim),
            self._sim.shape[1], ctypes.addressof(dr.scalar_ptrs) if cond else None,
            ctypes.addressof(dr.array_ptrs) if cond else None, n_arr, nq, n,
            self.frame_skip, ACTION_MODES[action_mode], ad, addr(self._action_in), addr(self._prev_action),
            addr(self._command), addr(self._ee), addr(self._sc), self._sc.shape[1], addr(self._offset), addr(self._scale), addr(self._goal), addr(self._restart),
            addr(self._obs), self._obs.shape[1], addr(self._reward), addr(self._terminated), addr(self._truncated),
            addr(self._steps), self.max_episode_steps, addr(self._status), _STOP["paused"], _STOP["done"],
            _STOP["bad_argument"], self.w_pos, self.w_att, self.w_rate, self.crash_penalty, self.cos_max_tilt,
            self.max_distance, self.threads, None)
        self._pool = None
        if self.threads > 1:  # the helper threads wait in the pool between steps (stopped with the environment)
            self._pool = ctypes.create_string_buffer(self._lib.amv_env_pool_size())
            if self._lib.amv_env_pool_start(ctypes.addressof(self._pool), self.threads) < 1:
                raise RuntimeError("amv_env_pool_start failed")
            self._job.pool = ctypes.addressof(self._pool)
            self._finalizer = weakref.finalize(self, _stop_pool, self._lib, self._pool)
        self._job_ref = ctypes.byref(self._job)

        low = -np.ones(ad)
        self.single_action_space = spaces.Box(low, -low, dtype=np.float64)
        self.action_space = batch_space(self.single_action_space, N)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (self._obs.shape[1],), dtype=np.float64)
        self.observation_space = batch_space(self.single_observation_space, N)
        self.observation_names = observation_names(n, self.action_names)
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / (self.frame_skip * self.control_period)}
        self.render_envs = tuple(int(i) for i in render_envs)
        if any(not 0 <= i < N for i in self.render_envs):
            raise ValueError(f"render_envs must be environment indices in [0, {N}), got {render_envs!r}")
        self._renderer = Renderer(self.model.spec, render_size) if render_mode == "rgb_array" else None
        if record_envs is None:
            record_envs = (0,) if render_mode == "rgb_array" else ()
        self.recorder = EpisodeRecorder(record_envs, N) if len(record_envs) else None

    def _command_range(self, spec, rotors, max_moment: float, max_joint_torque: float):
        """``(low, high)`` of the wrench or thrust mode's commands (N, N m; the reference mode: its own)."""
        n = self.n_joints
        if self.action_mode == "reference":
            return -self.action_scale, self.action_scale
        lo, hi = IdealWrench().command_bounds(spec.config.limits, n)
        lo[1:4] = np.where(np.isfinite(lo[1:4]), lo[1:4], -max_moment)
        hi[1:4] = np.where(np.isfinite(hi[1:4]), hi[1:4], max_moment)
        lo[4:] = np.where(np.isfinite(lo[4:]), lo[4:], -max_joint_torque)
        hi[4:] = np.where(np.isfinite(hi[4:]), hi[4:], max_joint_torque)
        if not (np.isfinite(lo[0]) and np.isfinite(hi[0])):
            raise ValueError("action_mode 'wrench' needs a bounded thrust ([limits] thrust)")
        if self.action_mode == "wrench":
            return lo, hi
        f_lo = np.array([r.thrust_min for r in rotors], dtype=float)
        f_hi = np.array([r.thrust_max for r in rotors], dtype=float)
        return np.concatenate([f_lo, lo[4:]]), np.concatenate([f_hi, hi[4:]])

    # ------------------------------------------------------------------ C calls
    def _run(self) -> None:
        """One ``amv_env_step`` over every environment (the ones in ``self._restart``: observed, not flown)."""
        if self._lib.amv_env_step(self._job_ref) != 0:
            raise RuntimeError("the compiled environment step rejected its arguments (a bug)")

    def _observe(self) -> None:
        """The observation of every environment's current state into ``self._obs``, nothing flown."""
        np.copyto(self._restart, True)  # restarted environments are observed, not flown (their a_prev and steps kept)
        self._run()
        np.copyto(self._restart, False)

    # ------------------------------------------------------------------ episodes
    def _draw(self, mask: np.ndarray) -> None:
        """Draw the next episode's goal and first sim row of the environments in ``mask`` (from ``self._rng``)."""
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            return
        m = idx.size
        self.randomizer.draw(idx, self._dr_rng)  # the episode's payload, inertia, wind, noise, delay
        self._next_goal[idx] = self.goal_nominal + self._rng.uniform(-1.0, 1.0, (m, 6)) * self.goal_range
        chi = self.chi_nominal + self._rng.uniform(-1.0, 1.0, (m, self.nq)) * self.init_range
        rows = self._next_sim[idx]
        rows[:] = self._sim0
        rows[:, :self.nq] = chi
        params, own = self.randomizer.next_params, self.randomizer.params_stride
        for j, i in enumerate(idx):  # the controller's reset at the drawn state (C: its one definition); resets only
            rows[j, self._ctrl.start:self._k_off] = self.loop.ctrl_reset(params[i if own else 0], chi[j])
        self._next_sim[idx] = rows

    def _start(self, mask: np.ndarray) -> None:
        """Begin the drawn episodes of the environments in ``mask``."""
        self._sim[mask] = self._next_sim[mask]
        self.randomizer.start(mask)
        self._goal[mask] = self._next_goal[mask]
        self._x_ed[mask] = self._goal[mask]
        self._prev_action[mask] = 0.0
        self._steps[mask] = 0

    def reset(self, *, seed=None, options=None):
        """Start a new episode in every environment (or in those of ``options["reset_mask"]``).

        Parameters
        ----------
        seed : int or sequence of int, optional
            Seeds the environments' ``numpy.random.Generator`` (goals and initial states are drawn
            from it, environment 0 first) and the randomisation's (a stream spawned from the same seed);
            None keeps the current generators.
        options : dict, optional
            ``{"reset_mask": m}`` (bool array, shape (num_envs,)): start a new episode in the environments
            of ``m`` only (Gymnasium's partial reset; an environment that ended at the last step starts the
            episode its autoreset would have, drawn when it ended); the others keep their state.

        Returns
        -------
        obs : numpy.ndarray, shape (num_envs, 15 + 2n + action size)
            Every environment's (the ones not reset: their current state's).
        info : dict
        """
        mask = self._reset_mask(options)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            # the randomisation's own stream: the goals are the same with or without it
            self._dr_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
            self._draw(mask)
        else:  # the ended environments keep the episode drawn when they ended
            self._draw(mask & ~self._autoreset)
        self._start(mask)
        self._autoreset[mask] = False
        self._observe()
        if self.recorder is not None:
            self.recorder.on_reset(self, mask)
        return self._obs.copy(), {}

    def _reset_mask(self, options) -> np.ndarray | None:
        """``options["reset_mask"]`` checked (None: reset every environment)."""
        if not options or options.get("reset_mask") is None:
            return None
        m = options["reset_mask"]
        if not isinstance(m, np.ndarray) or m.dtype != np.bool_ or m.shape != (self.num_envs,):
            raise ValueError(f"options['reset_mask'] must be a bool numpy array of shape ({self.num_envs},), got "
                             f"{getattr(m, 'dtype', type(m).__name__)} {getattr(m, 'shape', '')}")
        return m.copy()

    def step(self, actions):
        """Advance every environment ``frame_skip`` control periods (one C call), autoresetting the ones
        that ended at the previous step (Gymnasium's next-step autoreset: their returned observation is
        the new episode's first, with reward 0 and neither flag set).

        Parameters
        ----------
        actions : array_like, shape (num_envs, action size)
            Normalised actions (:attr:`action_names`), clipped to [-1, 1].

        Returns
        -------
        obs : numpy.ndarray, shape (num_envs, 15 + 2n + action size)
        reward : numpy.ndarray, shape (num_envs,)
        terminated, truncated : numpy.ndarray of bool, shape (num_envs,)
        info : dict
            Empty.
        """
        np.copyto(self._action_in, actions)
        restart = self._autoreset
        if restart.any():  # the ended environments begin the episode drawn when they ended
            self._start(restart)
        np.copyto(self._restart, restart)
        self._run()
        np.logical_or(self._terminated, self._truncated, out=self._ended)
        if self._ended.any():
            self._draw(self._ended)
        if self.recorder is not None:  # the recorded environments' rows (render.py)
            self.recorder.on_step(self, restart, self._terminated, self._truncated)
        np.copyto(self._autoreset, self._ended)
        return self._obs.copy(), self._reward.copy(), self._terminated.copy(), self._truncated.copy(), {}

    # ------------------------------------------------------------------ inspection
    def states(self) -> tuple[np.ndarray, np.ndarray]:
        """``(chi, dchi)`` of every environment, shape (num_envs, 6 + n) each (copies; m, rad, m/s, rad/s)."""
        return self._sim[:, :self.nq].copy(), self._sim[:, self.nq:2 * self.nq].copy()

    @property
    def goals(self) -> np.ndarray:
        """The episodes' goals ``[x, y, z, yaw, pitch, roll]``, shape (num_envs, 6) (a copy; m, rad)."""
        return self._goal.copy()

    @property
    def commands(self) -> np.ndarray:
        """The wrench or thrust mode's commands of the last step, shape (num_envs, action size) (a copy; N, N m)."""
        return self._command.copy()

    def render(self):
        """The frames of the environments in ``render_envs``: a tuple of (H, W, 3) uint8 images (None
        without ``render_mode="rgb_array"``)."""
        if self._renderer is None:
            return None
        return tuple(self.render_env(i) for i in self.render_envs)

    def render_env(self, i: int) -> np.ndarray:
        """The (H, W, 3) uint8 image of environment ``i`` (needs ``render_mode="rgb_array"``)."""
        if self._renderer is None:
            raise ValueError("render_env needs render_mode='rgb_array'")
        i = int(i)
        return self._renderer.frame(self._sim[i, :self.nq], self._goal[i],
                                    title=f"env {i}, t = {self._sim[i, self._k_off] * self.control_period:.2f} s")

    def write_replay(self, path, env_index: int = 0):
        """Write the replay page (``replay.html``, :mod:`amv_codegen.replay`) of environment ``env_index``'s
        last finished episode (the one in progress when none has finished); it must be in ``record_envs``.

        Returns
        -------
        Path
        """
        return write_episode_replay(self, path, env_index)

    @property
    def randomization_draws(self) -> dict:
        """The current episodes' drawn values (copies): ``payload_mass`` (num_envs,) kg, ``payload_com``
        (num_envs, 3) m, ``inertial`` (num_envs, ni) or None, ``wind`` (num_envs, 3) m/s mean,
        ``wind_turbulence`` (num_envs,) m/s, ``noise`` {channel: (num_envs,)} std, ``delay`` (num_envs,)
        periods, ``motor_time_constant`` (num_envs,) s (zeros where not randomised)."""
        d = self.randomizer.draws
        return {k: (None if v is None else {c: a.copy() for c, a in v.items()} if isinstance(v, dict) else v.copy())
                for k, v in d.items()}

    def episode_model(self, i: int):
        """The model environment ``i``'s episode flies (its drawn payload and inertial parameters)."""
        return self.randomizer.models[int(i)]

    def episode_conditions(self, i: int):
        """The conditions environment ``i``'s episode flies (:class:`~amv_codegen.spec.conditions.Conditions`: its
        drawn wind, noise, delay and motor time constant)."""
        return self.randomizer.conditions(int(i))

    def close_extras(self, **kwargs) -> None:
        if self._pool is not None:
            self._finalizer()
            self._pool = None
            self._job.pool = None


class ReachEnv(_Env):
    """One reach task (a one-environment :class:`ReachVectorEnv`; same keyword arguments but ``num_envs``).

    After a terminated or truncated step, call :meth:`reset` (Gymnasium's single-environment contract).
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, **kwargs):
        self.vector = ReachVectorEnv(1, **kwargs)
        self.render_mode = self.vector.render_mode
        self.metadata = {**type(self).metadata, "render_fps": self.vector.metadata["render_fps"]}
        self.action_space = self.vector.single_action_space
        self.observation_space = self.vector.single_observation_space

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        obs, info = self.vector.reset(seed=seed, options=options)
        return obs[0], info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.vector.step(np.asarray(action, dtype=float).reshape(1, -1))
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), info

    def render(self):
        """The (H, W, 3) uint8 image of the vehicle (``render_mode="rgb_array"``), else None."""
        frames = self.vector.render()
        return None if frames is None else frames[0]

    def write_replay(self, path):
        """The replay page of the last finished episode (see :meth:`ReachVectorEnv.write_replay`)."""
        return self.vector.write_replay(path, 0)
