"""Tutorial "Reinforcement learning": the reach environment, the paper's controller alone vs a hand-written policy.

    python examples/rl_reach.py [--out DIR] [--quick]

The run is short either way (2 s of simulated flight per environment); --quick evaluates 16
environments instead of 64.
"""

from _common import report, setup

out, quick = setup("rl_reach", __doc__)

import gymnasium
import matplotlib.pyplot as plt
import numpy as np

import amv_codegen.envs  # noqa: F401  registers amv_codegen/Reach-v0

N = 16 if quick else 64
SEED = 12345
# docs/rl.md's PPO setting: pelican_2dof, ideal plant, episodes of 40 steps of 50 ms, up to 2 m of correction
TASK = dict(model="pelican_2dof", actuation="ideal", frame_skip=50, max_episode_steps=40,
            action_scale=(2.0, 2.0, 2.0, 0.2, 0.2, 0.2))


def zero_action(obs):
    """The paper's controller alone: the reference is the goal."""
    return np.zeros((obs.shape[0], 6))


def toward_goal(obs, k=100.0):
    """Push the position reference along the observed EE position error e_p, saturated."""
    a = np.zeros((obs.shape[0], 6))
    a[:, :3] = np.clip(k * obs[:, :3], -1.0, 1.0)
    return a


# 1. every environment flies one episode with each policy, from the same seeded goals
envs = gymnasium.make_vec("amv_codegen/Reach-v0", num_envs=N, **TASK)


def episode(policy):
    """Each environment's return, its |e_p| after every step (NaN once ended), and which terminated."""
    obs, _ = envs.reset(seed=SEED)
    ret, done, crashed = np.zeros(N), np.zeros(N, bool), np.zeros(N, bool)
    err = [np.linalg.norm(obs[:, :3], axis=1)]
    while not done.all():
        obs, r, terminated, truncated, _ = envs.step(policy(obs))
        ret += np.where(done, 0.0, r)
        err.append(np.where(done, np.nan, np.linalg.norm(obs[:, :3], axis=1)))
        crashed |= terminated & ~done
        done |= terminated | truncated
    return ret, np.array(err), crashed


zero_ret, zero_err, zero_crashed = episode(zero_action)
hand_ret, hand_err, hand_crashed = episode(toward_goal)
envs.close()

# 2. one environment with frames: a PNG of its last frame and the replay page of its episode
env = gymnasium.make("amv_codegen/Reach-v0", render_mode="rgb_array", **TASK)
obs, _ = env.reset(seed=SEED)  # the same seed: environment 0's goal of the vector run
single_ret, done = 0.0, False
while not done:
    obs, r, terminated, truncated, _ = env.step(toward_goal(obs[None])[0])
    single_ret += r
    done = terminated or truncated
frame = env.render()
plt.imsave(out / "rl_frame.png", frame)
env.unwrapped.write_replay(out / "replay.html")
env.close()

# 3. the EE position error of both policies over the episode
t = np.arange(zero_err.shape[0]) * TASK["frame_skip"] * 1e-3  # the bundled models' control period is 1 ms
fig, ax = plt.subplots(figsize=(6.4, 3.6))
for err, label, color in ((zero_err, "zero action (the paper's controller)", "C0"),
                          (hand_err, "clip(100 e_p)", "C1")):
    mean, std = np.nanmean(err, axis=1), np.nanstd(err, axis=1)
    ax.fill_between(t, mean - std, mean + std, color=color, alpha=0.2)
    ax.plot(t, mean, color=color, label=label)
ax.set_xlabel("t [s]")
ax.set_ylabel("|e_p| [m]")
ax.set_title(f"EE position error of {N} environments (mean, band: ± 1 std)")
ax.set_ylim(bottom=0.0)
ax.legend()
fig.tight_layout()
fig.savefig(out / "rl_error.png", dpi=100)

# 4. the other action modes: the wrench of eq. (9), or each rotor's thrust (the rotor plant)
wrench = gymnasium.make_vec("amv_codegen/Reach-v0", num_envs=1, action_mode="wrench")
thrust = gymnasium.make_vec("amv_codegen/Reach-v0", num_envs=1, model="pelican_2dof_quadx", actuation="rotors",
                            action_mode="thrust")
for name, e in (("wrench", wrench), ("thrust", thrust)):
    print(f"{name} mode: actions {e.action_names}, a = -1 .. 1 commands {np.round(e.command_low, 2)} .. "
          f"{np.round(e.command_high, 2)} (N, N m), "
          f"observations {e.single_observation_space.shape}")

report(out, {
    "num_envs": N,
    "seed": SEED,
    "zero_action_mean_return": float(zero_ret.mean()),
    "hand_policy_mean_return": float(hand_ret.mean()),
    "episodes_improved": int(np.count_nonzero(hand_ret > zero_ret)),
    "zero_action_final_err_mm": float(1e3 * np.nanmean(zero_err[-1])),
    "hand_policy_final_err_mm": float(1e3 * np.nanmean(hand_err[-1])),
    "zero_action_initial_err_mm": float(1e3 * zero_err[0].mean()),
    "terminated": int(zero_crashed.sum() + hand_crashed.sum()),
    "episode_steps": int(zero_err.shape[0] - 1),
    "single_env_return": float(single_ret),
    "single_env_return_vector_env0": float(hand_ret[0]),
    "frame_shape": list(frame.shape),
    "wrench_action_size": int(wrench.single_action_space.shape[0]),
    "thrust_action_size": int(thrust.single_action_space.shape[0]),
}, quick=quick)
