"""Benchmark "Train PPO to reach": Stable-Baselines3's PPO on the C-stepped reach task, against the zero action.

    pip install 'amv-codegen[rl-train]'      # Stable-Baselines3 and PyTorch (not dependencies of the package)
    python examples/train_ppo.py [--out DIR] [--quick] [--timesteps N] [--num-envs N] [--seed S]

The policy corrects the EE reference of the paper's controller (``action_mode="reference"``, docs/rl.md).
The zero action is the paper's controller alone.  Both are evaluated on the same seeded episodes (goals
drawn within 0.3 m of the nominal one); the script writes the mean episode return, the final EE error,
the training budget (timesteps, wall time) and a learning-curve figure to DIR.  It is a benchmark, not
a test: the default test run does not run it.
"""

import argparse
import os
import time

from _common import report, setup

EXTRA = argparse.ArgumentParser(add_help=False)
EXTRA.add_argument("--timesteps", type=int, default=None, help="PPO environment steps (default 200000; --quick 20000)")
EXTRA.add_argument("--num-envs", type=int, default=32, help="environments stepped together in C")
EXTRA.add_argument("--seed", type=int, default=0)
extra, rest = EXTRA.parse_known_args()
import sys  # noqa: E402

sys.argv = [sys.argv[0], *rest]
out, quick = setup("train_ppo", __doc__)

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

from amv_codegen.envs import ReachVectorEnv  # noqa: E402
from amv_codegen.envs.sb3 import ReachVecEnv  # noqa: E402

torch.set_num_threads(1)  # the C batch and the network share a small machine: one thread each
TIMESTEPS = extra.timesteps if extra.timesteps is not None else (20_000 if quick else 200_000)
# 2 s episodes of 40 steps of 50 ms: the paper's controller is slow (in 2 s it removes about 15 % of the
# task's 0.9 m EE error), so a step must be long enough for an action to show in the reward (with 10 ms
# steps PPO did not beat the zero action in 400,000 steps)
ENV = dict(model="pelican_2dof", actuation="ideal", frame_skip=50, max_episode_steps=40,
           action_scale=(2.0, 2.0, 2.0, 0.2, 0.2, 0.2))  # up to 2 m of reference correction
EVAL_EPISODES = 64


def evaluate(policy, seed: int) -> tuple[dict, np.ndarray]:
    """Mean return and final EE error of ``policy(obs) -> actions`` over EVAL_EPISODES seeded episodes,
    and each episode's return (the same goals for every policy: the seed draws them)."""
    env = ReachVectorEnv(EVAL_EPISODES, **ENV)
    obs, _ = env.reset(seed=seed)
    ret = np.zeros(EVAL_EPISODES)
    done = np.zeros(EVAL_EPISODES, dtype=bool)
    final = np.zeros(EVAL_EPISODES)
    crashed = np.zeros(EVAL_EPISODES, dtype=bool)
    while not done.all():
        obs, r, te, tr, _ = env.step(policy(obs))
        ret += np.where(done, 0.0, r)
        ended = (te | tr) & ~done
        final[ended] = np.linalg.norm(obs[ended, :3], axis=1)
        crashed |= te & ~done
        done |= ended
    return {"mean_return": float(ret.mean()), "std_return": float(ret.std()),
            "final_ee_pos_err_mm": float(1e3 * final.mean()), "terminated": int(crashed.sum())}, ret


class Curve(BaseCallback):
    """The mean return of the episodes finished during each rollout."""

    def __init__(self):
        super().__init__()
        self.points, self._ret, self._done = [], None, []

    def _on_step(self) -> bool:
        r, d = self.locals["rewards"], self.locals["dones"]
        self._ret = r.copy() if self._ret is None else self._ret + r
        self._done += list(self._ret[d])
        self._ret[d] = 0.0
        return True

    def _on_rollout_end(self) -> None:
        if self._done:
            self.points.append((self.num_timesteps, float(np.mean(self._done))))
            self._done = []


zero, zero_returns = evaluate(lambda o: np.zeros((o.shape[0], 6)), seed=12345)
venv = ReachVecEnv(num_envs=extra.num_envs, **ENV)
venv.seed(extra.seed)
model = PPO("MlpPolicy", venv, n_steps=64, batch_size=512, n_epochs=10, learning_rate=3e-4, gamma=0.95,
            policy_kwargs=dict(log_std_init=-0.5, net_arch=[64, 64]), seed=extra.seed, device="cpu", verbose=0)
curve = Curve()
t0 = time.perf_counter()
model.learn(total_timesteps=TIMESTEPS, callback=curve)
wall = time.perf_counter() - t0
trained, trained_returns = evaluate(lambda o: model.predict(o, deterministic=True)[0], seed=12345)
gain = trained_returns - zero_returns  # paired: episode by episode, on the same goals
gain_se = float(gain.std(ddof=1) / np.sqrt(gain.size))

fig, ax = plt.subplots(figsize=(6.4, 3.6))
if curve.points:
    ax.plot(*zip(*curve.points), label="PPO (training episodes)")
ax.axhline(zero["mean_return"], color="grey", ls="--", label="zero action (the paper's controller)")
ax.axhline(trained["mean_return"], color="C1", ls=":", label="PPO, deterministic (evaluation)")
ax.set_xlabel("environment steps")
ax.set_ylabel("mean episode return")
ax.set_title("PPO on amv_codegen/Reach-v0 (pelican_2dof, 40 steps of 50 ms)")
ax.legend()
fig.tight_layout()
fig.savefig(out / "train_ppo.png", dpi=100)

report(out, {
    "timesteps": TIMESTEPS,
    "num_envs": extra.num_envs,
    "seed": extra.seed,
    "train_wall_time_s": round(wall, 1),
    "cpu_count": os.cpu_count(),
    "frame_skip": ENV["frame_skip"],
    "max_episode_steps": ENV["max_episode_steps"],
    "eval_episodes": EVAL_EPISODES,
    "zero_action": zero,
    "ppo": trained,
    "return_gain": float(gain.mean()),
    "return_gain_standard_error": gain_se,
    "episodes_improved": int(np.count_nonzero(gain > 0.0)),
    "ppo_beats_zero_action": bool(gain.mean() > 2.0 * gain_se),
}, quick=quick)
