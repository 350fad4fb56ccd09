"""The per-period arrays of a run under real conditions, and the Python loop's use of them.

:func:`prepare` turns a :class:`~amv_codegen.spec.conditions.Conditions` into the arrays both loops
read (the compiled rollout through ``rollout_packed``, the Python reference through
:class:`PlantConditions`), so both fly the same numbers:

* ``wind`` (N, 3): the air's velocity at each period's start (world, m/s), held over the period;
* ``wrench`` (N, 6): external force and moment on the base at B's origin (world; faults);
* ``ee_wrench`` (N, 6): external force at E's origin and moment on E (world; faults ``at = "end_effector"``);
* ``noise`` (N, 2 nq): added to the measured ``[chi, dchi]`` (numpy ``default_rng(sensing.seed)``, drawn
  for the entries with a standard deviation only);
* ``joint_torque_max``, ``joint_locked`` (N, n): the joint faults;
* ``rotor_effectiveness`` (N, nr): the share of its thrust each rotor produces (rotor faults; rotor actuation);
* ``rotor_known`` (N, nr): the effectiveness the allocation is told (``[[fault]] known = true``, from
  ``t + detection_delay``); None when no fault is known;
* ``rotor_drag`` with ``rotor_position``, ``rotor_axis`` (nr, 3): the linear rotor drag (H-force) and the
  rotor geometry it acts at;
* ``motor_time_constant``: every motor's time constant in place of the ``[[rotor]]`` tables' (s; None = the
  tables'), a scalar of the C's conditions.

The Dryden gusts are the MIL-F-8785C spectra's shaping filters discretised exactly at the control
period (docs/conditions.md): the samples have the continuous process's variance and
autocorrelation at the sample times, for any period.
"""

from __future__ import annotations

import math
import threading
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from amv_codegen.contract import layouts
from amv_codegen.spec.conditions import SENSING_CHANNELS, Conditions, Wind, read_wind_file
from amv_codegen.spec.validate import ConfigError

__all__ = ["C_ARRAYS", "PreparedConditions", "PlantConditions", "prepare", "wind_series", "dryden_scales", "dryden_gusts",
           "base_rotation", "drag_force", "external_wrench", "body_rates", "rotor_drag_wrench", "link_drag_loads", "ee_wrench_loads"]

FT = 0.3048


#: The conditions arrays of the C entry points, in the order of their ``arrays`` argument
#: (:data:`amv_codegen.contract.layouts.CONDITIONS_ARRAYS`, their one home).
C_ARRAYS = layouts.CONDITIONS_ARRAYS


@dataclass
class PreparedConditions:
    """The arrays of one run (``None`` = none of it); see the module docstring."""

    wind: np.ndarray | None
    drag: np.ndarray
    wrench: np.ndarray | None
    noise: np.ndarray | None
    quantum: np.ndarray
    delay: int
    joint_torque_max: np.ndarray | None
    joint_locked: np.ndarray | None
    rotor_effectiveness: np.ndarray | None = None
    rotor_drag: float = 0.0
    rotor_position: np.ndarray | None = None
    rotor_axis: np.ndarray | None = None
    link_drag: np.ndarray | None = None
    ee_wrench: np.ndarray | None = None
    #: (N, nr) the effectiveness the allocation is told (``[[fault]] known = true``), or None (whole)
    rotor_known: np.ndarray | None = None
    #: s, every motor's time constant of the rotor plant (``[motor]``), or None (the ``[[rotor]]`` tables')
    motor_time_constant: float | None = None
    #: the drawn arrays (wind, noise) still being filled on a background thread, or None (all filled)
    draws: "_Draws | None" = None

    def rows_ready(self, need: int) -> int:
        """Wait until the first ``need`` rows of every array are filled; the rows filled (>= need, or all)."""
        return self.draws.wait(need) if self.draws is not None else np.iinfo(np.int64).max

    def close(self) -> None:
        """Stop the background drawing (a run that ended early) and join its thread."""
        if self.draws is not None:
            self.draws.close()

    def c_arguments(self, nq: int) -> tuple[np.ndarray, list, np.ndarray | None]:
        """``(scalars, arrays, history)`` of ``rollout_packed`` (history: the C's ring buffer)."""
        n = nq - 6
        links = self.link_drag if self.link_drag is not None else np.zeros(n)
        tau = self.motor_time_constant
        scalars = np.concatenate((self.drag, self.quantum, [float(self.delay), float(self.rotor_drag)], links,
                                  [1.0 if self.link_drag is not None else 0.0,
                                   0.0 if tau is None else float(tau), 0.0 if tau is None else 1.0]))
        history = np.zeros((self.delay + 1, 2 * nq)) if self.delay > 0 else None
        arrays = [history if name == "history" else getattr(self, name) for name in C_ARRAYS]
        return scalars, [None if a is None else np.ascontiguousarray(a, dtype=float) for a in arrays], history


# --------------------------------------------------------------------------- wind


def dryden_scales(altitude: float) -> tuple[float, float, float]:
    """MIL-F-8785C low-altitude scale lengths ``(L_u, L_v, L_w)`` in m at ``altitude`` m.

    ``L_w = h``, ``L_u = L_v = h / (0.177 + 0.000823 h)^1.2`` with h in ft (10 ft <= h <= 1000 ft).
    """
    h = altitude / FT
    lu = h / (0.177 + 0.000823 * h) ** 1.2
    return lu * FT, lu * FT, h * FT


def _exp_moments(a: float, T: float) -> tuple[float, float, float]:
    """``I_k = int_0^T s^k e^(-a s) ds`` for k = 0, 1, 2 (a >= 0), without cancellation for any ``a T``.

    For ``a T <= 1`` the series ``I_k = T^(k+1) sum_j (-a T)^j / (j! (k + 1 + j))`` (terms fall by
    about ``a T / j``); beyond, the closed forms ``I_k = k! / a^(k+1) (1 - e^(-a T) sum_(i<=k) (a T)^i / i!)``,
    whose bracket is then >= 1 - 2/e (no cancellation).
    """
    x = a * T
    if x <= 1.0:
        out = []
        for k in range(3):
            total, term, j = 0.0, 1.0, 0
            while True:
                add = term / (k + 1 + j)
                total += add
                if abs(add) <= 1e-17 * abs(total):
                    break
                j += 1
                term *= -x / j
            out.append(T ** (k + 1) * total)
        return out[0], out[1], out[2]
    e = math.exp(-x)
    return ((1.0 - e) / a, (1.0 - e * (1.0 + x)) / a**2, 2.0 * (1.0 - e * (1.0 + x + 0.5 * x * x)) / a**3)


def _factor_psd(Q: np.ndarray) -> np.ndarray:
    """A factor ``L`` with ``L L^T = Q`` for a symmetric positive semi-definite ``Q`` (2, 2).

    Cholesky when ``Q`` is numerically positive definite; otherwise the eigen-decomposition with the
    eigenvalues below rounding clipped to 0 (a rank-deficient covariance: the noise then drives only
    its range).
    """
    try:
        return np.linalg.cholesky(Q)
    except np.linalg.LinAlgError:
        lam, V = np.linalg.eigh(Q)
        return V * np.sqrt(np.clip(lam, 0.0, None))


def _second_order_filter(tau: float, T: float):
    """Exact discretisation at ``T`` of the Dryden lateral/vertical filter ``(1 + sqrt(3) tau s) / (1 + tau s)^2``.

    Returns ``(Ad, Ld, P, C)``: ``x+ = Ad x + Ld n`` (n ~ N(0, I2)), output ``C x``, stationary
    covariance ``P`` (unit-intensity white noise in; the caller scales the output to sigma).

    The state is ``x1' = x2``, ``x2' = -x1 / tau^2 - 2 x2 / tau + n``: a double eigenvalue
    ``lam = -1/tau``, so ``e^(A s) B = e^(lam s) [s, 1 - s/tau]`` and the exact innovation covariance
    ``Qd = int_0^T e^(A s) B B^T e^(A^T s) ds`` is a combination of the moments
    ``I_k = int_0^T s^k e^(-2 s / tau) ds`` (:func:`_exp_moments`).  Computing ``Qd`` as
    ``P - Ad P Ad^T`` instead cancels catastrophically when ``T << tau`` (a slow airspeed: the
    Cholesky factorisation failed for mean winds below about 0.52 m/s at a 1 ms period).  The
    stationary covariance is ``P = diag(tau^3 / 4, tau / 4)`` (the Lyapunov equation
    ``A P + P A^T + B B^T = 0`` solved by hand).
    """
    lam = -1.0 / tau
    A = np.array([[0.0, 1.0], [-1.0 / tau**2, -2.0 / tau]])
    C = np.array([1.0 / tau**2, math.sqrt(3.0) / tau])
    Ad = math.exp(lam * T) * (np.eye(2) + (A - lam * np.eye(2)) * T)  # e^{AT}, double eigenvalue lam
    P = np.diag([tau**3 / 4.0, tau / 4.0])
    I0, I1, I2 = _exp_moments(2.0 / tau, T)
    q12 = I1 - I2 / tau
    q22 = I0 - 2.0 * I1 / tau + I2 / tau**2
    Qd = np.array([[I2, q12], [q12, q22]])
    return Ad, _factor_psd(Qd), P, C


def _linear_recursion(Ad: np.ndarray, e: np.ndarray, block: int = 256, x0: np.ndarray | None = None) -> np.ndarray:
    """``x_0 = e_0`` (``Ad x0 + e_0`` with a start state ``x0``), ``x_k = Ad x_(k-1) + e_k``: all the ``x_k``,
    shape (n, m), without a Python loop over k.

    Blocks of ``block`` steps run side by side from a zero start; the block starts are then
    propagated block by block and added through the powers of ``Ad`` (the same recursion, summed
    in another order: equal to the step-by-step loop up to rounding).  The steps are the leading
    axis of the work arrays (each step reads and writes contiguous rows) and the powers come by
    doubling, so the Python-level work is about ``block + n / block`` small products.
    """
    n, m = e.shape
    nb = -(-n // block)
    E = np.zeros((nb * block, m))
    E[:n] = e
    if x0 is not None:
        E[0] += Ad @ x0
    E = np.ascontiguousarray(E.reshape(nb, block, m).transpose(1, 0, 2))  # (step in block, block, m)
    AdT = np.ascontiguousarray(Ad.T)
    Z = np.empty_like(E)
    Z[0] = E[0]
    for i in range(1, block):  # the response of each block to its own inputs
        np.matmul(Z[i - 1], AdT, out=Z[i])
        Z[i] += E[i]
    P = np.empty((block, m, m))  # P[i] = Ad^(i + 1), by doubling: P[L + i] = Ad^L P[i]
    P[0] = Ad
    size = 1
    while size < block:
        take = min(size, block - size)
        np.matmul(P[size - 1], P[:take], out=P[size:size + take])
        size += take
    S = np.zeros((nb, m))  # the state before each block's first step
    last = P[-1]
    for j in range(1, nb):
        S[j] = last @ S[j - 1] + Z[-1, j - 1]
    X = np.matmul(S, P.transpose(0, 2, 1)) + Z  # X[i, b] = Ad^(i + 1) S[b] + Z[i, b]
    return X.transpose(1, 0, 2).reshape(nb * block, m)[:n]


#: Periods per chunk of the drawn arrays (the Dryden gusts, the sensing noise).  The chunks are part
#: of the arrays' definition (the gust recursion restarts from the last state at each chunk), so a run
#: prepared at once and one whose arrays are drawn chunk by chunk beside the C loop fly the same arrays.
DRAW_CHUNK = 8192


class _DrydenDraw:
    """The Dryden gusts of one run, drawn chunk by chunk in order (:meth:`next`)."""

    def __init__(self, wind: Wind, T: float):
        self.rng = np.random.default_rng(wind.seed)
        V = wind.turbulence_airspeed
        Lu, Lv, Lw = dryden_scales(wind.altitude)
        self.su = wind.intensity[0]
        a = math.exp(-V * T / Lu)
        self.b = math.sqrt(-math.expm1(-2.0 * V * T / Lu))  # sqrt(1 - a^2) without cancellation at a slow airspeed
        self.Ad = np.zeros((5, 5))
        self.Ad[0, 0] = a
        self.G = np.zeros((5, 3))  # the outputs: gust = x @ G
        self.G[0, 0] = 1.0
        self.filters = []
        for axis, L, cols in ((1, Lv, slice(1, 3)), (2, Lw, slice(3, 5))):
            Adi, Ld, P, C = _second_order_filter(L / V, T)
            self.Ad[cols, cols] = Adi
            self.filters.append((cols, Ld, np.sqrt(P)))  # P is diagonal
            self.G[cols, axis] = (wind.intensity[axis] / math.sqrt(float(C @ P @ C))) * C
        self.x = None  # the state at the last sample drawn

    def next(self, n: int) -> np.ndarray:
        """The next ``n`` samples, shape (n, 3)."""
        white = self.rng.standard_normal((n, 5))  # u: 1 column, v and w: 2 each (one draw per period, fixed order)
        # u: the AR(1) chain; v, w: the two-state filters.  The innovation of step k -> k + 1 is row
        # k + 1 of white; row 0 of the first chunk draws the stationary start.
        e = np.empty((n, 5))
        e[:, 0] = (self.su * self.b) * white[:, 0]
        for cols, Ld, Lp in self.filters:
            e[:, cols] = white[:, cols] @ Ld.T
        if self.x is None:
            e[0, 0] = self.su * white[0, 0]
            for cols, Ld, Lp in self.filters:
                e[0, cols] = Lp @ white[0, cols]
        x = _linear_recursion(self.Ad, e, x0=self.x)
        self.x = x[-1].copy()
        return x @ self.G


def dryden_gusts(wind: Wind, n: int, T: float) -> np.ndarray:
    """``n`` samples, ``T`` s apart, of the Dryden gust ``[u, v, w]`` (m/s; longitudinal, lateral, vertical).

    Stationary from the first sample (drawn from the stationary distribution); seeded by ``wind.seed``.
    The three filters (u: one state, v and w: two each) run as one five-state recursion whose
    matrix is block diagonal, in chunks of :data:`DRAW_CHUNK` samples.
    """
    if n == 0 or not any(wind.intensity):
        return np.zeros((n, 3))
    d = _DrydenDraw(wind, T)
    return np.concatenate([d.next(min(DRAW_CHUNK, n - k)) for k in range(0, n, DRAW_CHUNK)])


def _heading_rotation(wind: Wind) -> np.ndarray:
    """``Rz(heading)^T``: a row of gusts in the mean wind's axes times it is the row in world axes."""
    mean = wind.velocity
    heading = math.atan2(mean[1], mean[0]) if (mean[0] or mean[1]) else 0.0
    c, s = math.cos(heading), math.sin(heading)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def wind_series(wind: Wind, t: np.ndarray, *, base_dir: str | None = None) -> np.ndarray:
    """The wind at the times ``t`` (s, equally spaced control period starts), shape (len(t), 3), m/s world."""
    N = t.size
    mean = np.asarray(wind.velocity, dtype=float)
    if wind.kind in ("none",):
        return np.zeros((N, 3))
    if wind.kind == "constant":
        return np.tile(mean, (N, 1))
    if wind.kind == "sinusoid":
        amp, per, ph = (np.asarray(v, dtype=float) for v in (wind.amplitude, wind.period, wind.phase))
        return mean + amp * np.sin(2.0 * math.pi * t[:, None] / per + ph)
    if wind.kind == "file":
        path = Path(wind.file)
        if not path.is_absolute() and base_dir is not None:
            path = Path(base_dir) / path
        tf, wf = read_wind_file(path)
        return np.stack([np.interp(t, tf, wf[:, i]) for i in range(3)], axis=1)
    # dryden: the gust in the mean wind's axes (u along its horizontal heading), rotated to world
    T = float(t[1] - t[0]) if N > 1 else 1.0
    out = np.empty((N, 3))
    for k0, k1, rows in _dryden_world(wind, N, T):
        out[k0:k1] = rows
    return out


def _dryden_world(wind: Wind, N: int, T: float):
    """The Dryden wind in world axes (mean + rotated gust), chunk by chunk: ``(k0, k1, rows)``."""
    mean = np.asarray(wind.velocity, dtype=float)
    rot = _heading_rotation(wind)
    d = _DrydenDraw(wind, T) if any(wind.intensity) else None
    for k0 in range(0, N, DRAW_CHUNK):
        k1 = min(N, k0 + DRAW_CHUNK)
        rows = d.next(k1 - k0) @ rot if d is not None else np.zeros((k1 - k0, 3))
        rows += mean
        yield k0, k1, rows


# --------------------------------------------------------------------------- prepare


def _channel_std(sens, n: int, control_period: float) -> np.ndarray:
    """The noise's standard deviation per measured entry: the channel's, or its density / sqrt(Tc)."""
    sizes = {"position": 3, "attitude": 3, "joint": n, "velocity": 3, "angular_rate": 3, "joint_rate": n}
    parts = []
    for name, _, _ in SENSING_CHANNELS:
        key = name
        v = np.asarray(getattr(sens, name), dtype=float)
        if name in sens.density:
            key = f"{name}_density"
            v = np.asarray(sens.density[name], dtype=float)
        if v.ndim == 0:
            v = np.full(sizes[name], float(v))
        if v.shape != (sizes[name],):
            raise ConfigError(None, f"sensing.{key}", v.tolist(), f"expected a number or {sizes[name]} values")
        parts.append(v / math.sqrt(control_period) if key != name else v)
    return np.concatenate(parts)


def _quantum(sens, n: int) -> np.ndarray:
    sizes = {"position": 3, "attitude": 3, "joint": n, "velocity": 3, "angular_rate": 3, "joint_rate": n}
    parts = []
    for name, _, _ in SENSING_CHANNELS:
        v = np.asarray(sens.quantum.get(name, 0.0), dtype=float)
        if v.ndim == 0:
            v = np.full(sizes[name], float(v))
        if v.shape != (sizes[name],):
            raise ConfigError(None, f"sensing.quantum.{name}", v.tolist(), f"expected a number or {sizes[name]} values")
        parts.append(v)
    return np.concatenate(parts)


def _periods(t0: float, duration: float, Tc: float, N: int) -> tuple[int, int]:
    """Period indices ``[k0, k1)`` of an event from ``t0`` lasting ``duration`` (the periods starting in it)."""
    k0 = int(math.ceil(t0 / Tc - 1e-9))
    k1 = N if math.isinf(duration) else int(math.ceil((t0 + duration) / Tc - 1e-9))
    return min(k0, N), min(max(k1, k0), N)


class _Draws:
    """The random arrays of one run, the Dryden wind (N, 3) and the sensing noise (N, 2 nq), filled in
    chunks of :data:`DRAW_CHUNK` rows, in order: all at once (:meth:`fill`) or on a background thread
    (:meth:`start`) that the C loop follows (:meth:`wait`).  The same arrays either way."""

    def __init__(self, N: int, wind: Wind | None, T: float, seed: int, std: np.ndarray):
        self.N = N
        self.wind = np.empty((N, 3)) if wind is not None else None
        self._wind = _dryden_world(wind, N, T) if wind is not None else None
        on = std > 0
        self.noise = None
        if np.any(on):
            self._rng = np.random.default_rng(seed)
            self._on, self._std = (None if on.all() else on), std[on]
            self.noise = np.empty((N, int(on.sum()))) if on.all() else np.zeros((N, std.size))
        self.rows = 0
        self._cv = threading.Condition()
        self._error: BaseException | None = None
        self._stop = False
        self._thread: threading.Thread | None = None

    def _chunk(self) -> None:
        k0 = self.rows
        k1 = min(self.N, k0 + DRAW_CHUNK)
        if self._wind is not None:
            _, _, rows = next(self._wind)
            self.wind[k0:k1] = rows
        if self.noise is not None:
            # one draw per period and per noisy entry, in the entries' order (a channel without noise draws none)
            drawn = self._rng.standard_normal((k1 - k0, self._std.size))
            drawn *= self._std
            if self._on is None:
                self.noise[k0:k1] = drawn
            else:
                self.noise[k0:k1, self._on] = drawn
        with self._cv:
            self.rows = k1
            self._cv.notify_all()

    def fill(self) -> None:
        while self.rows < self.N:
            self._chunk()

    def start(self) -> None:
        def work():
            try:
                while self.rows < self.N and not self._stop:
                    self._chunk()
            except BaseException as exc:  # handed to the waiting thread
                with self._cv:
                    self._error = exc
                    self._cv.notify_all()

        self._thread = threading.Thread(target=work, name="amv-conditions-draws", daemon=True)
        self._thread.start()

    def wait(self, need: int) -> int:
        need = min(int(need), self.N)
        with self._cv:
            while self.rows < need and self._error is None:
                self._cv.wait()
            if self._error is not None:
                raise RuntimeError(f"drawing the conditions' arrays failed: {self._error!r}") from self._error
            return self.rows

    def close(self) -> None:
        self._stop = True
        if self._thread is not None:
            self._thread.join()


#: Runs of at least this many periods may draw their wind and sensing noise on a background thread
#: (``prepare(background=True)``; below it the thread costs more than it saves).
_CONCURRENT_PERIODS = 20_000


def prepare(cond: Conditions, *, n_periods: int, control_period: float, n_joints: int,
            source=None, rotors=(), rotor_actuation: bool = False, background: bool = False) -> PreparedConditions | None:
    """The arrays of a run of ``n_periods`` periods of ``control_period`` s, or None for the ideal loop.

    ``rotors``: the model's ``[[rotor]]`` specifications (the geometry of the rotor drag, the rotor
    numbers of rotor faults); ``rotor_actuation``: the run flies them (rotor faults need it).
    ``background``: a run of :data:`_CONCURRENT_PERIODS` periods or more draws its Dryden wind and
    sensing noise on a background thread, chunk by chunk, while the C loop flies the rows already
    drawn (:meth:`PreparedConditions.rows_ready`; the caller ends with :meth:`PreparedConditions.close`).
    The arrays are the same as without it.  Conditions that change nothing (no drag, noise, delay,
    quantisation or fault: :attr:`Conditions.effective`) give None, so they fly bit for bit as none;
    a wind without drag is then only warned about (it acts through the drag).

    Raises
    ------
    ConfigError
        A fault names a joint or rotor the model lacks, a rotor fault or a ``[motor]`` time constant
        without rotor actuation, rotor drag without rotors, a channel has the wrong number of values,
        a wind file is bad.
    """
    if not cond.effective:
        if cond.wind.kind == "file":  # still the user's input: a bad file is refused all the same
            wind_series(cond.wind, np.zeros(1), base_dir=cond.base_dir)
        if cond.wind.kind != "none":
            warnings.warn("the [wind] has no effect without [drag] (the wind acts through the drag): "
                          "the run flies in still air", stacklevel=2)
        return None
    N, Tc, n = int(n_periods), float(control_period), int(n_joints)
    t = np.arange(N) * Tc
    try:
        std = _channel_std(cond.sensing, n, Tc)
        quantum = _quantum(cond.sensing, n)
    except ConfigError as exc:
        raise ConfigError(source, exc.field, exc.value, exc.problem) from None
    # the random arrays (Dryden wind, noise) in chunks; the other winds at once (a file's errors here)
    dryden = cond.wind.kind == "dryden"
    draws = _Draws(N, cond.wind if dryden else None, Tc, cond.sensing.seed, std)
    wind = draws.wind if dryden else (wind_series(cond.wind, t, base_dir=cond.base_dir)
                                      if cond.wind.kind != "none" else None)
    noise = draws.noise
    wrench = ee_wrench = torque_max = locked = effectiveness = known = None
    rotors = tuple(rotors or ())
    nr = len(rotors)
    if cond.motor.time_constant is not None and not rotor_actuation:
        raise ConfigError(source, "motor.time_constant", cond.motor.time_constant,
                          "the motor time constant is the rotor plant's: it needs rotor actuation (a model with "
                          "[[rotor]] tables, actuation 'rotors')")
    if cond.drag.rotor > 0.0 and not nr:
        raise ConfigError(source, "drag.rotor", cond.drag.rotor, "the model has no [[rotor]] tables (rotor drag acts at the rotors)")
    for i, f in enumerate(cond.faults):
        if f.kind in ("joint_lock", "joint_torque_limit") and f.joint > n:
            raise ConfigError(source, f"fault[{i}].joint", f.joint, f"the model has {n} arm joints (1..{n})")
        if f.kind == "rotor":
            if not rotor_actuation:
                raise ConfigError(source, f"fault[{i}].kind", f.kind,
                                  "a rotor fault needs rotor actuation (a model with [[rotor]] tables, actuation 'rotors')")
            if f.rotor > nr:
                raise ConfigError(source, f"fault[{i}].rotor", f.rotor, f"the model has {nr} rotors (1..{nr})")
            k0, k1 = _periods(f.t, f.duration, Tc, N)
            effectiveness = np.ones((N, nr)) if effectiveness is None else effectiveness
            effectiveness[k0:k1, f.rotor - 1] = np.minimum(effectiveness[k0:k1, f.rotor - 1], f.effectiveness)
            if f.known:  # told from t + detection_delay until the fault's end plus the same delay
                j0, j1 = _periods(f.t + f.detection_delay, f.duration, Tc, N)
                known = np.ones((N, nr)) if known is None else known
                known[j0:j1, f.rotor - 1] = np.minimum(known[j0:j1, f.rotor - 1], f.effectiveness)
            continue
        if f.kind in ("force", "impulse"):
            if f.at == "end_effector":
                ee_wrench = np.zeros((N, 6)) if ee_wrench is None else ee_wrench
                into = ee_wrench
            else:
                wrench = np.zeros((N, 6)) if wrench is None else wrench
                into = wrench
            if f.kind == "force":
                k0, k1 = _periods(f.t, f.duration, Tc, N)
                into[k0:k1] += np.concatenate((f.force, f.moment))
            else:
                k0, _ = _periods(f.t, math.inf, Tc, N)
                if k0 < N:
                    into[k0] += np.concatenate((f.impulse, f.angular_impulse)) / Tc
        elif f.kind == "joint_lock":
            k0, k1 = _periods(f.t, f.duration, Tc, N)
            locked = np.zeros((N, n)) if locked is None else locked
            locked[k0:k1, f.joint - 1] = 1.0
        else:
            k0, k1 = _periods(f.t, f.duration, Tc, N)
            torque_max = np.full((N, n), np.inf) if torque_max is None else torque_max
            torque_max[k0:k1, f.joint - 1] = np.minimum(torque_max[k0:k1, f.joint - 1], f.limit)
    links = np.asarray(cond.drag.links, dtype=float)
    if n == 0 and np.any(links > 0.0):
        raise ConfigError(source, "drag.links", links.tolist(), "the model has no arm links")
    if links.ndim == 0:
        links = np.full(n, float(links))
    if links.shape != (n,):
        raise ConfigError(source, "drag.links", links.tolist(), f"expected a number or {n} values (one per arm link)")
    link_drag = links if np.any(links > 0.0) else None
    pos = axis = None
    if nr:
        pos = np.array([r.position for r in rotors], dtype=float)
        axis = np.array([r.axis for r in rotors], dtype=float)
        axis = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    return PreparedConditions(wind=wind, drag=np.asarray(cond.drag.coefficients, dtype=float), wrench=wrench,
                              noise=noise, quantum=quantum, delay=int(cond.sensing.delay),
                              joint_torque_max=torque_max, joint_locked=locked, rotor_effectiveness=effectiveness,
                              rotor_drag=float(cond.drag.rotor), rotor_position=pos, rotor_axis=axis,
                              link_drag=link_drag, ee_wrench=ee_wrench, rotor_known=known,
                              motor_time_constant=cond.motor.time_constant,
                              draws=_start_draws(draws, background and N >= _CONCURRENT_PERIODS))


def _start_draws(draws: _Draws, background: bool) -> _Draws | None:
    """Fill ``draws`` now, or start its thread (returned, for the waits)."""
    if draws.wind is None and draws.noise is None:
        return None
    if not background:
        draws.fill()
        return None
    draws.start()
    return draws


# --------------------------------------------------------------------------- the Python loop's plant


def base_rotation(chi) -> np.ndarray:
    """``R_b = Rz(psi) Ry(theta) Rx(phi)`` of ``chi``, (3, 3) (the same products as the C's)."""
    sy, cy = math.sin(chi[3]), math.cos(chi[3])
    sp, cp = math.sin(chi[4]), math.cos(chi[4])
    sr, cr = math.sin(chi[5]), math.cos(chi[5])
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def body_rates(chi, dchi) -> np.ndarray:
    """``omega_B = W(eta) deta`` (rad/s, body axes) from the Euler-angle rates ``[dpsi, dtheta, dphi]``."""
    sth, cth = math.sin(chi[4]), math.cos(chi[4])
    sph, cph = math.sin(chi[5]), math.cos(chi[5])
    dpsi, dth, dph = dchi[3], dchi[4], dchi[5]
    return np.array([dph - sth * dpsi, cph * dth + sph * cth * dpsi, cph * cth * dpsi - sph * dth])


def rotor_drag_wrench(vb, omega, k_h, position, axis, *, thrust=None, hover_thrust: float = 0.0) -> np.ndarray:
    """Body wrench (6,) about B's origin of RotorPy's rotor drag (H-force) in each rotor's plane.

    ``F_i = -k_h (omega_i / omega_h) (v_i - (v_i . a_i) a_i)``: RotorPy's ``H_i = -omega_i K v_i``
    with ``K = k_d (I - a_i a_i^T)`` and ``k_d = k_h / omega_h``, so that ``k_h`` (N/(m/s), the
    ``[drag] rotor`` coefficient) is each rotor's drag at the hover speed ``omega_h``.  With
    ``f = c_f omega^2`` the ratio is ``omega_i / omega_h = sqrt(max(f_i, 0) / f_h)``, whatever ``c_f``.

    ``v_i = vb + omega x p_i``: the air-relative velocity of rotor i's hub (B axes); ``position``,
    ``axis``: (nr, 3) hub positions (m, B) and unit axes.  ``thrust``: (nr,) the thrusts the rotors
    produce, N (the rotor plant); None: every rotor at hover (the ideal plant).  ``hover_thrust``:
    ``f_h`` (N, :attr:`amv_codegen.contract.actuators.RotorSet.hover_thrust`); 0 (no gravity): no scaling.
    The same products as the C's ``rotor_drag_wrench``.
    """
    v = vb + np.cross(omega, position)
    vp = v - np.sum(v * axis, axis=1, keepdims=True) * axis
    if thrust is not None and hover_thrust > 0.0:
        k = k_h * np.sqrt(np.maximum(np.asarray(thrust, dtype=float), 0.0) / hover_thrust)
        F = -k[:, None] * vp
    else:
        F = -k_h * vp
    return np.concatenate((F.sum(axis=0), np.cross(position, F).sum(axis=0)))


def drag_force(coefficients, v) -> np.ndarray:
    """RotorPy's parasitic drag ``D = -|v| C v``, C = diag(coefficients), (3,) N.

    ``v``: the air-relative velocity of the point (3,), m/s, in the axes of C (B's).  The force lies
    along ``-v`` when the coefficients are equal, whatever the attitude (a per-axis law
    ``-c_i |v_i| v_i`` would not: docs/conditions.md).  The same products as the C's ``drag_force``.
    """
    speed = math.sqrt(float(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]))
    return np.array([-coefficients[0] * speed * v[0], -coefficients[1] * speed * v[1],
                     -coefficients[2] * speed * v[2]])


def external_wrench(chi, dchi, wind, drag, wrench, *, rotor_drag: float = 0.0, rotor_position=None,
                    rotor_axis=None, rotor_thrust=None, hover_thrust: float = 0.0) -> np.ndarray:
    """Body-frame wrench on the base at B's origin: drag of the air-relative velocity plus ``wrench`` (world) in B, (6,).

    The drag is :func:`drag_force` of ``v_b = R_b^T (dp_b/dt - wind)`` with ``C = diag(drag)``.

    With ``rotor_drag > 0`` the rotors' drag (:func:`rotor_drag_wrench`, scaled by the rotor speeds of
    ``rotor_thrust`` (nr,) N, or at hover when None) is added.
    """
    R = base_rotation(chi)
    vb = R.T @ (np.asarray(dchi[:3]) - wind)
    w = np.zeros(6)
    w[:3] = drag_force(drag, vb)
    if rotor_drag > 0.0:
        w += rotor_drag_wrench(vb, body_rates(chi, dchi), rotor_drag, rotor_position, rotor_axis,
                               thrust=rotor_thrust, hover_thrust=hover_thrust)
    if wrench is not None:
        w[:3] += R.T @ wrench[:3]
        w[3:] += R.T @ wrench[3:]
    return w


def ee_wrench_loads(model, chi, wrench) -> tuple[np.ndarray, np.ndarray]:
    """A wrench ``[F (N); M (N m)]`` (world) on the end effector at E's origin: ``(body wrench (6,), joint torques (n,))``.

    The base feels ``[F; r x F + M]`` at B's origin, ``r = p_e - p_b`` (rotated into B), and the joints
    ``J_eb^T [F; M]``, with ``J_eb`` the last ``n`` columns of ``J_gamma`` (eq. (3)-(4): the arm's
    geometric Jacobian in world axes) (virtual work).
    """
    p_e, _, J_gamma, _ = model.clik_kinematics(chi)
    R = base_rotation(chi)
    F = np.asarray(wrench[:3], dtype=float)
    M = np.asarray(wrench[3:], dtype=float)
    r = np.asarray(p_e) - np.asarray(chi[:3])
    w = np.concatenate((R.T @ F, R.T @ (np.cross(r, F) + M)))
    tau = np.asarray(J_gamma)[:, 4:].T @ np.concatenate((F, M))
    return w, tau


def link_drag_loads(model, chi, dchi, wind, coefficients) -> tuple[np.ndarray, np.ndarray]:
    """The quadratic drag of the arm links at their centres of mass: ``(body wrench (6,), joint torques (n,))``.

    ``v_i = R_b^T (dp_b/dt - wind) + omega_B x c_i + Jc_i dq`` (B axes; ``c_i``, ``Jc_i`` from the
    ``link_points`` kernel), ``F_i = -coefficients_i |v_i| v_i``; it enters as ``[F_i; c_i x F_i]`` on
    the base at B's origin and ``Jc_i^T F_i`` on the joints (virtual work).
    """
    n = len(coefficients)
    c, J = model.link_points(chi)
    R = base_rotation(chi)
    vb = R.T @ (np.asarray(dchi[:3]) - wind)
    om = body_rates(chi, dchi)
    dq = np.asarray(dchi[6:], dtype=float)
    w = np.zeros(6)
    tau = np.zeros(n)
    for i in range(n):
        if not coefficients[i] > 0.0:
            continue
        r = c[:, i]
        Ji = J[3 * i:3 * i + 3]
        v = vb + np.cross(om, r) + Ji @ dq
        F = -coefficients[i] * math.sqrt(float(v @ v)) * v
        w[:3] += F
        w[3:] += np.cross(r, F)
        tau += Ji.T @ F
    return w, tau


class PlantConditions:
    """The Python loop's side of a :class:`PreparedConditions`: measurement and plant of each period."""

    def __init__(self, model, prep: PreparedConditions):
        self.model = model
        self.p = prep
        self.nq = int(model.nq)
        self.n = self.nq - 6
        self.history = np.zeros((prep.delay + 1, 2 * self.nq))
        self.zero = np.zeros(3)

    def measure(self, k: int, chi, dchi) -> tuple[np.ndarray, np.ndarray]:
        """``(chi_m, dchi_m)`` of period k (call once per period, in order)."""
        D = self.p.delay
        self.history[k % (D + 1)] = np.concatenate((chi, dchi))
        y = self.history[(k - D if k >= D else 0) % (D + 1)].copy()
        if self.p.noise is not None:
            y = y + self.p.noise[k]
        q = self.p.quantum
        on = q > 0
        y[on] = q[on] * np.floor(y[on] / q[on] + 0.5)
        return y[:self.nq], y[self.nq:]

    def _env(self, k):
        p = self.p
        wind = p.wind[k] if p.wind is not None else self.zero
        wrench = p.wrench[k] if p.wrench is not None else None
        locked = p.joint_locked[k] if p.joint_locked is not None else None
        return wind, wrench, locked

    def wrench(self, k: int, chi, dchi, *, thrust=None) -> np.ndarray:
        """The body wrench of period k at this state (drag, rotor drag, the faults' force).

        ``thrust``: (nr,) the thrusts the rotors produce (N, the rotor plant), which scale the rotor
        drag; None: the rotors at hover (the ideal plant).
        """
        p = self.p
        wind, wrench, _ = self._env(k)
        rotors = getattr(self.model, "rotors", None) if p.rotor_drag > 0.0 else None
        return external_wrench(chi, dchi, wind, p.drag, wrench, rotor_drag=p.rotor_drag,
                               rotor_position=p.rotor_position, rotor_axis=p.rotor_axis, rotor_thrust=thrust,
                               hover_thrust=rotors.hover_thrust if rotors is not None else 0.0)

    def loads(self, k: int, chi, dchi, c, *, thrust=None) -> tuple[np.ndarray, np.ndarray]:
        """``(w, c)``: the body wrench of period k and the commands with the link drag's joint torques added."""
        w = self.wrench(k, chi, dchi, thrust=thrust)
        if self.p.ee_wrench is not None:
            ew, tau = ee_wrench_loads(self.model, chi, self.p.ee_wrench[k])
            c = np.array(c, dtype=float)
            c[4:] += tau
            w = w + ew
        if self.p.link_drag is None:
            return w, c
        wind = self._env(k)[0]
        lw, tau = link_drag_loads(self.model, chi, dchi, wind, self.p.link_drag)
        c = np.array(c, dtype=float)
        c[4:] += tau
        return w + lw, c

    def known(self, k: int):
        """The rotors' effectiveness the allocation is told in period k (nr,), or None (all whole)."""
        e = self.p.rotor_known
        return None if e is None else e[k]

    def effectiveness(self, k: int):
        """The rotors' shares of their thrust in period k (nr,), or None (all whole)."""
        e = self.p.rotor_effectiveness
        return None if e is None else e[k]

    def _lock_columns(self, chi, dchi, c, w, a, locked):
        idx = [j for j in range(self.n) if locked[j] != 0.0]
        cols = []
        for j in idx:
            cj = c.copy()
            cj[4 + j] += 1.0
            cols.append(self.model.fd_external(chi, dchi, cj, w) - a)
        return idx, np.array(cols).T if cols else None

    @staticmethod
    def _project(idx, S, x):
        rows = [6 + j for j in idx]
        lam = np.linalg.solve(S[rows, :], -x[rows])
        x = x + S @ lam
        x[rows] = 0.0
        return x

    def accel(self, k: int, chi, dchi, c, extra=None, *, thrust=None) -> np.ndarray:
        """The plant's ``ddchi`` in period k under commands ``c`` (the C's ``stage_fd``).

        ``extra``: a body wrench (6,) added to the external one (the rotors' lateral force);
        ``thrust``: (nr,) the thrusts produced (N), which scale the rotor drag (None: at hover).
        """
        _, _, locked = self._env(k)
        w, c = self.loads(k, chi, dchi, c, thrust=thrust)
        if extra is not None:
            w = w + extra
        a = self.model.fd_external(chi, dchi, c, w)
        if locked is not None and np.any(locked != 0.0):
            idx, S = self._lock_columns(chi, dchi, c, w, a, locked)
            a = self._project(idx, S, a)
        return a

    def plant_commands(self, k: int, chi, dchi, c) -> tuple[np.ndarray, np.ndarray]:
        """``(c_plant, dchi)``: the commands with the torque limits, dchi after a lock's engaging impulse."""
        c = np.array(c, dtype=float)
        p = self.p
        if p.joint_torque_max is not None:
            lim = p.joint_torque_max[k]
            tau = c[4:]
            tau = np.where(tau > lim, lim, tau)
            c[4:] = np.where(tau < -lim, -lim, tau)
        if p.joint_locked is not None:
            row = p.joint_locked[k]
            prev = p.joint_locked[k - 1] if k > 0 else np.zeros(self.n)
            if np.any((row != 0.0) & ~(prev != 0.0)):
                locked = self._env(k)[2]
                w = self.wrench(k, chi, dchi)
                a = self.model.fd_external(chi, dchi, c, w)
                idx, S = self._lock_columns(chi, dchi, c, w, a, locked)
                dchi = self._project(idx, S, np.array(dchi, dtype=float))
        return c, dchi
