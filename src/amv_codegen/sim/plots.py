"""Figures of a simulation run (matplotlib, Agg canvas, no display needed).

``fig4_ee_position_error.png``
    The paper's Figure 4: the end-effector position error ``p_ed - p_e``
    (x, y, z and the norm, m), with a second panel of the norm on a log
    scale and the 1 cm / 1 mm levels.
``fig5_ee_attitude_error.png``
    The paper's Figure 5: the end-effector attitude error ``phi_ed - phi_e``
    (yaw, pitch, roll; mrad, or rad for large errors).
``base_and_joints.png``
    Base position (m), base attitude (ZYX angles) and the arm's joint angles.

The figures are drawn on :class:`matplotlib.figure.Figure` objects with an
explicit Agg canvas, so importing this module never touches pyplot or the
global backend.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = [
    "FIGURE_FILES",
    "FIGURE_MAKERS",
    "ROTOR_FIGURE",
    "figure_rotor_thrusts",
    "plot_rotor_thrusts",
    "figure_makers",
    "MAX_POINTS",
    "figure_ee_position_error",
    "figure_ee_attitude_error",
    "figure_base_and_joints",
    "plot_ee_position_error",
    "plot_ee_attitude_error",
    "plot_base_and_joints",
    "write_plots",
]

#: The files :func:`write_plots` writes.
FIGURE_FILES: tuple[str, ...] = ("fig4_ee_position_error.png", "fig5_ee_attitude_error.png", "base_and_joints.png")
#: Longer curves are thinned to about this many points (min and max of each bucket, see :func:`_decimate`).
MAX_POINTS = 4000
_DPI = 120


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


def _new_figure(rows: int, height: float) -> tuple[Figure, list]:
    fig = Figure(figsize=(8.0, height), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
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
    fig.savefig(path)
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


def figure_ee_position_error(result) -> Figure:
    """Draw the paper's Figure 4, the end-effector position error.

    Parameters
    ----------
    result : Result
        Needs ``t`` (N,) and ``ee_pos_err`` (N, 3) (``p_ed - p_e``, m).

    Returns
    -------
    matplotlib.figure.Figure
        On an Agg canvas (``fig.savefig`` works without a display).
    """
    t = np.asarray(result.t, dtype=float)
    err = np.asarray(result.ee_pos_err, dtype=float).reshape(t.size, 3)
    norm = np.linalg.norm(err, axis=1)
    fig, (ax, axlog) = _new_figure(2, 6.5)
    for k, (label, style) in enumerate(zip(("$e_x$", "$e_y$", "$e_z$"), ("-", (0, (5, 3)), "-"))):
        ax.plot(*_decimate(t, err[:, k]), color=f"C{k}", linestyle=style, linewidth=1.2, label=label)
    ax.plot(*_decimate(t, norm), color="k", linewidth=1.2, linestyle="--", label=r"$\|e_p\|$")
    ax.set_ylabel("EE position error $p_{ed} - p_e$ [m]")
    ax.set_title("End-effector position control error (paper, Figure 4)")
    ax.legend(loc="upper right", ncol=4, fontsize=8)

    positive = np.where(norm > 0.0, norm, np.nan)
    axlog.semilogy(*_decimate(t, positive), color="k", linewidth=1.0, label=r"$\|e_p\|$")
    axlog.axhline(1e-2, color="C3", linestyle="--", linewidth=0.8, label="1 cm")
    axlog.axhline(1e-3, color="C4", linestyle="--", linewidth=0.8, label="1 mm")
    axlog.set_ylabel(r"$\|p_{ed} - p_e\|$ [m] (log scale)")
    axlog.legend(loc="upper right", ncol=3, fontsize=8)
    return _decorate(fig, [ax, axlog], result)


def figure_ee_attitude_error(result) -> Figure:
    """Draw the paper's Figure 5, the end-effector attitude error.

    Parameters
    ----------
    result : Result
        Needs ``t`` (N,) and ``ee_euler_err`` (N, 3) (``phi_ed - phi_e``
        wrapped, ZYX order yaw, pitch, roll; rad).

    Returns
    -------
    matplotlib.figure.Figure
        On an Agg canvas (``fig.savefig`` works without a display).
    """
    t = np.asarray(result.t, dtype=float)
    err = np.asarray(result.ee_euler_err, dtype=float).reshape(t.size, 3)
    scale, unit = _angle_scale(err)
    fig, (ax,) = _new_figure(1, 4.5)
    for k, label in enumerate((r"yaw $e_\psi$", r"pitch $e_\theta$", r"roll $e_\phi$")):
        ax.plot(*_decimate(t, scale * err[:, k]), linewidth=1.0, label=label)
    ax.set_ylabel(rf"EE attitude error $\phi_{{ed}} - \phi_e$ [{unit}]")
    ax.set_title("End-effector attitude control error (paper, Figure 5)")
    ax.legend(loc="best", ncol=3, fontsize=8)
    return _decorate(fig, [ax], result)


def figure_base_and_joints(result) -> Figure:
    """Draw the base position, base attitude and joint angles.

    Parameters
    ----------
    result : Result
        Needs ``t`` (N,) and ``chi`` (N, 6 + n) = ``[x, y, z, psi, theta,
        phi, q_1 .. q_n]``.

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

    scale, unit = _angle_scale(chi[:, 3:6])
    for k, label in enumerate((r"yaw $\psi$", r"pitch $\theta$", r"roll $\phi$")):
        axa.plot(*_decimate(t, scale * chi[:, 3 + k]), linewidth=1.0, label=label)
    axa.set_ylabel(f"base attitude [{unit}]")
    axa.legend(loc="upper right", ncol=3, fontsize=8)

    n = chi.shape[1] - 6
    if n > 0:
        for j in range(n):
            axq.plot(*_decimate(t, chi[:, 6 + j]), linewidth=1.0, label=f"$q_{{{j + 1}}}$")
        axq.legend(loc="upper right", ncol=min(n, 4), fontsize=8)
    else:
        axq.text(0.5, 0.5, "no arm joints", transform=axq.transAxes, ha="center", va="center")
    axq.set_ylabel("joint angle [rad]")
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


#: The figure of a run flown on rotors, after :data:`FIGURE_FILES`.
ROTOR_FIGURE = "rotor_thrusts.png"


def figure_makers(result, *, rotor_limits=None) -> dict:
    """:data:`FIGURE_MAKERS`, plus :data:`ROTOR_FIGURE` for a result flown on rotors.

    ``rotor_limits`` = ``(thrust_min, thrust_max)`` arrays to draw on the rotor figure.
    """
    makers = dict(FIGURE_MAKERS)
    if getattr(result, "rotor_thrust", None) is not None:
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
