"""The reach task as a Gymnasium vector environment stepped in compiled C (docs/rl.md).

:class:`ReachVectorEnv` flies ``num_envs`` copies of one generated model under the paper's hierarchical
controller (eq. (10)-(15), ``amv_<model>_rollout_packed``).  The policy acts in the ``"reference"`` mode:
its action is a bounded correction of the end-effector pose reference, ``x_ed = x_goal + a * action_scale``
(``a`` in [-1, 1]^6, ``[x, y, z, yaw, pitch, roll]``, m and rad), held for ``frame_skip`` control periods
while the controller runs inside C at the control rate.  One :meth:`~ReachVectorEnv.step` is two calls of
the batch runner (``runtime/csrc/batch.c``, all environments over threads): the ``frame_skip`` periods of
every environment, continuing its packed sim row in place, then a zero-advance probe on a copy of those rows
that writes the end-effector pose of the new state (the rollout logs a period's row before integrating it,
and a run of one period stops before its integration).  Every buffer is allocated once, in ``__init__``.

:class:`ReachEnv` is the single environment (a one-environment vector), for ``gymnasium.make``.
"""

from __future__ import annotations

import ctypes
import math
import os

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

from amv_codegen.contract import layouts
from amv_codegen.envs.randomize import Randomizer, randomization_from
from amv_codegen.envs.render import DEFAULT_SIZE, EpisodeRecorder, Renderer, write_episode_replay
from amv_codegen.laws.hierarchy import Target
from amv_codegen.runtime.loop import load_loop, pack_target
from amv_codegen.sim.batch import batch_library
from amv_codegen.sim.compiled_loop import pack_spec
from amv_codegen.sim.runspec import build_run_spec

__all__ = ["ReachVectorEnv", "ReachEnv", "observation_names", "require_gymnasium", "ACTION_NAMES"]

#: The action's entries (the EE pose reference correction, normalised to [-1, 1]).
ACTION_NAMES = ("dx", "dy", "dz", "dyaw", "dpitch", "droll")

#: Periods the rollout may run in one episode: larger than any episode (the config's horizon).
_HORIZON = 2.0**52

#: Fewest environments stepped over more than one thread by default.
_MIN_THREADED = 256

#: Stop codes after which an environment is terminated (everything but done/paused; bad_argument raises).
_STOP = {name: code for name, code, _ in layouts.STOP_REASONS}


def observation_names(n_joints: int) -> list[str]:
    """The names of the observation's entries, in order (docs/rl.md).

    ``e_p`` (3, m: goal position - EE position), ``e_o`` (3, rad: goal ZYX angles - EE ZYX angles, each
    wrapped to (-pi, pi]), ``v_b`` (3, m/s: base velocity, world frame), ``eta_b`` (3, rad: base yaw,
    pitch, roll), ``deta_b`` (3, rad/s: their rates), ``q`` (n, rad), ``dq`` (n, rad/s), ``a_prev`` (6: the
    previous action, normalised).
    """
    n = int(n_joints)
    return ([f"e_p_{c}" for c in "xyz"] + [f"e_o_{c}" for c in ("yaw", "pitch", "roll")]
            + [f"v_b_{c}" for c in "xyz"] + ["psi", "theta", "phi"] + ["dpsi", "dtheta", "dphi"]
            + [f"q{i + 1}" for i in range(n)] + [f"dq{i + 1}" for i in range(n)]
            + [f"a_prev_{a}" for a in ACTION_NAMES])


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
    action_mode : {"reference"}
        ``"reference"``: the action corrects the EE pose reference of the paper's controller.
    action_scale : float or array_like, shape (6,)
        The correction of a full action (m for x, y, z; rad for yaw, pitch, roll).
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
        Threads of the batch runner (default: the CPU count from 256 environments on, else 1).
    randomize : Randomization or mapping, optional
        Domain randomisation per environment and per reset (:class:`~amv_codegen.envs.randomize.Randomization`:
        payload, inertial parameters, wind, noise, delay; docs/rl.md), drawn from a generator seeded by
        :meth:`reset`'s seed.  None: every episode flies the nominal model and ``conditions``.
    conditions : Conditions or mapping, optional
        The real conditions every environment flies (as :func:`amv_codegen.sim.run`'s ``conditions``:
        wind, drag, sensing, faults over the model's scenario), the base of the randomised ones.
    render_mode : {None, "rgb_array"}
        ``"rgb_array"``: :meth:`render` returns images of the vehicles (matplotlib Agg, no display).
    render_size : (int, int)
        ``(width, height)`` of a frame, pixels.
    render_envs : sequence of int
        The environments :meth:`render` draws (default the first).
    record_envs : sequence of int, optional
        The environments whose episodes are recorded (one row per step) for :meth:`write_replay`;
        default the first with ``render_mode="rgb_array"``, else none.
    """

    metadata = {"autoreset_mode": _NEXT_STEP, "render_modes": ["rgb_array"]}

    def __init__(self, num_envs: int = 1, *, model="pelican_2dof", actuation: str = "ideal", frame_skip: int = 10,
                 max_episode_steps: int = 500, action_mode: str = "reference", action_scale=0.2, goal_range=(0.3, 0.3, 0.3, 0.0, 0.0, 0.0),
                 init_range=0.0, w_pos: float = 1.0, w_att: float = 0.1, w_rate: float = 0.01,
                 crash_penalty: float = 10.0, max_tilt: float = math.radians(60.0), max_distance: float = 2.0,
                 threads: int | None = None, randomize=None, conditions=None, render_mode: str | None = None,
                 render_size=DEFAULT_SIZE, render_envs=(0,), record_envs=None):
        require_gymnasium()
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if action_mode != "reference":
            raise ValueError(f"action_mode must be 'reference' (the only mode so far), got {action_mode!r}")
        self.num_envs = N = _positive("num_envs", num_envs, integer=True)
        self.frame_skip = _positive("frame_skip", frame_skip, integer=True)
        self.max_episode_steps = _positive("max_episode_steps", max_episode_steps, integer=True)
        # a thread's start and join cost about what 100 environments' periods do: small batches stay on one
        self.threads = _positive("threads", ((os.cpu_count() or 1) if N >= _MIN_THREADED else 1) if threads is None
                                 else threads, integer=True)
        self.w_pos, self.w_att, self.w_rate = (float(w) for w in (w_pos, w_att, w_rate))
        self.crash_penalty = float(crash_penalty)
        self.cos_max_tilt = math.cos(_positive("max_tilt", max_tilt))
        self.max_distance = _positive("max_distance", max_distance)
        self.action_mode = action_mode
        self.spec_run = spec = build_run_spec(model=model, actuation=actuation, conditions=conditions)
        self.model = spec.model
        self.actuation = spec.actuation
        self.control_period = spec.scenario.control_period
        self.loop = loop = load_loop(self.model)
        n = self.n_joints = int(self.model.n_joints)
        nq = self.nq = 6 + n
        self.action_scale = _ranges("action_scale", action_scale, 6)
        self.goal_range = _ranges("goal_range", goal_range, 6)
        self.init_range = _ranges("init_range", init_range, nq)
        self.goal_nominal = np.asarray(spec.target.x_ed, dtype=float).copy()
        self.chi_nominal = np.asarray(spec.chi0, dtype=float).copy()

        params, config, sim0, _ = pack_spec(loop, spec)
        cfg = layouts.rollout_config_layout()
        config[cfg.offsets["n_periods"]] = _HORIZON  # an episode ends in Python, never at the rollout's horizon
        probe = config.copy()
        probe[cfg.offsets["n_periods"]] = 1.0  # one period, stopped after its row, before its integration
        # each environment's parameters and conditions (one shared row without randomisation)
        self.randomizer = Randomizer(spec, loop, randomization_from(randomize), num_envs=N,
                                     n_periods=self.max_episode_steps * self.frame_skip + 1)
        self._dr_rng = np.random.default_rng()
        self._params, self._config, self._probe_config = self.randomizer.params, config, probe
        self._sim0 = sim0  # the nominal initial row (the plant's own state at its start)
        lay = loop.sim_layout
        self._k_off = lay.offsets["k"]
        self._ctrl = slice(lay.offsets["gamma_r"], lay.size)  # controller state .. k
        width = sim0.size
        # the C buffers, one row per environment
        self._sim = np.tile(sim0, (N, 1))
        self._probe_sim = np.empty_like(self._sim)
        self._next_sim = np.tile(sim0, (N, 1))  # the next episode's first row of an environment that ended
        tl = layouts.target_layout()
        self._target = np.tile(pack_target(Target(self.goal_nominal[:3], self.goal_nominal[3:])), (N, 1))
        self._x_ed = self._target[:, tl.offsets["x_ed"]:tl.offsets["x_ed"] + 6]  # a view: the flown reference
        self._goal = np.tile(self.goal_nominal, (N, 1))
        self._next_goal = self._goal.copy()
        self._status = np.zeros(N, dtype=np.intc)
        self._probe_status = np.zeros(N, dtype=np.intc)
        self._ee = np.zeros((N, 6))  # ee_pos (3), ee_euler (3) of the current state, from the probe
        self._action = np.zeros((N, 6))
        self._prev_action = np.zeros((N, 6))
        self._steps = np.zeros(N, dtype=np.int64)
        self._autoreset = np.zeros(N, dtype=bool)
        self._terminated = np.zeros(N, dtype=bool)
        self._truncated = np.zeros(N, dtype=bool)
        self._reward = np.zeros(N)
        self._tmp = np.zeros((N, 6))
        self._e_p_norm = np.zeros(N)
        self._obs = np.zeros((N, len(observation_names(n))))
        # the log pointers: the main call logs nothing (NULL pointers shared by every environment, the
        # capacity past any k); the probe writes row 0 of its ee_pos and ee_euler into self._ee
        count = loop.log_count
        self._no_log = (ctypes.c_void_p * count)()
        self._probe_log = (ctypes.c_void_p * (N * count))()
        i_pos = [f.name for f in layouts.LOG_FIELDS].index("ee_pos")
        i_eul = [f.name for f in layouts.LOG_FIELDS].index("ee_euler")
        base, stride = self._ee.ctypes.data, self._ee.strides[0]
        for i in range(N):
            self._probe_log[i * count + i_pos] = base + i * stride
            self._probe_log[i * count + i_eul] = base + i * stride + 3 * 8
        self._count = count
        self._lib = batch_library()
        self._fn = ctypes.cast(loop._rollout, ctypes.c_void_p).value
        self._width = width
        self._rng = np.random.default_rng()
        # the buffers' addresses, taken once (they are never reallocated)
        self._addr = {name: getattr(self, "_" + name).ctypes.data for name in
                      ("params", "config", "probe_config", "target", "sim", "probe_sim", "status", "probe_status")}

        self.single_action_space = spaces.Box(-1.0, 1.0, (6,), dtype=np.float64)
        self.action_space = batch_space(self.single_action_space, N)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (self._obs.shape[1],), dtype=np.float64)
        self.observation_space = batch_space(self.single_observation_space, N)
        self.observation_names = observation_names(n)
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / (self.frame_skip * self.control_period)}
        self.render_envs = tuple(int(i) for i in render_envs)
        if any(not 0 <= i < N for i in self.render_envs):
            raise ValueError(f"render_envs must be environment indices in [0, {N}), got {render_envs!r}")
        self._renderer = Renderer(self.model.spec, render_size) if render_mode == "rgb_array" else None
        if record_envs is None:
            record_envs = (0,) if render_mode == "rgb_array" else ()
        self.recorder = EpisodeRecorder(record_envs, N) if len(record_envs) else None

    # ------------------------------------------------------------------ C calls
    def _batch(self, sim: int, config: int, logs, log_count: int, capacity: int, rows: int, status: int,
               conditions: bool = True) -> None:
        """One ``amv_batch_rollout`` over every environment (``sim``, ``config``, ``status``: buffer addresses;
        ``conditions``: with each environment's conditions, if any)."""
        dr = self.randomizer
        cond = conditions and dr.has_conditions
        used = self._lib.amv_batch_rollout(
            self._fn, self.num_envs, self.threads, self._addr["params"], self._params.shape[1], dr.params_stride,
            config, 0, self._addr["target"], self._target.shape[1], None, None, dr.scalar_ptrs if cond else None,
            dr.array_ptrs if cond else None, len(layouts.CONDITIONS_ARRAYS) if cond else 0, sim, self._width, rows,
            logs, log_count, capacity, status)
        if used < 1:
            raise RuntimeError("amv_batch_rollout rejected its arguments (a bug)")

    def _probe(self) -> None:
        """The EE pose of every environment's current state into ``self._ee`` (the sim rows unchanged)."""
        np.copyto(self._probe_sim, self._sim)
        self._probe_sim[:, self._k_off] = 0.0
        a = self._addr
        # without conditions: the true state's EE pose, and a delay's ring left to the episode
        self._batch(a["probe_sim"], a["probe_config"], self._probe_log, self._count, 1, 1, a["probe_status"],
                    conditions=False)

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
        params = self.randomizer.next_params
        for j in range(m):  # the controller's reset at the drawn state (C: its one definition); resets only
            p = params[idx[j] if self.randomizer.params_stride else 0]
            rows[j, self._ctrl.start:self._k_off] = self.loop.ctrl_reset(p, chi[j])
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
        """Start a new episode in every environment.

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
        obs : numpy.ndarray, shape (num_envs, 21 + 2n)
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
        self._probe()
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
        actions : array_like, shape (num_envs, 6)
            Normalised EE pose reference corrections, clipped to [-1, 1].

        Returns
        -------
        obs : numpy.ndarray, shape (num_envs, 21 + 2n)
        reward : numpy.ndarray, shape (num_envs,)
        terminated, truncated : numpy.ndarray of bool, shape (num_envs,)
        info : dict
            Empty.
        """
        np.clip(actions, -1.0, 1.0, out=self._action)
        np.multiply(self._action, self.action_scale, out=self._tmp)
        np.add(self._goal, self._tmp, out=self._x_ed)
        restart = self._autoreset
        if restart.any():  # valid rows to fly (their result is replaced below)
            self._start(restart)
        a = self._addr
        self._batch(a["sim"], a["config"], self._no_log, 0, 1 << 62, self.frame_skip, a["status"])
        if np.any((self._status == _STOP["bad_argument"]) & ~restart):
            raise RuntimeError("the compiled closed loop stopped on a bad argument (a bug)")
        if restart.any():
            self._start(restart)
            self._action[restart] = 0.0
        self._probe()
        self._steps += 1
        self._steps[restart] = 0  # the autoreset step returns the new episode's reset observation: its step 0
        self._observe()
        # the reward of this step (eq.-free task terms, docs/rl.md)
        o = self._obs
        np.subtract(self._action, self._prev_action, out=self._tmp)
        rate = np.einsum("ij,ij->i", self._tmp, self._tmp)
        e_o = np.sqrt(np.einsum("ij,ij->i", o[:, 3:6], o[:, 3:6]))
        np.multiply(self._e_p_norm, -self.w_pos, out=self._reward)
        self._reward -= self.w_att * e_o + self.w_rate * rate
        # termination: the C stopped (tilt of 90 deg, bounds, a non-finite value, a refused input), the
        # tilt or the EE distance above their bounds
        st = self._status
        tilt_cos = np.cos(o[:, 10]) * np.cos(o[:, 11])
        np.logical_and(st != _STOP["paused"], st != _STOP["done"], out=self._terminated)
        self._terminated |= (tilt_cos < self.cos_max_tilt) | (self._e_p_norm > self.max_distance)
        self._terminated |= ~np.isfinite(self._reward)
        np.greater_equal(self._steps, self.max_episode_steps, out=self._truncated)
        self._truncated &= ~self._terminated
        self._reward[self._terminated] -= self.crash_penalty
        if not np.isfinite(self._reward).all():
            np.nan_to_num(self._reward, copy=False, nan=-self.crash_penalty, posinf=0.0, neginf=-self.crash_penalty)
        self._reward[restart] = 0.0
        self._terminated[restart] = False
        self._truncated[restart] = False
        np.copyto(self._prev_action, self._action)
        ended = self._terminated | self._truncated
        self._draw(ended)
        if self.recorder is not None:  # the recorded environments' rows (render.py)
            self.recorder.on_step(self, restart, self._terminated, self._truncated)
        self._autoreset = ended
        return self._obs.copy(), self._reward.copy(), self._terminated.copy(), self._truncated.copy(), {}

    def _observe(self) -> None:
        """The observation of every environment into ``self._obs`` (layout: :func:`observation_names`)."""
        o, s, n, nq = self._obs, self._sim, self.n_joints, self.nq
        np.subtract(self._goal[:, :3], self._ee[:, :3], out=o[:, 0:3])
        np.subtract(self._goal[:, 3:], self._ee[:, 3:], out=o[:, 3:6])
        o[:, 3:6] = np.mod(o[:, 3:6] + np.pi, 2.0 * np.pi) - np.pi  # wrapped to [-pi, pi)
        o[:, 6:9] = s[:, nq:nq + 3]
        o[:, 9:12] = s[:, 3:6]
        o[:, 12:15] = s[:, nq + 3:nq + 6]
        o[:, 15:15 + n] = s[:, 6:nq]
        o[:, 15 + n:15 + 2 * n] = s[:, nq + 6:2 * nq]
        o[:, 15 + 2 * n:] = self._prev_action
        # a diverged state (NaN) ends its episode; its observation stays in the space
        np.sqrt(np.einsum("ij,ij->i", o[:, 0:3], o[:, 0:3]), out=self._e_p_norm)
        if not np.isfinite(o).all():
            np.nan_to_num(o, copy=False, nan=0.0, posinf=0.0, neginf=0.0)

    # ------------------------------------------------------------------ inspection
    def states(self) -> tuple[np.ndarray, np.ndarray]:
        """``(chi, dchi)`` of every environment, shape (num_envs, 6 + n) each (copies; m, rad, m/s, rad/s)."""
        return self._sim[:, :self.nq].copy(), self._sim[:, self.nq:2 * self.nq].copy()

    @property
    def goals(self) -> np.ndarray:
        """The episodes' goals ``[x, y, z, yaw, pitch, roll]``, shape (num_envs, 6) (a copy; m, rad)."""
        return self._goal.copy()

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
        periods (zeros where not randomised)."""
        d = self.randomizer.draws
        return {k: (None if v is None else {c: a.copy() for c, a in v.items()} if isinstance(v, dict) else v.copy())
                for k, v in d.items()}

    def episode_model(self, i: int):
        """The model environment ``i``'s episode flies (its drawn payload and inertial parameters)."""
        return self.randomizer.models[int(i)]

    def episode_conditions(self, i: int):
        """The conditions environment ``i``'s episode flies (:class:`~amv_codegen.spec.conditions.Conditions`)."""
        return self.randomizer.conditions(int(i))

    def close_extras(self, **kwargs) -> None:
        pass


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
        obs, reward, terminated, truncated, info = self.vector.step(np.asarray(action, dtype=float).reshape(1, 6))
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), info

    def render(self):
        """The (H, W, 3) uint8 image of the vehicle (``render_mode="rgb_array"``), else None."""
        frames = self.vector.render()
        return None if frames is None else frames[0]

    def write_replay(self, path):
        """The replay page of the last finished episode (see :meth:`ReachVectorEnv.write_replay`)."""
        return self.vector.write_replay(path, 0)
