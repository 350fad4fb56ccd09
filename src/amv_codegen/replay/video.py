"""The replay's animation as a video file (MP4 through ffmpeg, GIF through Pillow), for papers and slides.

:func:`write_video` draws the frames of a replay page's data
(:func:`amv_codegen.replay.page.replay_payload`: the same decimated frames,
poses and target the page shows) with matplotlib's 3D axes: the base (its
struts and rotors, or the arm's mount), the arm from joint to joint to the end
effector, the end-effector frame, the target frame, the EE trail and the
ground.  The frames are taken at ``fps`` per second of video, ``speed``
simulated seconds per video second, the poses interpolated between the page's
frames as the page does (positions linearly, orientations by normalised
quaternion interpolation).  ``.mp4`` is H.264 (``libx264``, ``yuv420p``)
written by matplotlib's ``FFMpegWriter`` and needs the ``ffmpeg`` program;
``.gif`` is written by ``PillowWriter`` and needs only Pillow (a dependency of
matplotlib).
"""

from __future__ import annotations

import base64
import math
import os
from pathlib import Path

import numpy as np

from amv_codegen.spec import files

__all__ = ["VIDEO_SUFFIXES", "DEFAULT_FPS", "MAX_SECONDS", "write_video", "video_times", "run_span"]

#: File suffixes :func:`write_video` writes.
VIDEO_SUFFIXES = (".mp4", ".gif")
#: Frames per second of video by default.
DEFAULT_FPS = 25.0
#: Longest video by default, s: a longer run is played faster than real time.
MAX_SECONDS = 30.0


def _f32(b64: str | None) -> np.ndarray:
    return np.frombuffer(base64.b64decode(b64 or ""), dtype="<f4").astype(float)


def run_span(payload: dict) -> float:
    """The simulated time the page's frames cover, s (the last frame's time minus the first's)."""
    T = _f32(payload["frames"]["t"])
    return float(T[-1] - T[0]) if T.size else 0.0


def video_times(t0: float, t1: float, *, fps: float = DEFAULT_FPS, speed: float | None = None) -> tuple[np.ndarray, float]:
    """Simulated times of the video's frames, and the speed used.

    Parameters
    ----------
    t0, t1 : float
        The run's first and last time, s.
    fps : float
        Video frames per second (> 0).
    speed : float, optional
        Simulated seconds per second of video (> 0); default real time, or faster so that the
        video lasts at most :data:`MAX_SECONDS`.

    Returns
    -------
    (numpy.ndarray, float)
        ``t0, t0 + speed / fps, ...`` up to ``t1`` (``t1`` included, at least two frames), and the speed.
    """
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"fps must be a finite number > 0, got {fps!r}")
    duration = max(float(t1) - float(t0), 0.0)
    if speed is None:
        speed = max(1.0, duration / MAX_SECONDS)
    if not (speed > 0 and math.isfinite(speed)):
        raise ValueError(f"speed must be a finite number > 0, got {speed!r}")
    n = max(2, int(math.floor(duration / speed * fps + 1e-9)) + 1)
    times = np.minimum(t0 + np.arange(n) * speed / fps, t1)
    times[-1] = t1
    return times, float(speed)


def _interp(T: np.ndarray, X: np.ndarray, t: float, *, quaternion: bool = False) -> np.ndarray:
    """X (N, ..., k) at time t: linear between the bracketing frames (quaternions normalised)."""
    if T.size == 1 or t <= T[0]:
        return X[0]
    if t >= T[-1]:
        return X[-1]
    k = int(np.searchsorted(T, t, side="right") - 1)
    a = (t - T[k]) / (T[k + 1] - T[k])
    x0, x1 = X[k], X[k + 1]
    if quaternion:
        x1 = np.where(np.sum(x0 * x1, axis=-1, keepdims=True) < 0, -x1, x1)
        q = (1 - a) * x0 + a * x1
        return q / np.linalg.norm(q, axis=-1, keepdims=True)
    return (1 - a) * x0 + a * x1


def write_video(payload: dict, out_path: str | Path, *, fps: float = DEFAULT_FPS, speed: float | None = None,
                size: tuple[float, float] = (6.4, 4.8), dpi: int = 100, progress=None) -> dict:
    """Write the animation of a replay page's data as an MP4 or a GIF.

    Parameters
    ----------
    payload : dict
        :func:`amv_codegen.replay.page.replay_payload` of the run.
    out_path : str or Path
        ``*.mp4`` or ``*.gif``; written whole or not at all (a partial file is removed).
    fps, speed : optional
        See :func:`video_times`.
    size : (float, float)
        Figure size, inches.
    dpi : int
        Pixels per inch (640 x 480 by default).
    progress : callable, optional
        Called as ``progress(fraction)`` after each frame (fraction of the frames
        drawn, in (0, 1]): drawing a frame with matplotlib takes 50-100 ms, so a
        30 s video of 750 frames takes minutes (e.g. :class:`amv_codegen.cli.sim.ProgressBar`).

    Returns
    -------
    dict
        ``path``, ``frames``, ``fps``, ``speed``, ``seconds`` (of video).

    Raises
    ------
    ValueError
        Another suffix, or no frames.
    RuntimeError
        ``.mp4`` without the ``ffmpeg`` program (the message says to install it or write a ``.gif``).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib import animation
    from matplotlib.figure import Figure

    from amv_codegen.replay.kinematics import quaternions_to_matrices

    out_path = Path(out_path)
    suffix = out_path.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise ValueError(f"{str(out_path)!r}: a video is written as {' or '.join(VIDEO_SUFFIXES)}, not {suffix or 'no suffix'!r}")
    if suffix == ".mp4" and not animation.writers.is_available("ffmpeg"):
        raise RuntimeError(f"{str(out_path)!r}: MP4 needs the ffmpeg program (apt-get install ffmpeg); a .gif needs only Pillow")
    fr, geo = payload["frames"], payload["geometry"]
    N = int(fr["n"])
    if N < 1:
        raise ValueError("the run has no frames to draw")
    nl = len(geo["links"])
    T = _f32(fr["t"])
    base_p, base_q = _f32(fr["base_p"]).reshape(N, 3), _f32(fr["base_q"]).reshape(N, 4)
    link_p = _f32(fr["link_p"]).reshape(N, nl, 3)
    ee_p, ee_q = _f32(fr["ee_p"]).reshape(N, 3), _f32(fr["ee_q"]).reshape(N, 4)
    times, speed = video_times(float(T[0]), float(T[-1]), fps=fps, speed=speed)

    colors, L = geo["colors"], float(geo["scale"])
    struts = np.array([b for _, b in geo["base"]["struts"]], dtype=float).reshape(-1, 3)
    pads = np.array([p["position"] for p in geo["base"]["pads"]], dtype=float).reshape(-1, 3)
    finite = np.all(np.isfinite(ee_p), axis=1) & np.all(np.isfinite(base_p), axis=1)
    pts = np.vstack([base_p[finite], ee_p[finite]] + ([np.asarray(payload["target"]["p"])[None]] if payload["target"] else []))
    if pts.size == 0:
        pts = np.zeros((1, 3))
    center = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    half = max(0.5 * float(np.max(pts.max(axis=0) - pts.min(axis=0))) + 0.8 * L, 2.0 * L)
    z0 = 0.0 if center[2] - half < 0.5 * half else center[2] - half  # the ground when it is near

    fig = Figure(figsize=size, dpi=dpi)
    ax = fig.add_subplot(projection="3d")
    ax.set_xlim(center[0] - half, center[0] + half)
    ax.set_ylim(center[1] - half, center[1] + half)
    ax.set_zlim(z0, z0 + 2 * half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.view_init(elev=22, azim=-65)
    g = np.linspace(center[0] - half, center[0] + half, 9)
    h = np.linspace(center[1] - half, center[1] + half, 9)
    for x in g:  # the ground grid, or the floor of the box when the ground is far below
        ax.plot([x, x], [h[0], h[-1]], [z0, z0], color="#cfd6de", lw=0.6)
    for y in h:
        ax.plot([g[0], g[-1]], [y, y], [z0, z0], color="#cfd6de", lw=0.6)
    if payload["target"]:
        tp = np.asarray(payload["target"]["p"], dtype=float)
        tR = quaternions_to_matrices(np.asarray(payload["target"]["q"], dtype=float))
        for k, c in enumerate(("#d62728", "#2ca02c", "#1f77b4")):
            e = tp + 0.4 * L * tR[:, k]
            ax.plot([tp[0], e[0]], [tp[1], e[1]], [tp[2], e[2]], color=c, lw=1, alpha=0.5)
        ax.scatter([tp[0]], [tp[1]], [tp[2]], color=colors["target"], s=40, depthshade=False)
    trail, = ax.plot([], [], [], color=colors["trail"], lw=1.2)
    body = [ax.plot([], [], [], color=colors["base"], lw=3)[0] for _ in range(len(struts))]
    rotors, = ax.plot([], [], [], "o", color=colors["base_dark"], ms=6)
    arm, = ax.plot([], [], [], "-o", color=colors["link"], lw=3, ms=4, mfc=colors["joint"], mec=colors["joint"])
    triad = [ax.plot([], [], [], color=c, lw=2)[0] for c in ("#d62728", "#2ca02c", "#1f77b4")]
    label = fig.text(0.02, 0.95, "", fontsize=10)
    fig.suptitle(payload["meta"]["title"], fontsize=10, y=0.99)

    def draw(t: float) -> None:
        bp = _interp(T, base_p, t)
        bR = quaternions_to_matrices(_interp(T, base_q, t, quaternion=True))
        for line, s in zip(body, struts):
            e = bp + bR @ s
            line.set_data_3d([bp[0], e[0]], [bp[1], e[1]], [bp[2], e[2]])
        if pads.size:
            r = bp + pads @ bR.T
            rotors.set_data_3d(r[:, 0], r[:, 1], r[:, 2])
        ep = _interp(T, ee_p, t)
        chain = np.vstack([bp[None], _interp(T, link_p, t).reshape(nl, 3), ep[None]])
        arm.set_data_3d(chain[:, 0], chain[:, 1], chain[:, 2])
        eR = quaternions_to_matrices(_interp(T, ee_q, t, quaternion=True))
        for k, line in enumerate(triad):
            e = ep + float(geo["ee_axes"]) * eR[:, k]
            line.set_data_3d([ep[0], e[0]], [ep[1], e[1]], [ep[2], e[2]])
        upto = int(np.searchsorted(T, t, side="right"))
        path = ee_p[:max(upto, 1)]
        trail.set_data_3d(path[:, 0], path[:, 1], path[:, 2])
        label.set_text(f"t = {t:6.2f} s  ({speed:g}x)")

    if suffix == ".mp4":
        writer = animation.FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])
    else:
        writer = animation.PillowWriter(fps=fps)
    tmp = out_path.with_name(f".partial-{out_path.name}")
    try:
        files.claim(tmp)  # a link planted at the temporary name is removed, never written through
        with writer.saving(fig, str(tmp), dpi):
            for i, t in enumerate(times):
                draw(float(t))
                writer.grab_frame()
                if progress is not None:
                    progress((i + 1) / times.size)
        files.commit(tmp, out_path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return {"path": out_path, "frames": int(times.size), "fps": float(fps), "speed": speed,
            "seconds": times.size / float(fps)}
