"""Domain randomisation of the reach environments, per environment and per reset (docs/rl.md).

:class:`Randomization` says what each episode draws: a payload (mass, centre of mass), the inertial
parameters of a model derived with ``--parametric-inertia`` (relative spreads), the wind (mean speed
and heading, Dryden turbulence), the sensing noise, the measurement delay, the motor time constant of
the rotor plant.  Every range is validated
when it is made (a physical range, one :class:`~amv_codegen.spec.config.ConfigError` line naming the
field and the value); a mapping of the same keys is accepted at the environment's edge
(:func:`randomization_from`).

The draws reach the C step as they reach ``amv_batch_rollout`` in :func:`amv_codegen.sim.run_batch`:
each environment owns its row of packed parameters (``pack_params`` of ``Model.with_payload`` /
``Model.with_inertial``: the payload and inertial parameters, which plant and controller share) and
its conditions arrays (:func:`amv_codegen.sim.conditions.prepare` of its drawn
:class:`~amv_codegen.spec.conditions.Conditions`, a Dryden wind seed and a sensing seed drawn too).
:class:`Randomizer` holds them, draws the next episode's for the environments that reset (from one
``numpy.random.Generator`` seeded from the environment's seed) and starts them.

The motor time constant is a condition, ``Conditions.motor`` (``[motor] time_constant``): the rotor
plant's C takes it from the conditions' scalars in place of the ``[[rotor]]`` tables' compiled
``1 / time_constant``, so a drawn one reaches the C step through the environment's conditions, as the
wind and the noise do (the controller is not told: it never models the motor lag).
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass, field, replace
from typing import Mapping

import numpy as np

from amv_codegen.contract import layouts
from amv_codegen.runtime.loop import pack_params
from amv_codegen.sim.conditions import prepare
from amv_codegen.spec.conditions import SENSING_CHANNELS, Conditions, Motor, Wind
from amv_codegen.spec.config import ConfigError

__all__ = ["Randomization", "randomization_from", "Randomizer", "MAX_WIND_SPEED", "MAX_TURBULENCE",
           "MAX_INERTIAL_SPREAD", "MAX_PAYLOAD_COM", "MAX_DELAY", "MAX_MOTOR_TIME_CONSTANT", "MAX_CONDITIONS_BYTES"]

_SRC = "<arguments>"
#: Largest mean wind drawn, m/s (a strong gale: beyond it no multirotor of this size flies).
MAX_WIND_SPEED = 30.0
#: Largest Dryden intensity drawn, m/s (MIL-F-8785C's severe turbulence at low altitude is about 7 m/s).
MAX_TURBULENCE = 10.0
#: Largest relative spread of an inertial parameter (each stays positive and physical).
MAX_INERTIAL_SPREAD = 0.5
#: Largest payload CoM offset drawn from the EE origin, m per axis.
MAX_PAYLOAD_COM = 1.0
#: Largest measurement delay drawn, control periods.
MAX_DELAY = 1000
#: Largest motor time constant drawn, s (a multirotor's motors answer in tens of milliseconds).
MAX_MOTOR_TIME_CONSTANT = 0.5
#: Most bytes the environments' conditions arrays (current and next episodes) may take.
MAX_CONDITIONS_BYTES = 2 * 2**30

_CHANNELS = tuple(c for c, _, _ in SENSING_CHANNELS)


def _range(name: str, v, *, lo: float, hi: float, integer: bool = False) -> tuple | None:
    """``(low, high)`` with ``lo <= low <= high <= hi``; a single number is ``(v, v)``."""
    if v is None:
        return None
    vals = [v, v] if np.ndim(v) == 0 else list(np.asarray(v, dtype=object).reshape(-1))
    ok = len(vals) == 2 and all(isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)
                               and math.isfinite(float(x)) for x in vals)
    if ok and integer:
        ok = all(float(x).is_integer() for x in vals)
    if not ok or not lo <= float(vals[0]) <= float(vals[1]) <= hi:
        kind = "integers" if integer else "numbers"
        raise ConfigError(_SRC, f"randomize.{name}", v, f"expected [low, high], {kind} with {lo:g} <= low <= high <= {hi:g}")
    return (int(vals[0]), int(vals[1])) if integer else (float(vals[0]), float(vals[1]))


@dataclass(frozen=True)
class Randomization:
    """What each episode of each environment draws (uniformly; None or 0: not randomised).

    Attributes
    ----------
    payload_mass : (float, float) or None
        kg, ``[low, high]``, ``0 <= low <= high``: a point mass at the end effector (``Model.with_payload``;
        the controller's model carries it too, as ``run_batch``'s payloads).  The environment refuses a
        ``high`` above the vehicle's own mass.
    payload_com : (float, float, float)
        m, half-widths per axis of the payload's CoM in the end-effector frame, each in
        ``[0, MAX_PAYLOAD_COM]``: the CoM is drawn in ``+- payload_com`` (needs ``payload_mass``).
    inertial_spread : float
        Relative, in ``[0, MAX_INERTIAL_SPREAD]``: for each body of a ``--parametric-inertia`` model the
        mass, each CoM coordinate and the whole inertia tensor about the CoM are scaled by their own
        factor drawn in ``1 +- inertial_spread`` (one factor for the tensor keeps it a rigid body's).
    wind_speed : (float, float) or None
        m/s, ``[low, high]`` within ``[0, MAX_WIND_SPEED]``: a horizontal mean wind with a heading drawn
        in ``[0, 2 pi)``.  The wind acts through the drag: the environment needs ``conditions`` with a
        ``[drag]``.
    wind_turbulence : (float, float) or None
        m/s, ``[low, high]`` within ``[0, MAX_TURBULENCE]``: the Dryden intensity on the three axes
        (a seed drawn too); needs ``wind_speed`` with ``low > 0`` (the turbulence passes at the mean
        wind's speed).
    noise : mapping
        ``{channel: [low, high]}`` standard deviations of the ``[sensing]`` channels (``position``,
        ``attitude``, ``joint``, ``velocity``, ``angular_rate``, ``joint_rate``; each >= 0, the same on
        every axis), a sensing seed drawn too.
    delay : (int, int) or None
        Control periods, ``[low, high]`` within ``[0, MAX_DELAY]``, inclusive.
    motor_time_constant : (float, float) or None
        s, ``[low, high]`` within ``[0, MAX_MOTOR_TIME_CONSTANT]``: the rotor plant's motor time constant,
        one value for every rotor (``Conditions.motor``, in place of the ``[[rotor]]`` tables'; 0: no lag).
        The environment needs ``actuation="rotors"``.
    """

    payload_mass: tuple | None = None
    payload_com: tuple = (0.0, 0.0, 0.0)
    inertial_spread: float = 0.0
    wind_speed: tuple | None = None
    wind_turbulence: tuple | None = None
    noise: Mapping = field(default_factory=dict)
    delay: tuple | None = None
    motor_time_constant: tuple | None = None

    def __post_init__(self):
        put = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        put("payload_mass", _range("payload_mass", self.payload_mass, lo=0.0, hi=math.inf))
        com = np.broadcast_to(np.asarray(self.payload_com, dtype=float), (3,)) if np.ndim(self.payload_com) < 2 else None
        if com is None or not np.all(np.isfinite(com)) or np.any(com < 0) or np.any(com > MAX_PAYLOAD_COM):
            raise ConfigError(_SRC, "randomize.payload_com", self.payload_com,
                              f"expected 1 or 3 half-widths in [0, {MAX_PAYLOAD_COM:g}] m")
        put("payload_com", tuple(float(c) for c in com))
        if any(self.payload_com) and self.payload_mass is None:
            raise ConfigError(_SRC, "randomize.payload_com", list(self.payload_com), "a payload CoM needs payload_mass")
        s = self.inertial_spread
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not 0.0 <= s <= MAX_INERTIAL_SPREAD:
            raise ConfigError(_SRC, "randomize.inertial_spread", s,
                              f"expected a relative spread in [0, {MAX_INERTIAL_SPREAD:g}]")
        put("inertial_spread", float(s))
        put("wind_speed", _range("wind_speed", self.wind_speed, lo=0.0, hi=MAX_WIND_SPEED))
        put("wind_turbulence", _range("wind_turbulence", self.wind_turbulence, lo=0.0, hi=MAX_TURBULENCE))
        if self.wind_turbulence is not None and (self.wind_speed is None or self.wind_speed[0] <= 0.0):
            raise ConfigError(_SRC, "randomize.wind_turbulence", list(self.wind_turbulence),
                              "Dryden turbulence passes at the mean wind's speed: give wind_speed with low > 0")
        if not isinstance(self.noise, Mapping):
            raise ConfigError(_SRC, "randomize.noise", self.noise, "expected a mapping {channel: [low, high]}")
        bad = [k for k in self.noise if k not in _CHANNELS]
        if bad:
            raise ConfigError(_SRC, f"randomize.noise.{bad[0]}", self.noise[bad[0]],
                              f"unknown sensing channel (allowed: {', '.join(_CHANNELS)})")
        put("noise", {k: _range(f"noise.{k}", v, lo=0.0, hi=math.inf) for k, v in self.noise.items()})
        put("delay", _range("delay", self.delay, lo=0, hi=MAX_DELAY, integer=True))
        put("motor_time_constant", _range("motor_time_constant", self.motor_time_constant, lo=0.0,
                                          hi=MAX_MOTOR_TIME_CONSTANT))

    @property
    def draws_params(self) -> bool:
        """The draws change the packed parameters (payload, inertial parameters)."""
        return self.payload_mass is not None or self.inertial_spread > 0.0

    @property
    def draws_conditions(self) -> bool:
        """The draws change the conditions (wind, noise, delay, motor time constant)."""
        return (self.wind_speed is not None or bool(self.noise) or self.delay is not None
                or self.motor_time_constant is not None)


def randomization_from(value) -> Randomization | None:
    """A :class:`Randomization` from None, itself, or a mapping of its fields (unknown keys refused)."""
    if value is None or isinstance(value, Randomization):
        return value
    if not isinstance(value, Mapping):
        raise ConfigError(_SRC, "randomize", value, "expected a Randomization or a mapping like {'payload_mass': [0, 0.3]}")
    allowed = [f for f in Randomization.__dataclass_fields__]
    for k in value:
        if k not in allowed:
            raise ConfigError(_SRC, f"randomize.{k}", value[k], f"unknown key (allowed: {', '.join(allowed)})")
    return Randomization(**value)


class Randomizer:
    """The per-environment parameters and conditions of a :class:`~amv_codegen.envs.reach.ReachVectorEnv`.

    Parameters
    ----------
    spec : RunSpec
        The environments' nominal run (model, configuration with its conditions, actuation).
    loop : CompiledLoop
    randomization : Randomization or None
        None: every environment flies ``spec``'s parameters and conditions.
    num_envs : int
    n_periods : int
        Control periods an episode can last (the conditions arrays' rows).

    Attributes
    ----------
    params : numpy.ndarray, shape (num_envs, P) or (1, P)
        The packed parameters of each environment's episode (one shared row when nothing draws them).
    scalar_ptrs, array_ptrs : ctypes arrays or None
        ``amv_batch_rollout``'s per-run conditions pointers (None: no environment has conditions).
    draws : dict of numpy.ndarray
        The current episodes' drawn values (see :meth:`draw`).
    """

    def __init__(self, spec, loop, randomization: Randomization | None, *, num_envs: int, n_periods: int):
        self.spec, self.loop, self.rand = spec, loop, randomization
        self.num_envs = N = int(num_envs)
        self.n_periods = int(n_periods)
        r = randomization
        model, cfg = spec.model, spec.config
        self._pack = lambda m: pack_params(m, cfg.gains, dt=spec.control_period, limits=cfg.limits, options=cfg.options)
        nominal = self._pack(model)
        if r is not None and r.payload_mass is not None and r.payload_mass[1] > model.spec.total_mass:
            raise ConfigError(_SRC, "randomize.payload_mass", list(r.payload_mass),
                              f"a payload above the vehicle's own mass ({model.spec.total_mass:g} kg) is beyond its thrust")
        if r is not None and r.inertial_spread > 0.0 and model.inertial is None:
            raise ConfigError(_SRC, "randomize.inertial_spread", r.inertial_spread,
                              f"model {model.name!r} ({model.directory}) was derived with baked inertial parameters: "
                              "derive it with --parametric-inertia")
        base = cfg.conditions
        if r is not None and r.motor_time_constant is not None and spec.actuation != "rotors":
            raise ConfigError(_SRC, "randomize.motor_time_constant", list(r.motor_time_constant),
                              "the motor time constant is the rotor plant's: give actuation='rotors' "
                              f"(got {spec.actuation!r})")
        if r is not None and r.wind_speed is not None and not base.drag.active:
            raise ConfigError(_SRC, "randomize.wind_speed", list(r.wind_speed),
                              "the wind acts through the drag: give conditions={'drag': {'coefficients': ...}}")
        per_env = r is not None and r.draws_params
        self.params = np.tile(nominal, (N, 1)) if per_env else nominal[None, :].copy()
        self.next_params = self.params.copy() if per_env else self.params
        self.params_stride = self.params.shape[1] if per_env else 0
        self._conditions = base.effective or (r is not None and r.draws_conditions)
        self.base_conditions = base
        self._rotors = getattr(model.spec, "rotors", ()) if int(getattr(model, "rotor_count", 0)) else ()
        n_arr = len(layouts.CONDITIONS_ARRAYS)
        self._cur = [None] * N   # per environment: (Conditions, c_arguments) of its episode
        self._next = [None] * N
        self.scalar_ptrs = self.array_ptrs = None
        if self._conditions:
            nq = 6 + int(model.n_joints)
            row = 8 * self.n_periods * (3 + 2 * nq + 12)  # wind, noise, a fault's wrench and EE wrench at most
            # drawn conditions: each environment its own arrays (two sets while its next episode is drawn);
            # the base conditions alone: one set, shared
            if r is not None and r.draws_conditions and 2 * N * row > MAX_CONDITIONS_BYTES:
                raise ValueError(f"the conditions arrays of {N} environments of {self.n_periods} periods would take up to "
                                 f"{2 * N * row / 2**30:.1f} GiB (limit {MAX_CONDITIONS_BYTES / 2**30:g} GiB): use fewer "
                                 "environments or shorter episodes (max_episode_steps * frame_skip)")
            self.scalar_ptrs = (ctypes.c_void_p * N)()
            self.array_ptrs = (ctypes.c_void_p * (n_arr * N))()
        self._n_arr = n_arr
        z = np.zeros
        self.draws = {"payload_mass": z(N), "payload_com": z((N, 3)), "inertial": None, "wind": z((N, 3)),
                      "wind_turbulence": z(N), "noise": {k: z(N) for k in (r.noise if r else ())},
                      "delay": np.zeros(N, dtype=int), "motor_time_constant": z(N)}
        if model.inertial is not None:
            self.draws["inertial"] = np.tile(np.asarray(model.inertial, dtype=float), (N, 1))
        self._next_draws = {k: (None if v is None else {c: a.copy() for c, a in v.items()} if isinstance(v, dict)
                                else v.copy()) for k, v in self.draws.items()}
        self._next_models = [model] * N
        self.models = [model] * N
        if self._conditions:  # every environment's first episode: the nominal conditions until its first draw
            prep = self._prepared(base)  # prepared once (run_batch's way): each environment its own delay ring
            for i in range(N):
                self._next[i] = (base, None if prep is None else prep.c_arguments(nq))
            self.start(np.ones(N, dtype=bool))

    # ------------------------------------------------------------------ draws
    def draw(self, idx: np.ndarray, rng: np.random.Generator) -> None:
        """Draw the next episode of the environments ``idx`` (in order, from ``rng``): params and conditions."""
        r = self.rand
        if r is None or idx.size == 0:
            return
        model, nd = self.spec.model, self._next_draws
        for i in idx:
            m = model
            if r.payload_mass is not None:
                mass = rng.uniform(*r.payload_mass)
                com = rng.uniform(-1.0, 1.0, 3) * np.asarray(r.payload_com)
                nd["payload_mass"][i], nd["payload_com"][i] = mass, com
                m = m.with_payload(mass, com)
            if r.inertial_spread > 0.0:
                p = _spread_inertial(np.asarray(model.inertial, dtype=float), int(model.n_joints), r.inertial_spread, rng)
                nd["inertial"][i] = p
                m = m.with_inertial(p)
            if r.draws_params:
                self.next_params[i] = self._pack(m)
            self._next_models[i] = m
            if r.draws_conditions:
                cond = self._draw_conditions(i, rng)
                self._next[i] = self._prepare(cond)

    def _draw_conditions(self, i: int, rng: np.random.Generator) -> Conditions:
        r, base, nd = self.rand, self.base_conditions, self._next_draws
        cond = base
        if r.wind_speed is not None:
            speed, heading = rng.uniform(*r.wind_speed), rng.uniform(0.0, 2.0 * math.pi)
            v = (speed * math.cos(heading), speed * math.sin(heading), 0.0)
            nd["wind"][i] = v
            if r.wind_turbulence is not None:
                sigma = rng.uniform(*r.wind_turbulence)
                nd["wind_turbulence"][i] = sigma
                wind = Wind(kind="dryden", velocity=v, intensity=sigma, altitude=base.wind.altitude,
                            seed=int(rng.integers(0, 2**31)))
            else:
                wind = Wind(kind="constant", velocity=v)
            cond = replace(cond, wind=wind)
        if r.noise or r.delay is not None:
            kw = {}
            for ch, rg in r.noise.items():
                kw[ch] = nd["noise"][ch][i] = rng.uniform(*rg)
            if r.delay is not None:
                kw["delay"] = nd["delay"][i] = int(rng.integers(r.delay[0], r.delay[1] + 1))
            kw["seed"] = int(rng.integers(0, 2**31))
            cond = replace(cond, sensing=replace(base.sensing, **kw))
        if r.motor_time_constant is not None:
            tau = nd["motor_time_constant"][i] = rng.uniform(*r.motor_time_constant)
            cond = replace(cond, motor=Motor(time_constant=float(tau)))
        return cond

    def _prepared(self, cond: Conditions):
        """``sim.conditions.prepare`` of ``cond`` over an episode (None: it changes nothing)."""
        spec = self.spec
        return prepare(cond, n_periods=self.n_periods, control_period=spec.control_period,
                       n_joints=int(spec.model.n_joints), source=spec.source, rotors=self._rotors,
                       rotor_actuation=spec.actuation == "rotors")

    def _prepare(self, cond: Conditions):
        """``(cond, its C arguments)`` for one environment's episode (None: no conditions to pass)."""
        prep = self._prepared(cond)
        return cond, (None if prep is None else prep.c_arguments(6 + int(self.spec.model.n_joints)))

    def start(self, mask: np.ndarray) -> None:
        """Begin the drawn episodes of the environments in ``mask``: their params, conditions and draws."""
        idx = np.flatnonzero(mask)
        if idx.size == 0 or (self.rand is None and not self._conditions):
            return
        if self.params_stride:
            self.params[idx] = self.next_params[idx]
        for k, v in self._next_draws.items():
            if isinstance(v, dict):
                for c, a in v.items():
                    self.draws[k][c][idx] = a[idx]
            elif v is not None:
                self.draws[k][idx] = v[idx]
        n_arr = self._n_arr
        for i in idx:
            self.models[i] = self._next_models[i]
            if not self._conditions:
                continue
            cond, args = self._cur[i] = self._next[i]
            if args is None:  # conditions that change nothing fly as none
                self.scalar_ptrs[i] = None
                continue
            scalars, arrays, _ = args
            # the ring of a measurement delay is the C's to write: a fresh one for each episode
            if args[2] is not None:
                args[2][:] = 0.0
            self.scalar_ptrs[i] = scalars.ctypes.data
            for j, a in enumerate(arrays):
                self.array_ptrs[n_arr * i + j] = None if a is None else a.ctypes.data

    def conditions(self, i: int) -> Conditions:
        """The conditions of environment ``i``'s current episode (what :func:`amv_codegen.sim.run` takes)."""
        return self._cur[i][0] if self._conditions else self.base_conditions

    @property
    def has_conditions(self) -> bool:
        """Some environment flies conditions (the step passes the pointers)."""
        return self._conditions


def _spread_inertial(p: np.ndarray, n: int, spread: float, rng: np.random.Generator) -> np.ndarray:
    """Inertial parameters (base ``[m, I6]``, per link ``[m, com3, I6]``) with each body's mass, CoM
    coordinates and whole inertia tensor scaled by factors drawn in ``1 +- spread``."""
    out = p.copy()
    f = lambda size=None: 1.0 + spread * rng.uniform(-1.0, 1.0, size)  # noqa: E731
    out[0] *= f()
    out[1:7] *= f()
    for j in range(n):
        b = 7 + 10 * j
        out[b] *= f()
        out[b + 1:b + 4] *= f(3)
        out[b + 4:b + 10] *= f()
    return out
