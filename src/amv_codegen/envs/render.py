"""Frames and replay pages of the reach environments (docs/rl.md).

:class:`Renderer` draws one environment's vehicle, an ``(H, W, 3)`` uint8 image: the base (its rotor
struts, or a generic X when the model has none), the arm from the model's kinematics
(:func:`amv_codegen.replay.kinematics.vehicle_frames`), the end effector and the goal, with matplotlib's
Agg canvas (no display).  :class:`EpisodeRecorder` keeps the rows (one per environment step) of the
episodes of chosen environments; :func:`write_episode_replay` writes the replay page of the last
finished one through the replay writer (:func:`amv_codegen.replay.build_replay`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from amv_codegen.replay.kinematics import vehicle_frames
from amv_codegen.replay.page import build_replay

__all__ = ["Renderer", "EpisodeRecorder", "write_episode_replay", "DEFAULT_SIZE"]

#: ``(width, height)`` of a frame, pixels.
DEFAULT_SIZE = (480, 360)


class Renderer:
    """Draws a vehicle of ``spec`` at a state (matplotlib Agg, one figure reused).

    Parameters
    ----------
    spec : ModelSpec
        The model's kinematics and rotors.
    size : (int, int)
        ``(width, height)``, pixels.
    """

    def __init__(self, spec, size=DEFAULT_SIZE):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        w, h = (int(v) for v in size)
        if not (16 <= w <= 4096 and 16 <= h <= 4096):
            raise ValueError(f"render size must be two integers in [16, 4096] (width, height), got {size!r}")
        self.spec, self.size = spec, (w, h)
        rest = vehicle_frames(spec, np.zeros((1, spec.nq)))
        # the model gives no base geometry: drawn to the arm's scale, as the replay page does
        self.scale = L = max(float(np.linalg.norm(rest.ee_p[0] - rest.base_p[0])), 0.15)
        rotors = getattr(spec, "rotors", ()) or ()
        if rotors:
            self.struts = np.array([r.position for r in rotors], dtype=float)
        else:
            r = 0.75 * L / math.sqrt(2.0)
            self.struts = np.array([[r, r, 0.0], [-r, r, 0.0], [-r, -r, 0.0], [r, -r, 0.0]])
        dpi = 100
        self.figure = Figure(figsize=(w / dpi, h / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.figure)
        self.axes = self.figure.add_axes((0.0, 0.0, 1.0, 1.0), projection="3d")

    def frame(self, chi, goal=None, *, title: str | None = None) -> np.ndarray:
        """The image of the vehicle at ``chi`` (shape (6 + n,), m, rad) and the goal position (3,), m.

        Returns
        -------
        numpy.ndarray, shape (height, width, 3), uint8
        """
        chi = np.asarray(chi, dtype=float).reshape(1, -1)
        ax, L = self.axes, self.scale
        ax.cla()
        if not np.all(np.isfinite(chi)):  # a diverged state: an empty scene, never an exception
            chi = np.zeros_like(chi)
        f = vehicle_frames(self.spec, chi)
        p, R = f.base_p[0], f.base_R[0]
        for s in self.struts:
            e = p + R @ s
            ax.plot(*zip(p, e), color="#555555", lw=3)
            ax.scatter(*e, color="#1f77b4", s=30)
        chain = np.vstack([p, f.joint_p[0], f.ee_p[0]])
        ax.plot(chain[:, 0], chain[:, 1], chain[:, 2], color="#ff7f0e", lw=3, marker="o", ms=4)
        ax.scatter(*f.ee_p[0], color="#d62728", s=40)
        centre = p
        if goal is not None and np.all(np.isfinite(goal)):
            g = np.asarray(goal, dtype=float)[:3]
            ax.scatter(*g, color="#2ca02c", marker="x", s=60)
            centre = 0.5 * (p + g)
            half = max(2.0 * L, 0.6 * float(np.linalg.norm(g - p)) + L)
        else:
            half = 2.0 * L
        for set_lim, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
            set_lim(c - half, c + half)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        if title:
            ax.set_title(title, fontsize=9)
        self.canvas.draw()
        rgba = np.asarray(self.canvas.buffer_rgba())
        return np.ascontiguousarray(rgba[:, :, :3])


class EpisodeRecorder:
    """The episodes of some environments, one row per step (the reset row first).

    Parameters
    ----------
    indices : sequence of int
        The environments recorded.
    num_envs : int
    """

    def __init__(self, indices, num_envs: int):
        idx = sorted({int(i) for i in indices})
        if any(not 0 <= i < num_envs for i in idx):
            raise ValueError(f"record_envs must be environment indices in [0, {num_envs}), got {list(indices)!r}")
        self.indices = idx
        self._rows = {i: [] for i in idx}
        self._finished: dict[int, dict] = {}

    def _row(self, env, i: int, reward: float) -> tuple:
        k_off = env._k_off
        return (float(env._sim[i, k_off]) * env.control_period, env._sim[i, :env.nq].copy(), env._ee[i].copy(),
                env._goal[i].copy(), float(reward))

    def on_reset(self, env, mask: np.ndarray) -> None:
        """A reset of the environments in ``mask``: their recording starts anew at the reset state."""
        for i in self.indices:
            if mask[i]:
                self._rows[i] = [self._row(env, i, 0.0)]

    def on_step(self, env, restart: np.ndarray, terminated: np.ndarray, truncated: np.ndarray) -> None:
        """After a step: append each recorded environment's row; an autoreset starts a new episode, an
        ending one is kept as the environment's last finished episode."""
        for i in self.indices:
            if restart[i]:
                self._rows[i] = [self._row(env, i, 0.0)]
                continue
            self._rows[i].append(self._row(env, i, env._reward[i]))
            if terminated[i] or truncated[i]:
                self._finished[i] = self._episode(i, "terminated" if terminated[i] else "truncated")

    def _episode(self, i: int, end: str) -> dict:
        t, chi, ee, goal, r = zip(*self._rows[i])
        return {"t": np.array(t), "chi": np.array(chi), "ee": np.array(ee), "goal": np.array(goal[0]),
                "reward": np.array(r), "end": end}

    def episode(self, i: int) -> dict:
        """The last finished episode of environment ``i``, or the one in progress when none has finished."""
        if i not in self._rows:
            raise ValueError(f"environment {i} is not recorded (record_envs={self.indices}): build the environment "
                             f"with record_envs=({i},)")
        if i in self._finished:
            return self._finished[i]
        if not self._rows[i]:
            raise ValueError(f"environment {i} has no episode yet: call reset() first")
        return self._episode(i, "in progress")


def write_episode_replay(env, path: str | Path, env_index: int = 0) -> Path:
    """The replay page of environment ``env_index``'s last finished episode (or the one in progress).

    Parameters
    ----------
    env : ReachVectorEnv
        Built with ``record_envs`` holding ``env_index``.
    path : str or Path
        The page to write: a new file, or a replay page written before (replaced).
    env_index : int

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        The environment is not recorded, or has no episode.
    FileExistsError
        ``path`` exists and is not a replay page (left untouched).
    """
    ep = env.recorder.episode(int(env_index)) if env.recorder is not None else None
    if ep is None:
        raise ValueError("no environment is recorded: build the environment with record_envs=(i,) "
                         "(or render_mode='rgb_array', which records environment 0)")
    t, chi, ee, goal = ep["t"], ep["chi"], ep["ee"], ep["goal"]
    err_o = (goal[3:] - ee[:, 3:] + math.pi) % (2.0 * math.pi) - math.pi
    source = {"t": t, "chi": chi, "ee_pos": ee[:, :3], "ee_euler": ee[:, 3:], "ee_pos_err": goal[:3] - ee[:, :3],
              "ee_euler_err": err_o, "target": goal}
    final = float(np.linalg.norm(goal[:3] - ee[-1, :3]))
    summary = {"model": env.model.name, "scenario": f"reach episode of environment {int(env_index)} ({ep['end']})",
               "status": ep["end"],
               "notes": [f"{t.size - 1} steps of {env.frame_skip} control periods, return {ep['reward'].sum():.4g}, "
                         f"final EE position error {final:.4g} m; one frame per step"]}
    # one frame per step, as recorded (within the page's frame budget)
    return build_replay(source, env.model, path, summary=summary, frame_rate=1.0 / (env.frame_skip * env.control_period))
