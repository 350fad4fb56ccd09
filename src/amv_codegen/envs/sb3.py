"""A Stable-Baselines3 ``VecEnv`` over :class:`~amv_codegen.envs.reach.ReachVectorEnv` (docs/rl.md).

Stable-Baselines3 and PyTorch are not dependencies of the package: this module imports without them
(``import amv_codegen.envs`` does not import it), and :class:`ReachVecEnv` names the install command when
they are missing.

SB3 resets an environment in the step that ended its episode: the observation returned is the new
episode's first one, the last one is in ``infos[i]["terminal_observation"]`` and a truncation is
flagged by ``infos[i]["TimeLimit.truncated"]``.  :class:`ReachVecEnv` does that with the vector
environment's partial reset (``reset(options={"reset_mask": done})``) right after its step, so no step
of SB3's rollouts is spent on Gymnasium's next-step autoreset.
"""

from __future__ import annotations

import numpy as np

try:
    from stable_baselines3.common.vec_env import VecEnv
except ImportError:  # the module imports (the runtime's walk); the adapter refuses, naming what to install
    VecEnv = None

from amv_codegen.envs.reach import ReachVectorEnv

__all__ = ["ReachVecEnv"]


class ReachVecEnv(VecEnv or object):
    """The reach task's C-stepped vector environment as an SB3 ``VecEnv``.

    Parameters
    ----------
    env : ReachVectorEnv, optional
        The environment wrapped; by default one built from ``num_envs`` and ``kwargs``.
    num_envs : int
        Environments (when ``env`` is None).
    **kwargs
        Keyword arguments of :class:`~amv_codegen.envs.reach.ReachVectorEnv` (when ``env`` is None).
    """

    def __init__(self, env: ReachVectorEnv | None = None, num_envs: int = 1, **kwargs):
        if VecEnv is None:
            raise ImportError("amv_codegen.envs.sb3 needs Stable-Baselines3 and PyTorch: pip install "
                              "'amv-codegen[rl-train]' (or pip install stable-baselines3)")
        self.venv = env if env is not None else ReachVectorEnv(num_envs, **kwargs)
        super().__init__(self.venv.num_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self._action_dim = int(self.venv.single_action_space.shape[0])  # 6 in the reference mode, 4 + n or NR + n
        self._actions = np.zeros((self.num_envs, self._action_dim))

    def reset(self) -> np.ndarray:
        """Every environment's first observation, shape (num_envs, obs); seeded by :meth:`seed` if it was called."""
        seed = self._seeds[0] if self._seeds and self._seeds[0] is not None else None
        obs, _ = self.venv.reset(seed=seed)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=float).reshape(self.num_envs, self._action_dim)

    def step_wait(self):
        """``(obs, rewards, dones, infos)`` in SB3's convention (the ended environments already reset)."""
        obs, reward, terminated, truncated, _ = self.venv.step(self._actions)
        done = terminated | truncated
        infos = [{} for _ in range(self.num_envs)]
        if done.any():
            first, _ = self.venv.reset(options={"reset_mask": done})
            for i in np.flatnonzero(done):
                infos[i] = {"terminal_observation": obs[i].copy(),
                            "TimeLimit.truncated": bool(truncated[i] and not terminated[i])}
            obs[done] = first[done]
        return obs, reward.astype(np.float32), done, infos

    def get_images(self):
        """Every environment's (H, W, 3) uint8 frame (``render_mode="rgb_array"``), else Nones."""
        if self.venv.render_mode != "rgb_array":
            return [None] * self.num_envs
        return [self.venv.render_env(i) for i in range(self.num_envs)]

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name, indices=None):
        return [getattr(self.venv, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        return [getattr(self.venv, method_name)(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._indices(indices)]

    def _indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else list(indices)
