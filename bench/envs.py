"""Throughput of the reach environment (amv_codegen.envs, docs/rl.md): ``python -m bench.envs``.

Environment steps per second (one step = ``frame_skip`` control periods of every environment, random
actions) of :class:`~amv_codegen.envs.ReachVectorEnv` for N = 1, 64, 1024 and frame_skip = 1, 10, on
the ideal plant (``--actuation rotors``: the rotor plant of pelican_2dof_quadx).  Prints one line per
case and, with ``--json PATH``, writes them.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from amv_codegen.envs import ReachVectorEnv


def measure(num_envs: int, frame_skip: int, *, model: str, actuation: str, seconds: float = 1.0) -> dict:
    """Steps per second of one configuration: at least 3 steps and ``seconds`` of stepping after a warm-up."""
    env = ReachVectorEnv(num_envs, model=model, actuation=actuation, frame_skip=frame_skip)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.0, 1.0, (8, num_envs, 6))
    env.step(actions[0])
    calls, t0 = 0, time.perf_counter()
    while calls < 3 or time.perf_counter() - t0 < seconds:
        env.step(actions[calls % 8])
        calls += 1
    wall = time.perf_counter() - t0
    steps = calls * num_envs
    return {"num_envs": num_envs, "frame_skip": frame_skip, "model": model, "actuation": actuation,
            "threads": env.threads, "env_steps_per_s": steps / wall, "periods_per_s": steps * frame_skip / wall,
            "us_per_vector_step": 1e6 * wall / calls}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.envs", description=__doc__.splitlines()[0])
    ap.add_argument("--actuation", default="ideal", choices=("ideal", "rotors"))
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    model = "pelican_2dof" if args.actuation == "ideal" else "pelican_2dof_quadx"
    rows = []
    for fs in (1, 10):
        for n in (1, 64, 1024):
            r = measure(n, fs, model=model, actuation=args.actuation, seconds=args.seconds)
            rows.append(r)
            print(f"{model} {args.actuation:6s} N={n:5d} frame_skip={fs:3d}: {r['env_steps_per_s']:12,.0f} env steps/s "
                  f"({r['periods_per_s']:12,.0f} periods/s, {r['us_per_vector_step']:9.1f} us per step)", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
