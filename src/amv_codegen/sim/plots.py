"""Figures of a simulation run (matplotlib, Agg canvas, no display needed).

``fig4_ee_position_error.png``
    The paper's Figure 4: the end-effector position error ``p_ed - p_e``
    (x, y, z and the norm, m), with a second panel of the norm on a log
    scale and the 1 cm / 1 mm levels.  A run that tracks a trajectory
    (``Result.reference``) gets a first panel more: the desired position
    ``p_ed`` (dashed) and the actual ``p_e`` (solid) per axis.
``fig5_ee_attitude_error.png``
    The paper's Figure 5: the end-effector attitude error ``phi_ed - phi_e``
    (yaw, pitch, roll; mrad, or rad for large errors) over the run, below it
    the first seconds enlarged (the transient) and the magnitudes on a log
    scale (where yaw and roll, both near zero, separate).  Yaw is drawn
    dashed over a wider roll line, so neither hides the other.  A trajectory
    run gets a first panel more: desired ``phi_ed`` (dashed) and actual
    ``phi_e`` (solid) angles.  Set-point runs keep the figures as they were.
``base_and_joints.png``
    Base position (m), base attitude (ZYX angles) and the arm's joint
    coordinates (rad for revolute joints, m for prismatic ones).

The figures are drawn on :class:`matplotlib.figure.Figure` objects with an
explicit Agg canvas, so importing this module never touches pyplot or the
global backend.  They are cheap to draw: every curve is thinned to at most
:data:`MAX_POINTS` points keeping its envelope (:func:`_decimate`, the same
picture at the figure's resolution), and the axes are placed with fixed
margins instead of a layout engine (which drew every figure twice).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import LogFormatterSciNotation

# the figures' file names (FIGURE_FILES, ROTOR_FIGURE) live with the run directory's, importable without matplotlib
from amv_codegen.sim.runfiles import FIGURE_FILES, ROTOR_FIGURE, figure_files

__all__ = [
    "FIGURE_FILES",
    "FIGURE_MAKERS",
    "ROTOR_FIGURE",
    "figure_rotor_thrusts",
    "plot_rotor_thrusts",
    "figure_makers",
    "MAX_POINTS",
    "TRANSIENT_WINDOW",
    "figure_ee_position_error",
    "figure_ee_attitude_error",
    "figure_base_and_joints",
    "plot_ee_position_error",
    "plot_ee_attitude_error",
    "plot_base_and_joints",
    "write_plots",
    "warm_up",
]

#: Longer curves are thinned to about this many points (min and max of each bucket, see :func:`_decimate`).
MAX_POINTS = 4000
_DPI = 120


_SUBSCRIPT = str.maketrans("0123456789", "\u2080\u2081\u2082\u2083\u2084\u2085\u2086\u2087\u2088\u2089")
_SUPERSCRIPT = str.maketrans("-0123456789", "\u207b\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077\u2078\u2079")
#: matplotlib's log tick label, ``$\mathdefault{[m\times]b^{e}}$``.
_MATH_POWER = re.compile(r"^\$\\mathdefault\{(?:([0-9.]+)\\times\s*)?([0-9]+)\^\{(-?[0-9]+)\}\}\$$")


class _PlainLogFormatter(LogFormatterSciNotation):
    """matplotlib's log-axis labels (10⁻³, 2×10⁻¹) as plain Unicode text.

    The same labels on the same ticks, without mathtext: parsing every tick label
    as mathtext was a third of the time of drawing the figures.  A label of
    another form stays as matplotlib writes it.
    """

    def __call__(self, x, pos=None):
        label = super().__call__(x, pos)
        m = _MATH_POWER.match(label)
        if m is None:
            return label
        mantissa, base, exponent = m.groups()
        return (f"{mantissa}\u00d7" if mantissa else "") + base + exponent.translate(_SUPERSCRIPT)


def _log_y(ax) -> None:
    """Log scale on ``ax``'s y axis, its tick labels in plain text (:class:`_PlainLogFormatter`)."""
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(_PlainLogFormatter())
    ax.yaxis.set_minor_formatter(_PlainLogFormatter(labelOnlyBase=False))  # as matplotlib sets them


def _decimate(t: np.ndarray, y: np.ndarray, max_points: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Thin one curve for drawing, keeping its envelope.

    The samples are cut into about ``max_points / 2`` consecutive buckets and
    each bucket keeps its minimum and its maximum (in time order), so fast
    oscillations keep their true amplitude on the plot.  The first and last
    samples are always kept.

    Parameters
    ----------
    t, y : numpy.ndarray, shape (N,)
    max_points : int, optional
        Default :data:`MAX_POINTS`.

    Returns
    -------
    tuple of numpy.ndarray
        ``(t_kept, y_kept)``; the input itself when ``N <= max_points``.
    """
    max_points = MAX_POINTS if max_points is None else int(max_points)
    n = t.size
    if n <= max_points:
        return t, y
    step = int(np.ceil(n / max(1, max_points // 2)))
    m = (n // step) * step
    yb = y[:m].reshape(-1, step)
    base = np.arange(yb.shape[0]) * step
    keep = np.concatenate((base + np.argmin(yb, axis=1), base + np.argmax(yb, axis=1), np.arange(m, n), [0, n - 1]))
    idx = np.unique(keep)
    return t[idx], y[idx]


#: Fixed margins of the figures (fractions of the figure), room for the tick and axis labels.
_MARGINS = {"left": 0.1, "right": 0.98, "bottom": 0.07, "top": 0.94, "hspace": 0.28, "wspace": 0.25}
#: How much of the start the transient panel of Figure 5 shows, s.
TRANSIENT_WINDOW = 2.0


def warm_up() -> None:
    """Build matplotlib's mathtext parser and load its fonts now (~0.05-0.1 s of CPU), e.g. before forking.

    The first mathtext label of a process pays for both; processes forked afterwards
    (:func:`amv_codegen.sim.rundir.write_run` draws figures in children) inherit them instead
    of each paying again.  The figures are the same with or without it.
    """
    from matplotlib.font_manager import FontProperties
    from matplotlib.mathtext import MathTextParser

    MathTextParser("agg").parse(r"$\|p_{ed} - p_e\|$", dpi=_DPI, prop=FontProperties())


def _blank_figure(height: float) -> Figure:
    """An 8 in wide figure on an Agg canvas with the fixed :data:`_MARGINS`."""
    fig = Figure(figsize=(8.0, height), dpi=_DPI)
    FigureCanvasAgg(fig)
    # margins scaled to the height: the labels' room in inches stays the same
    fig.subplots_adjust(**dict(_MARGINS, bottom=_MARGINS["bottom"] * 8.0 / height,
                               top=1.0 - (1.0 - _MARGINS["top"]) * 8.0 / height))
    return fig


def _new_figure(rows: int, height: float) -> tuple[Figure, list]:
    fig = _blank_figure(height)
    axes = [fig.add_subplot(rows, 1, i + 1) for i in range(rows)]
    for ax in axes[1:]:
        ax.sharex(axes[0])
    return fig, axes


def _decorate(fig: Figure, axes, result) -> Figure:
    t_div = _divergence_time(result)
    for ax in axes:
        ax.grid(True, alpha=0.3)
        if t_div is not None:
            ax.axvline(t_div, color="red", linestyle=":", linewidth=1.0)
    if t_div is not None:
        axes[0].text(
            0.99, 0.95, f"diverged at t = {t_div:.4g} s", transform=axes[0].transAxes,
            ha="right", va="top", color="red", fontsize=8,
        )
    axes[-1].set_xlabel("time t [s]")
    return fig


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # zlib level 3 instead of Pillow's 6: a tenth larger files, written faster
    fig.savefig(path, pil_kwargs={"compress_level": 3})
    return path


def _divergence_time(result) -> float | None:
    if getattr(result, "status", "ok") != "diverged":
        return None
    t = np.asarray(result.t, dtype=float)
    return float(t[-1]) if t.size else None


def _angle_scale(values: np.ndarray) -> tuple[float, str]:
    """``(1000, 'mrad')`` for angles under 0.2 rad, else ``(1, 'rad')``."""
    finite = values[np.isfinite(values)]
    peak = float(np.max(np.abs(finite))) if finite.size else 0.0
    return (1000.0, "mrad") if peak < 0.2 else (1.0, "rad")


def _joint_units(result, n: int) -> tuple[str, ...]:
    """``"rad"`` or ``"m"`` per arm joint (``Result.joint_units``; revolute when the result does not say)."""
    units = tuple(getattr(result, "joint_units", ()))
    return (units + ("rad",) * n)[:n]


def figure_ee_position_error(result) -> Figure:
    """Draw the paper's Figure 4, the end-effector position error.

    Parameters
    ----------
    result : Result
        Needs ``t`` (N,) and ``ee_pos_err`` (N, 3) (``p_ed - p_e``, m); with a
        ``reference`` (a trajectory run) also ``ee_pos_ref`` and ``ee_pos`` (N, 3), m,
        drawn in a first panel.

    Returns
    -------
    matplotlib.figure.Figure
        On an Agg canvas (``fig.savefig`` works without a display).
    """
    t = np.asarray(result.t, dtype=float)
    err = np.asarray(result.ee_pos_err, dtype=float).reshape(t.size, 3)
    norm = np.linalg.norm(err, axis=1)
    if _tracks(result):
        fig, (axr, ax, axlog) = _new_figure(3, 9.0)
        _desired_and_actual(axr, t, np.asarray(result.ee_pos_ref, dtype=float).reshape(t.size, 3),
                            np.asarray(result.ee_pos, dtype=float).reshape(t.size, 3), ("x", "y", "z"), 1.0)
        axr.set_ylabel("EE position [m]")
        axr.set_title("End-effector position, desired (dashed) and actual, and its error (paper, Figure 4)")
        axes = [axr, ax, axlog]
    else:
        fig, (ax, axlog) = _new_figure(2, 6.5)
        axes = [ax, axlog]
    for k, (label, style) in enumerate(zip(("$e_x$", "$e_y$", "$e_z$"), ("-", (0, (5, 3)), "-"))):
        ax.plot(*_decimate(t, err[:, k]), color=f"C{k}", linestyle=style, linewidth=1.2, label=label)
    ax.plot(*_decimate(t, norm), color="k", linewidth=1.2, linestyle="--", label=r"$\|e_p\|$")
    ax.set_ylabel("EE position error $p_{ed} - p_e$ [m]")
    if len(axes) == 2:
        ax.set_title("End-effector position control error (paper, Figure 4)")
    ax.legend(loc="upper right", ncol=4, fontsize=8)

    positive = np.where(norm > 0.0, norm, np.nan)
    _log_y(axlog)
    axlog.plot(*_decimate(t, positive), color="k", linewidth=1.0, label=r"$\|e_p\|$")
    axlog.axhline(1e-2, color="C3", linestyle="--", linewidth=0.8, label="1 cm")
    axlog.axhline(1e-3, color="C4", linestyle="--", linewidth=0.8, label="1 mm")
    axlog.set_ylabel(r"$\|p_{ed} - p_e\|$ [m] (log scale)")
    axlog.legend(loc="upper right", ncol=3, fontsize=8)
    return _decorate(fig, axes, result)


def _tracks(result) -> bool:
    """The run flew a trajectory (its errors are against a reference per period, ``Result.reference``)."""
    return getattr(result, "reference", None) is not None


def _desired_and_actual(ax, t, desired, actual, names, scale, styles=None) -> None:
    """Each component's desired (dashed, thin) and actual (solid) curve in one colour per component."""
    for k, name in enumerate(names):
        color = f"C{k}" if styles is None else styles[k][1]
        ax.plot(*_decimate(t, scale * desired[:, k]), color=color, linestyle=(0, (4, 2)), linewidth=1.0,
                zorder=3, label=f"{name} desired")
        ax.plot(*_decimate(t, scale * actual[:, k]), color=color, linestyle="-", linewidth=1.6, alpha=0.8,
                zorder=2, label=f"{name} actual")
    ax.legend(loc="upper right", ncol=len(names), fontsize=8)


#: Figure 5's curves: (label, colour, line style, width, z-order).  Yaw and roll both stay near zero on the
#: benchmark: roll is drawn wide and solid underneath, yaw dashed on top, so both remain visible.
_ATTITUDE_STYLES = (
    ("yaw ψ", "C0", (0, (4, 2)), 1.3, 3),
    ("pitch θ", "C1", "-", 1.2, 2),
    ("roll φ", "C2", "-", 2.4, 1),
)


def figure_ee_attitude_error(result) -> Figure:
    """Draw the paper's Figure 5, the end-effector attitude error.

    Three panels: the error over the whole run (as in the paper); the first
    :data:`TRANSIENT_WINDOW` s enlarged; the magnitude of each angle's error
    on a log scale over the whole run.  A trajectory run has a fourth on top:
    the desired and the actual angles.

    Parameters
    ----------
    result : Result
        Needs ``t`` (N,) and ``ee_euler_err`` (N, 3) (``phi_ed - phi_e``
        wrapped, ZYX order yaw, pitch, roll; rad); with a ``reference`` (a
        trajectory run) also ``ee_euler_ref`` and ``ee_euler`` (N, 3), rad, drawn
        in a first panel.

    Returns
    -------
    matplotlib.figure.Figure
        On an Agg canvas (``fig.savefig`` works without a display).
    """
    t = np.asarray(result.t, dtype=float)
    err = np.asarray(result.ee_euler_err, dtype=float).reshape(t.size, 3)
    scale, unit = _angle_scale(err)
    tracking = _tracks(result)
    if tracking:
        fig = _blank_figure(10.0)
        grid = fig.add_gridspec(3, 2, height_ratios=(1.2, 1.2, 1.0))
        axr = fig.add_subplot(grid[0, :])
        ax = fig.add_subplot(grid[1, :], sharex=axr)
        axz = fig.add_subplot(grid[2, 0])
        axlog = fig.add_subplot(grid[2, 1], sharex=axr)
        desired = np.asarray(result.ee_euler_ref, dtype=float).reshape(t.size, 3)
        actual = np.asarray(result.ee_euler, dtype=float).reshape(t.size, 3)
        rscale, runit = _angle_scale(np.concatenate((desired, actual)))
        _desired_and_actual(axr, t, desired, actual, [s[0] for s in _ATTITUDE_STYLES], rscale, _ATTITUDE_STYLES)
        axr.set_ylabel(f"EE attitude [{runit}]")
        axr.set_title("End-effector attitude, desired (dashed) and actual, and its error (paper, Figure 5)")
    else:
        fig = _blank_figure(7.0)
        grid = fig.add_gridspec(2, 2, height_ratios=(1.2, 1.0))
        ax = fig.add_subplot(grid[0, :])
        axz = fig.add_subplot(grid[1, 0])
        axlog = fig.add_subplot(grid[1, 1], sharex=ax)
    window = t.size and t <= (t[0] + TRANSIENT_WINDOW)
    _log_y(axlog)
    for k, (label, color, style, width, z) in enumerate(_ATTITUDE_STYLES):
        kw = {"color": color, "linestyle": style, "linewidth": width, "zorder": z}
        ax.plot(*_decimate(t, scale * err[:, k]), label=label, **kw)
        if t.size:
            axz.plot(*_decimate(t[window], scale * err[window, k]), **kw)
        magnitude = np.abs(scale * err[:, k])
        axlog.plot(*_decimate(t, np.where(magnitude > 0.0, magnitude, np.nan)), **kw)
    ax.set_ylabel(rf"EE attitude error $\phi_{{ed}} - \phi_e$ [{unit}]")
    if not tracking:
        ax.set_title("End-effector attitude control error (paper, Figure 5)")
    ax.legend(loc="best", ncol=3, fontsize=8)
    axz.set_title(f"first {TRANSIENT_WINDOW:g} s", fontsize=9)
    axz.set_ylabel(f"error [{unit}]")
    axlog.set_title("magnitude, log scale", fontsize=9)
    axlog.set_ylabel(f"|error| [{unit}]")
    axz.set_xlabel("time t [s]")
    _decorate(fig, ([axr] if tracking else []) + [ax, axz, axlog], result)
    if t.size:  # after the divergence marker, which would widen it
        axz.set_xlim(t[0], min(t[-1], t[0] + TRANSIENT_WINDOW) if t[-1] > t[0] else t[0] + TRANSIENT_WINDOW)
    return fig


def figure_base_and_joints(result) -> Figure:
    """Draw the base position, base attitude and joint angles.

    Parameters
    ----------
    result : Result
        Needs ``t`` (N,) and ``chi`` (N, 6 + n) = ``[x, y, z, psi, theta,
        phi, q_1 .. q_n]``; with ``q`` (N, 7 + n, a free-flyer run) the base attitude is drawn as its
        quaternion.

    Returns
    -------
    matplotlib.figure.Figure
        On an Agg canvas (``fig.savefig`` works without a display).
    """
    t = np.asarray(result.t, dtype=float)
    chi = np.asarray(result.chi, dtype=float).reshape(t.size, -1)
    fig, (axp, axa, axq) = _new_figure(3, 8.0)
    for k, (label, style) in enumerate(zip(("x", "y", "z"), ("-", (0, (5, 3)), "-"))):
        axp.plot(*_decimate(t, chi[:, k]), linestyle=style, linewidth=1.2, label=label)
    axp.set_ylabel("base position [m]")
    axp.set_title("Quadrotor base and arm joints")
    axp.legend(loc="upper right", ncol=3, fontsize=8)

    quat = getattr(result, "q", None)
    if quat is not None:  # the free-flyer base: its quaternion, continuous through any attitude (no Euler jumps)
        quat = np.asarray(quat, dtype=float).reshape(t.size, -1)[:, 3:7]
        for k, label in enumerate(("qx", "qy", "qz", "qw")):
            axa.plot(*_decimate(t, quat[:, k]), linewidth=1.0, label=label)
        axa.set_ylabel("base attitude [quaternion]")
        axa.legend(loc="upper right", ncol=4, fontsize=8)
    else:
        scale, unit = _angle_scale(chi[:, 3:6])
        for k, label in enumerate(("yaw ψ", "pitch θ", "roll φ")):  # plain Unicode: no mathtext to parse
            axa.plot(*_decimate(t, scale * chi[:, 3 + k]), linewidth=1.0, label=label)
        axa.set_ylabel(f"base attitude [{unit}]")
        axa.legend(loc="upper right", ncol=3, fontsize=8)

    n = chi.shape[1] - 6
    units = _joint_units(result, n)
    if n > 0:
        mixed = len(set(units)) > 1
        for j in range(n):
            label = "q" + str(j + 1).translate(_SUBSCRIPT) + (f" [{units[j]}]" if mixed else "")
            axq.plot(*_decimate(t, chi[:, 6 + j]), linewidth=1.0, label=label)
        axq.legend(loc="upper right", ncol=min(n, 4), fontsize=8)
    else:
        axq.text(0.5, 0.5, "no arm joints", transform=axq.transAxes, ha="center", va="center")
    if not units or set(units) == {"rad"}:
        axq.set_ylabel("joint angle [rad]")
    elif set(units) == {"m"}:
        axq.set_ylabel("joint position [m]")
    else:
        axq.set_ylabel("joint coordinate [rad, m]")
    return _decorate(fig, [axp, axa, axq], result)


def figure_rotor_thrusts(result, *, thrust_min=None, thrust_max=None) -> Figure:
    """Draw the achieved rotor thrusts against their limits, and the periods in which rotors saturated.

    Parameters
    ----------
    result : Result
        Needs ``t`` (N,), ``rotor_thrust`` (N, nr) and ``rotor_saturation`` (N,) (a run with
        ``actuation="rotors"``).
    thrust_min, thrust_max : array_like (nr,), optional
        Limits to draw (N), e.g. ``result.rotor_limits``; none drawn by default.

    Returns
    -------
    matplotlib.figure.Figure
        On an Agg canvas.
    """
    t = np.asarray(result.t, dtype=float)
    f = np.asarray(result.rotor_thrust, dtype=float).reshape(t.size, -1)
    fig, (axf, axs) = _new_figure(2, 6.0)
    for i in range(f.shape[1]):
        axf.plot(*_decimate(t, f[:, i]), linewidth=1.0, label=f"rotor {i}")
    for limit, style in ((thrust_min, ":"), (thrust_max, "--")):
        if limit is not None:
            for v in sorted(set(np.atleast_1d(np.asarray(limit, dtype=float)).tolist())):
                axf.axhline(v, color="k", linestyle=style, linewidth=0.8)
    axf.set_ylabel("rotor thrust [N]")
    axf.set_title("Rotor thrusts (achieved) and their limits")
    axf.legend(loc="upper right", ncol=min(f.shape[1], 6), fontsize=8)
    sat = np.asarray(result.rotor_saturation).reshape(-1).astype(np.int64)
    count = sum(((sat >> i) & 1) for i in range(f.shape[1]))
    axs.plot(*_decimate(t, count.astype(float)), linewidth=1.0, color="tab:red")
    axs.set_ylabel("saturated rotors")
    return _decorate(fig, [axf, axs], result)


def plot_rotor_thrusts(result, path: str | Path, *, thrust_min=None, thrust_max=None) -> Path:
    """Write :func:`figure_rotor_thrusts` to a PNG file; returns ``path``."""
    return _save(figure_rotor_thrusts(result, thrust_min=thrust_min, thrust_max=thrust_max), path)


def plot_ee_position_error(result, path: str | Path) -> Path:
    """Write :func:`figure_ee_position_error` (the paper's Figure 4) to a PNG file; returns ``path``."""
    return _save(figure_ee_position_error(result), path)


def plot_ee_attitude_error(result, path: str | Path) -> Path:
    """Write :func:`figure_ee_attitude_error` (the paper's Figure 5) to a PNG file; returns ``path``."""
    return _save(figure_ee_attitude_error(result), path)


def plot_base_and_joints(result, path: str | Path) -> Path:
    """Write :func:`figure_base_and_joints` to a PNG file; returns ``path``."""
    return _save(figure_base_and_joints(result), path)


#: File name of each figure to the function that writes it (``make(result, path)``), in :data:`FIGURE_FILES` order.
FIGURE_MAKERS = dict(zip(FIGURE_FILES, (plot_ee_position_error, plot_ee_attitude_error, plot_base_and_joints)))




def figure_makers(result, *, rotor_limits=None) -> dict:
    """:data:`FIGURE_MAKERS`, plus :data:`ROTOR_FIGURE` for a result flown on rotors.

    ``rotor_limits`` = ``(thrust_min, thrust_max)`` arrays to draw on the rotor figure.
    """
    makers = dict(FIGURE_MAKERS)
    if ROTOR_FIGURE in figure_files(result):
        lo, hi = rotor_limits if rotor_limits is not None else getattr(result, "rotor_limits", None) or (None, None)
        makers[ROTOR_FIGURE] = lambda r, p: plot_rotor_thrusts(r, p, thrust_min=lo, thrust_max=hi)
    return makers


def write_plots(result, out_dir: str | Path) -> dict[str, Path]:
    """Write the three figures of :data:`FIGURE_FILES` into a run directory.

    Parameters
    ----------
    result : Result
        A simulation result (a diverged one is drawn up to the divergence,
        which is marked).
    out_dir : str or Path
        Directory, created if needed.

    Returns
    -------
    dict of str to Path
        File name to written path.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return {name: make(result, out_dir / name) for name, make in figure_makers(result).items()}
