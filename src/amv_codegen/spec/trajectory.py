"""End-effector references as functions of time (``[trajectory]``): the ``x_ed(t)``, ``dx_ed(t)`` of eq. (10).

Eq. (10) is a tracking law, ``dgamma_r = J_gamma^+ T_A(phi_er) (dx_ed + K e) - J_gamma^+ J_sigma dsigma_b``:
with the feed-forward ``dx_ed`` the CLIK error obeys ``de = -K e`` (the paper's derivation), so a
trajectory is followed without the lag ``dx_ed / K`` of a set-point law.  Four kinds:

``file``
    A CSV file, header ``t,x,y,z,yaw,pitch,roll`` (s; EE position in m, ZYX angles in rad, world
    frame), optionally the rates ``dx,dy,dz,dyaw,dpitch,droll`` (m/s, rad/s).  The pose is
    linearly interpolated between rows; without rate columns the rates are those of the
    waypoint curve (kind ``waypoints``) through the rows.  Angles are taken as written (not
    unwrapped): a yaw crossing +-pi must be written continuous.
``waypoints``
    ``[[trajectory.waypoint]]`` tables with ``t`` (s), ``position`` (3, m) and ``euler`` (3, rad,
    default zeros), joined per coordinate by quintic segments (:func:`quintic`, the minimum-jerk
    polynomial for the boundary values).  The velocity at the first and last waypoint is zero;
    at an interior waypoint it is the slope at the middle point of the parabola through it and
    its two neighbours, ``(h_b s_a + h_a s_b) / (h_a + h_b)`` (``s_a``, ``s_b`` the slopes and
    ``h_a``, ``h_b`` the durations of the segments before and after), or zero where the two
    slopes differ in sign or one is zero (the curve does not overshoot a waypoint where the
    motion turns or holds: a pick-and-place hold is two waypoints at the same pose).  The
    acceleration at every waypoint is zero, so the curve is continuous through acceleration.
``circle``
    ``center`` (3, m), ``radius`` (m), ``period`` (s), ``phase`` (rad), ``plane`` (``"xy"``,
    ``"yz"`` or ``"zx"``: counter-clockwise about the third axis), ``euler`` (fixed attitude),
    ``start`` (s) and ``turns`` (default: forever).  Exact rates.
``lissajous``
    ``center`` (3), ``amplitude`` (3, m), ``frequency`` (3, Hz), ``phase`` (3, rad), ``euler``,
    ``start``, ``duration`` (s, default forever): ``p_i = c_i + A_i sin(2 pi f_i (t - start) + phase_i)``.
    Exact rates.

Before the start and after the end every kind holds its first or last pose with zero rate.
``feedforward = false`` (every kind) zeroes the rates: eq. (10) as a set-point law on a moving
target, for comparison.  One method, :meth:`Trajectory.sample`, gives the samples; the simulator
evaluates it once at the control instants of a run (``k Tc``) and both loops read row ``k``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from amv_codegen.spec import files
from amv_codegen.spec.scenario import MAX_POSITION, check_pose_target
from amv_codegen.spec.validate import ConfigError, check

__all__ = ["Trajectory", "SampledTrajectory", "WaypointTrajectory", "CircleTrajectory", "LissajousTrajectory",
           "KINDS", "CSV_POSE_COLUMNS", "CSV_RATE_COLUMNS", "load_csv", "trajectory_from_dict", "load_trajectory",
           "quintic", "waypoint_velocities"]

#: the CSV's required columns (s, m, rad) and its optional rate columns (m/s, rad/s)
CSV_POSE_COLUMNS = ("t", "x", "y", "z", "yaw", "pitch", "roll")
CSV_RATE_COLUMNS = ("dx", "dy", "dz", "dyaw", "dpitch", "droll")

#: largest |rate| a reference may have (m/s, rad/s); far below the controller's input bound
MAX_REFERENCE_RATE = 1.0e2

_PLANES = {"xy": (0, 1), "yz": (1, 2), "zx": (2, 0)}


# --------------------------------------------------------------------------- the curve


def quintic(p0, v0, a0, p1, v1, a1, T) -> np.ndarray:
    """Coefficients ``c`` (6, ...) of ``p(s) = sum_j c_j s^j`` on ``0 <= s <= T`` with the given end values.

    The quintic is the minimum-jerk curve for its boundary position, velocity and acceleration
    (the Euler-Lagrange equation of the integral of the squared jerk is ``p^(6) = 0``).
    Arguments broadcast (arrays of segments and coordinates).
    """
    d = p1 - p0
    T2, T3 = T * T, T * T * T
    c3 = (20.0 * d - (8.0 * v1 + 12.0 * v0) * T - (3.0 * a0 - a1) * T2) / (2.0 * T3)
    c4 = (-30.0 * d + (14.0 * v1 + 16.0 * v0) * T + (3.0 * a0 - 2.0 * a1) * T2) / (2.0 * T3 * T)
    c5 = (12.0 * d - 6.0 * (v1 + v0) * T - (a1 - a0) * T2) / (2.0 * T3 * T2)
    return np.stack(np.broadcast_arrays(p0, v0, 0.5 * a0, c3, c4, c5))


def waypoint_velocities(t: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The velocities at the waypoints (``t`` (M,), ``p`` (M, 6)) -> (M, 6); see the module notes."""
    v = np.zeros_like(p)
    if t.size > 2:
        h = np.diff(t)
        s = np.diff(p, axis=0) / h[:, None]
        ha, hb = h[:-1, None], h[1:, None]
        sa, sb = s[:-1], s[1:]
        mid = (hb * sa + ha * sb) / (ha + hb)
        v[1:-1] = np.where(sa * sb > 0.0, mid, 0.0)
    return v


def _hold_outside(times, t0, t1):
    """``(clipped times, inside mask)``: the times clipped to ``[t0, t1]`` and where they were inside."""
    inside = (times >= t0) & (times <= t1)
    return np.clip(times, t0, t1), inside


def _piecewise_quintic(times, t, p, v):
    """Pose and rate of the quintic segments through ``(t, p, v)`` (zero acceleration at the knots)."""
    M = t.size
    if M == 1:
        return np.repeat(p, times.size, axis=0), np.zeros((times.size, 6))
    tc, inside = _hold_outside(times, t[0], t[-1])
    inside &= times < t[-1]  # the curve ends at rest: the last knot's rate is zero, not a rounding of it
    i = np.clip(np.searchsorted(t, tc, side="right") - 1, 0, M - 2)
    T = (t[1:] - t[:-1])[:, None]
    zero = np.zeros_like(v[:-1])
    c = quintic(p[:-1], v[:-1], zero, p[1:], v[1:], zero, T)  # (6, M-1, 6)
    s = (tc - t[i])[:, None]
    ci = c[:, i, :]  # (6, N, 6)
    pos = ci[0] + s * (ci[1] + s * (ci[2] + s * (ci[3] + s * (ci[4] + s * ci[5]))))
    rate = ci[1] + s * (2.0 * ci[2] + s * (3.0 * ci[3] + s * (4.0 * ci[4] + s * 5.0 * ci[5])))
    rate[~inside] = 0.0
    return pos, rate


# --------------------------------------------------------------------------- kinds


@dataclass(frozen=True)
class Trajectory:
    """Base of the reference kinds: :meth:`sample` and the breakpoints of the tracking metrics.

    Attributes
    ----------
    feedforward : bool
        ``False`` zeroes every rate (eq. (10) without ``dx_ed``).
    source : str or None
        The file it came from (error messages).
    """

    feedforward: bool = field(default=True, kw_only=True)
    source: str | None = field(default=None, kw_only=True, compare=False)

    kind = "trajectory"

    def _sample(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - abstract
        raise NotImplementedError

    def sample(self, times) -> tuple[np.ndarray, np.ndarray]:
        """The reference at ``times``.

        Parameters
        ----------
        times : array_like, shape (N,)
            s.

        Returns
        -------
        x_ed : numpy.ndarray, shape (N, 6)
            ``[p_ed (m); phi_ed (ZYX yaw, pitch, roll, rad)]``.
        dx_ed : numpy.ndarray, shape (N, 6)
            Its time derivative (m/s, rad/s); zeros with ``feedforward = False``.
        """
        times = np.asarray(times, dtype=float).reshape(-1)
        # waypoints too close (1e-300 s apart) overflow to inf/NaN: the caller's finite-rate check reports
        # them in one line, without numpy's RuntimeWarnings before it
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            x, dx = self._sample(times)
        if not self.feedforward:
            dx = np.zeros_like(dx)
        return x, dx

    def breakpoints(self) -> tuple[float, ...]:
        """Times (s) that split the run into the segments of the per-segment tracking metrics."""
        return ()

    def as_dict(self) -> dict:
        """The ``[trajectory]`` table that describes it (plain types)."""
        raise NotImplementedError


@dataclass(frozen=True)
class SampledTrajectory(Trajectory):
    """Rows of a CSV: ``t`` (M,), ``pose`` (M, 6) and optional ``rate`` (M, 6); see the module notes.

    The pose is linear between rows.  The rate is linear between the rows' rates when they were
    given, else that of the waypoint curve through the rows.
    """

    t: np.ndarray = field(default_factory=lambda: np.zeros(1))
    pose: np.ndarray = field(default_factory=lambda: np.zeros((1, 6)))
    rate: np.ndarray | None = None
    path: str | None = None

    kind = "file"

    def __post_init__(self):
        t = np.array(self.t, dtype=float).reshape(-1)
        pose = np.array(self.pose, dtype=float).reshape(t.size, 6)
        src = self.source
        _check_times(src, "trajectory.t", t)
        _check_poses(src, "trajectory", pose)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "pose", pose)
        if self.rate is not None:
            rate = np.array(self.rate, dtype=float).reshape(t.size, 6)
            _check_rates(src, "trajectory.rate", rate)
            object.__setattr__(self, "rate", rate)
        for a in (self.t, self.pose, self.rate):
            if a is not None:
                a.setflags(write=False)

    def _sample(self, times):
        t = self.t
        pos = np.column_stack([np.interp(times, t, self.pose[:, j]) for j in range(6)])
        if self.rate is not None:
            inside = (times >= t[0]) & (times <= t[-1])
            rate = np.column_stack([np.interp(times, t, self.rate[:, j]) for j in range(6)])
            rate[~inside] = 0.0
        else:
            _, rate = _piecewise_quintic(times, t, self.pose, waypoint_velocities(t, self.pose))
        return pos, rate

    def breakpoints(self):
        return (float(self.t[0]), float(self.t[-1]))

    def as_dict(self):
        return {"kind": "file", "file": self.path, "feedforward": self.feedforward}


@dataclass(frozen=True)
class WaypointTrajectory(Trajectory):
    """Waypoints ``t`` (M,), ``pose`` (M, 6) joined by quintic segments; see the module notes."""

    t: np.ndarray = field(default_factory=lambda: np.zeros(1))
    pose: np.ndarray = field(default_factory=lambda: np.zeros((1, 6)))

    kind = "waypoints"

    def __post_init__(self):
        t = np.array(self.t, dtype=float).reshape(-1)
        pose = np.array(self.pose, dtype=float).reshape(t.size, 6)
        _check_times(self.source, "trajectory.waypoint.t", t)
        _check_poses(self.source, "trajectory.waypoint", pose)
        t.setflags(write=False)
        pose.setflags(write=False)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "pose", pose)

    def _sample(self, times):
        return _piecewise_quintic(times, self.t, self.pose, waypoint_velocities(self.t, self.pose))

    def breakpoints(self):
        return tuple(float(v) for v in self.t)

    def as_dict(self):
        return {"kind": "waypoints", "feedforward": self.feedforward,
                "waypoint": [{"t": float(t), "position": p[:3].tolist(), "euler": p[3:].tolist()}
                             for t, p in zip(self.t, self.pose)]}


@dataclass(frozen=True)
class CircleTrajectory(Trajectory):
    """A circle at constant speed; see the module notes.  ``turns = None``: forever."""

    center: tuple = (0.0, 0.0, 0.0)
    radius: float = 0.1
    period: float = 10.0
    phase: float = 0.0
    plane: str = "xy"
    euler: tuple = (0.0, 0.0, 0.0)
    start: float = 0.0
    turns: float | None = None

    kind = "circle"

    def __post_init__(self):
        src = self.source
        put = object.__setattr__
        put(self, "center", check.vector(src, "trajectory.center", self.center, 3))
        put(self, "radius", check.number(src, "trajectory.radius", self.radius, positive=True))
        put(self, "period", check.number(src, "trajectory.period", self.period, positive=True))
        put(self, "phase", check.number(src, "trajectory.phase", self.phase))
        put(self, "euler", check.vector(src, "trajectory.euler", self.euler, 3))
        put(self, "start", check.number(src, "trajectory.start", self.start, nonneg=True))
        if self.turns is not None:
            put(self, "turns", check.number(src, "trajectory.turns", self.turns, positive=True))
        if self.plane not in _PLANES:
            raise ConfigError(src, "trajectory.plane", self.plane, f"expected one of {', '.join(_PLANES)}")
        check_pose_target(src, "trajectory.center", self.center, self.euler)
        if any(abs(c) + self.radius > MAX_POSITION for c in self.center):
            raise ConfigError(src, "trajectory.radius", self.radius, f"the circle leaves +-{MAX_POSITION:g} m")
        if 2.0 * math.pi * self.radius / self.period > MAX_REFERENCE_RATE:
            raise ConfigError(src, "trajectory.period", self.period,
                              f"the speed 2 pi radius / period exceeds {MAX_REFERENCE_RATE:g} m/s")

    @property
    def end(self) -> float:
        """s; ``inf`` without ``turns``."""
        return math.inf if self.turns is None else self.start + self.turns * self.period

    def _sample(self, times):
        tc, inside = _hold_outside(times, self.start, self.end)
        w = 2.0 * math.pi / self.period
        a = w * (tc - self.start) + self.phase
        i, j = _PLANES[self.plane]
        pos = np.tile(np.array(self.center + self.euler), (times.size, 1))
        rate = np.zeros((times.size, 6))
        ca, sa = np.cos(a), np.sin(a)
        pos[:, i] += self.radius * ca
        pos[:, j] += self.radius * sa
        rate[:, i] = (-self.radius * w) * sa
        rate[:, j] = (self.radius * w) * ca
        rate[~inside] = 0.0
        return pos, rate

    def breakpoints(self):
        return (self.start,) + (() if self.turns is None else (self.end,))

    def as_dict(self):
        d = {"kind": "circle", "center": list(self.center), "radius": self.radius, "period": self.period,
             "phase": self.phase, "plane": self.plane, "euler": list(self.euler), "start": self.start,
             "feedforward": self.feedforward}
        if self.turns is not None:
            d["turns"] = self.turns
        return d


@dataclass(frozen=True)
class LissajousTrajectory(Trajectory):
    """``p_i = c_i + A_i sin(2 pi f_i (t - start) + phase_i)``, fixed attitude; ``duration = None``: forever."""

    center: tuple = (0.0, 0.0, 0.0)
    amplitude: tuple = (0.1, 0.1, 0.0)
    frequency: tuple = (0.1, 0.2, 0.0)
    phase: tuple = (0.0, 0.0, 0.0)
    euler: tuple = (0.0, 0.0, 0.0)
    start: float = 0.0
    duration: float | None = None

    kind = "lissajous"

    def __post_init__(self):
        src = self.source
        put = object.__setattr__
        put(self, "center", check.vector(src, "trajectory.center", self.center, 3))
        put(self, "amplitude", check.vector(src, "trajectory.amplitude", self.amplitude, 3, nonneg=True))
        put(self, "frequency", check.vector(src, "trajectory.frequency", self.frequency, 3, nonneg=True))
        put(self, "phase", check.vector(src, "trajectory.phase", self.phase, 3))
        put(self, "euler", check.vector(src, "trajectory.euler", self.euler, 3))
        put(self, "start", check.number(src, "trajectory.start", self.start, nonneg=True))
        if self.duration is not None:
            put(self, "duration", check.number(src, "trajectory.duration", self.duration, positive=True))
        check_pose_target(src, "trajectory.center", self.center, self.euler)
        if any(abs(c) + a > MAX_POSITION for c, a in zip(self.center, self.amplitude)):
            raise ConfigError(src, "trajectory.amplitude", list(self.amplitude), f"the curve leaves +-{MAX_POSITION:g} m")
        if any(2.0 * math.pi * f * a > MAX_REFERENCE_RATE for f, a in zip(self.frequency, self.amplitude)):
            raise ConfigError(src, "trajectory.frequency", list(self.frequency),
                              f"a speed 2 pi f A exceeds {MAX_REFERENCE_RATE:g} m/s")

    @property
    def end(self) -> float:
        return math.inf if self.duration is None else self.start + self.duration

    def _sample(self, times):
        tc, inside = _hold_outside(times, self.start, self.end)
        s = (tc - self.start)[:, None]
        w = 2.0 * math.pi * np.array(self.frequency)
        A = np.array(self.amplitude)
        a = w * s + np.array(self.phase)
        pos = np.tile(np.array(self.center + self.euler), (times.size, 1))
        rate = np.zeros((times.size, 6))
        pos[:, :3] += A * np.sin(a)
        rate[:, :3] = A * w * np.cos(a)
        rate[~inside] = 0.0
        return pos, rate

    def breakpoints(self):
        return (self.start,) + (() if self.duration is None else (self.end,))

    def as_dict(self):
        d = {"kind": "lissajous", "center": list(self.center), "amplitude": list(self.amplitude),
             "frequency": list(self.frequency), "phase": list(self.phase), "euler": list(self.euler),
             "start": self.start, "feedforward": self.feedforward}
        if self.duration is not None:
            d["duration"] = self.duration
        return d


KINDS = {"file": SampledTrajectory, "waypoints": WaypointTrajectory, "circle": CircleTrajectory,
         "lissajous": LissajousTrajectory}


# --------------------------------------------------------------------------- checks


def _check_times(src, name, t):
    if t.size < 1:
        raise ConfigError(src, name, [], "expected at least one row")
    if not np.all(np.isfinite(t)):
        raise ConfigError(src, name, t.tolist(), "times must be finite")
    if t.size > 1 and not np.all(np.diff(t) > 0.0):
        i = int(np.flatnonzero(np.diff(t) <= 0.0)[0])
        raise ConfigError(src, f"{name}[{i + 1}]", float(t[i + 1]), f"times must increase (previous {t[i]:g})")


def _check_poses(src, name, pose):
    for i, row in enumerate(pose):
        if not np.all(np.isfinite(row)):
            raise ConfigError(src, f"{name}[{i}]", row.tolist(), "expected finite numbers")
        check_pose_target(src, f"{name}[{i}].position", row[:3], (0.0, 0.0, 0.0))
        check_pose_target(src, f"{name}[{i}].euler", (0.0, 0.0, 0.0), row[3:])


def _check_rates(src, name, rate):
    bad = ~np.isfinite(rate) | (np.abs(rate) > MAX_REFERENCE_RATE)
    if bad.any():
        i = int(np.flatnonzero(bad.any(axis=1))[0])
        raise ConfigError(src, f"{name}[{i}]", rate[i].tolist(),
                          f"rates must be finite and within +-{MAX_REFERENCE_RATE:g} (m/s, rad/s)")


# --------------------------------------------------------------------------- readers


def load_csv(path, *, feedforward: bool = True) -> SampledTrajectory:
    """Read a reference CSV (see the module notes): one line per row, ``#`` comment lines and blank lines skipped.

    A regular file of at most :data:`~amv_codegen.spec.files.TABLE_FILE_LIMIT` bytes; the rows are
    parsed in C a chunk at a time and checked as arrays (a chunk with a bad row is read again line
    by line, to name it).

    Raises
    ------
    ConfigError
        One line naming the file, the line and column, and the value.
    """
    path = Path(path)
    try:
        raw = files.read_input(path, field="trajectory.file", limit=files.TABLE_FILE_LIMIT)
    except files.InputFileError as exc:
        raise ConfigError(path, "<file>", str(path), exc.problem) from None
    except OSError as exc:
        raise ConfigError(path, "<file>", str(path), f"cannot read: {exc.strerror}") from None
    cols: list[str] | None = None
    blocks, numbers = [], []
    for start, chunk in files.line_chunks(raw):
        keep = [(start + i, ln) for i, ln in enumerate(map(bytes.strip, chunk)) if ln and not ln.startswith(b"#")]
        if cols is None:
            if not keep:
                continue
            (hline, hraw), keep = keep[0], keep[1:]
            try:
                header = hraw.decode("utf-8")
            except UnicodeDecodeError:
                raise ConfigError(path, "<file>", path.name, "not a UTF-8 text file") from None
            cols = _csv_columns(path, hline, header)
        block = files.numeric_rows([ln for _, ln in keep], len(cols))
        if block is None or not np.isfinite(block).all():
            block = _csv_rows(path, keep, cols)
        blocks.append(block)
        numbers.append(np.fromiter((i for i, _ in keep), dtype=np.int64, count=len(keep)))
    if cols is None:
        raise ConfigError(path, "<header>", "", f"empty file: expected the header {','.join(CSV_POSE_COLUMNS)}")
    data = np.concatenate(blocks)
    linenos = np.concatenate(numbers)
    if not data.shape[0]:
        raise ConfigError(path, "<rows>", 0, "expected at least one row after the header")
    has_rate = CSV_RATE_COLUMNS[0] in cols
    idx = {c: i for i, c in enumerate(cols)}
    t = data[:, idx["t"]]
    d = np.diff(t)
    if d.size and not np.all(d > 0.0):
        r = int(np.flatnonzero(~(d > 0.0))[0]) + 1
        raise ConfigError(path, f"line {linenos[r]}, column t", float(t[r]), f"times must increase (previous {t[r - 1]:g})")
    pose = data[:, [idx[c] for c in CSV_POSE_COLUMNS[1:]]]
    # the rows checked as arrays; the first bad one (if any) again alone, for its message
    bad = ((np.abs(pose[:, :3]) > MAX_POSITION).any(axis=1) | ~(np.abs(pose[:, 4]) < math.pi / 2)
           | (np.abs(pose[:, 3:]) > MAX_POSITION).any(axis=1))
    for r in np.flatnonzero(bad)[:1]:
        try:
            _check_poses(path, f"line {linenos[r]}", pose[r:r + 1])
        except ConfigError as exc:
            raise ConfigError(path, f"line {linenos[r]}", pose[r].tolist(), exc.problem) from None
    rate = data[:, [idx[c] for c in CSV_RATE_COLUMNS]] if has_rate else None
    if rate is not None:
        bad = ~(np.abs(rate) <= MAX_REFERENCE_RATE)
        if bad.any():
            r = int(np.flatnonzero(bad.any(axis=1))[0])
            raise ConfigError(path, f"line {linenos[r]}", rate[r].tolist(),
                              f"rates must be within +-{MAX_REFERENCE_RATE:g} (m/s, rad/s)")
    return SampledTrajectory(t=t, pose=pose, rate=rate, path=str(path), feedforward=feedforward, source=str(path))


def _csv_columns(path: Path, hline: int, header: str) -> list[str]:
    """The columns of a reference CSV's header line (ConfigError naming the line otherwise)."""
    cols = [c.strip() for c in header.split(",")]
    allowed = CSV_POSE_COLUMNS + CSV_RATE_COLUMNS
    for c in cols:
        if c not in allowed:
            raise ConfigError(path, f"line {hline} (header)", c, f"unknown column (allowed: {', '.join(allowed)})")
    if len(set(cols)) != len(cols):
        dup = next(c for c in cols if cols.count(c) > 1)
        raise ConfigError(path, f"line {hline} (header)", dup, "column given twice")
    missing = [c for c in CSV_POSE_COLUMNS if c not in cols]
    if missing:
        raise ConfigError(path, f"line {hline} (header)", header, f"missing column(s) {', '.join(missing)}")
    has_rate = [c for c in CSV_RATE_COLUMNS if c in cols]
    if has_rate and len(has_rate) != len(CSV_RATE_COLUMNS):
        raise ConfigError(path, f"line {hline} (header)", header,
                          f"rate columns are all or none: missing {', '.join(c for c in CSV_RATE_COLUMNS if c not in cols)}")
    return cols


def _csv_rows(path: Path, lines: list, cols: list[str]) -> np.ndarray:
    """Rows ``[(line number, bytes), ...]`` of a reference CSV one by one: what names the first bad cell."""
    data = np.empty((len(lines), len(cols)))
    for r, (lineno, raw) in enumerate(lines):
        try:
            ln = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise ConfigError(path, f"line {lineno}", raw[:80], "not UTF-8 text") from None
        cells = ln.split(",")
        if len(cells) != len(cols):
            raise ConfigError(path, f"line {lineno}", ln, f"expected {len(cols)} values ({','.join(cols)}), got {len(cells)}")
        for c, cell in enumerate(cells):
            try:
                v = float(cell)
            except ValueError:
                raise ConfigError(path, f"line {lineno}, column {cols[c]}", cell.strip(), "expected a number") from None
            if not math.isfinite(v):
                raise ConfigError(path, f"line {lineno}, column {cols[c]}", cell.strip(), "must be finite")
            data[r, c] = v
    return data


_COMMON = ("kind", "feedforward")
_KEYS = {
    "file": _COMMON + ("file",),
    "waypoints": _COMMON + ("waypoint",),
    "circle": _COMMON + ("center", "radius", "period", "phase", "plane", "euler", "start", "turns"),
    "lissajous": _COMMON + ("center", "amplitude", "frequency", "phase", "euler", "start", "duration"),
}


def trajectory_from_dict(data: Mapping, *, source: str | Path | None = None,
                         base_dir: str | Path | None = None) -> Trajectory:
    """A :class:`Trajectory` from a ``[trajectory]`` table.

    Parameters
    ----------
    data : mapping
        ``kind`` and the keys of that kind (module notes).
    source : str or Path, optional
        The file of the table (error messages).
    base_dir : str or Path, optional
        Directory a relative ``file`` is taken from (the TOML's); default the current one.

    Raises
    ------
    ConfigError
    """
    src = None if source is None else str(source)
    data = check.table(src, "trajectory", data)
    kind = data.get("kind")
    if kind not in KINDS:
        raise ConfigError(src, "trajectory.kind", kind, f"expected one of {', '.join(KINDS)}")
    check.keys(src, "trajectory", data, _KEYS[kind])
    ff = data.get("feedforward", True)
    if not isinstance(ff, bool):
        raise ConfigError(src, "trajectory.feedforward", ff, "expected true or false")
    if kind == "file":
        f = data.get("file")
        if not isinstance(f, (str, Path)) or not str(f).strip():
            raise ConfigError(src, "trajectory.file", f, "expected the path of a CSV file")
        p = Path(f)
        if not p.is_absolute() and base_dir is not None:
            p = Path(base_dir) / p
        return load_csv(p, feedforward=ff)
    if kind == "waypoints":
        wps = data.get("waypoint")
        if not isinstance(wps, list) or not wps:
            raise ConfigError(src, "trajectory.waypoint", wps, "expected [[trajectory.waypoint]] tables (t, position, euler)")
        ts, poses = [], []
        for i, w in enumerate(wps):
            name = f"trajectory.waypoint[{i}]"
            w = check.table(src, name, w)
            check.keys(src, name, w, ("t", "position", "euler"), required=("t", "position"))
            ts.append(check.number(src, f"{name}.t", w["t"], nonneg=True))
            poses.append(check.vector(src, f"{name}.position", w["position"], 3)
                         + check.vector(src, f"{name}.euler", w.get("euler", [0.0, 0.0, 0.0]), 3))
        return WaypointTrajectory(t=np.array(ts), pose=np.array(poses), feedforward=ff, source=src)
    kw = {k: v for k, v in data.items() if k not in _COMMON}
    for k, v in kw.items():
        if isinstance(v, list):
            kw[k] = tuple(v)
    try:
        return KINDS[kind](**kw, feedforward=ff, source=src)
    except TypeError as exc:  # a wrong type TOML let through (a table for a number)
        raise ConfigError(src, "trajectory", dict(data), f"invalid values: {exc}") from None


def load_trajectory(path, *, feedforward: bool | None = None) -> Trajectory:
    """A trajectory file: a CSV (``.csv``), or a TOML with a ``[trajectory]`` table.

    ``feedforward`` overrides the file's setting when given.

    Raises
    ------
    ConfigError
    """
    import tomllib

    path = Path(path)
    if path.suffix.lower() == ".csv":
        return load_csv(path, feedforward=True if feedforward is None else feedforward)
    try:
        data = tomllib.loads(files.read_input(path, field="--trajectory").decode("utf-8"))
    except files.InputFileError as exc:
        raise ConfigError(path, "<file>", str(path), exc.problem) from None
    except OSError as exc:
        raise ConfigError(path, "<file>", str(path), f"cannot read: {exc.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(path, "<toml>", path.name, f"not valid TOML or CSV (a CSV needs the .csv suffix): {exc}") from None
    if "trajectory" not in data:
        raise ConfigError(path, "trajectory", None, "missing [trajectory] table")
    tr = trajectory_from_dict(data["trajectory"], source=path, base_dir=path.parent)
    if feedforward is not None and feedforward != tr.feedforward:
        from dataclasses import replace

        tr = replace(tr, feedforward=feedforward)
    return tr
