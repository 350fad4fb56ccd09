"""Every script in examples/ runs (the tests' durations) and writes the figures its tutorial shows, and its numbers."""

from __future__ import annotations

from pathlib import Path

import pytest

from conftest import BENCHMARK_EXAMPLES, EXAMPLES

ROOT = Path(__file__).resolve().parents[1]
TUTORIALS = ROOT / "docs" / "tutorials"


def test_every_example_script_is_run_by_the_tests():
    scripts = {p.stem for p in (ROOT / "examples").glob("*.py") if not p.name.startswith("_")}
    assert scripts == set(EXAMPLES) | BENCHMARK_EXAMPLES and not set(EXAMPLES) & BENCHMARK_EXAMPLES


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_example_runs_and_writes_its_figures_and_numbers(example_runs, name):
    out, numbers, proc = example_runs[name]
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert numbers is not None and numbers["quick"] is EXAMPLES[name]
    assert list(out.glob("*.png")), f"{name} wrote no figure"
    # every status a run reports is numerically ok
    statuses = [v for k, v in numbers.items() if k == "status"]
    for s in statuses:
        assert s == "ok" or (isinstance(s, list) and set(s) == {"ok"}), s


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_every_figure_a_tutorial_shows_is_one_its_example_writes(example_runs, name):
    import re

    shown = set()
    for page in TUTORIALS.glob("*.md"):
        shown |= {m for m in re.findall(r"\]\(\.\./figures/([\w/.-]+\.png)\)", page.read_text())}
    written = {f"{name}/{p.name}" for p in example_runs[name][0].glob("*.png")}
    mine = {s for s in shown if s.startswith(f"{name}/")}
    assert mine, f"no tutorial shows a figure of examples/{name}.py"
    assert mine <= written, sorted(mine - written)


def test_the_examples_that_run_as_shown_converge(example_runs):
    for name in ("reach", "rotors", "urdf_import"):
        assert example_runs[name][1]["converged"] is True, name
    sweep = example_runs["sweep_dask"][1]
    assert sweep["runs"] == sweep["runs_within_1cm"] == 64  # every run converges: time_to_1cm defined


def test_rl_reach_hand_policy_beats_the_controller_alone_and_make_flies_env_0(example_runs):
    out, n, _ = example_runs["rl_reach"]
    assert n["terminated"] == 0 and n["episode_steps"] == 40
    # the saturating correction along e_p wins every episode, by a margin (docs/rl.md: about PPO's -27.26)
    assert n["episodes_improved"] == n["num_envs"]
    assert n["hand_policy_mean_return"] > n["zero_action_mean_return"] + 5.0
    assert n["hand_policy_final_err_mm"] < 0.5 * n["zero_action_final_err_mm"]
    # gymnasium.make with the same seed flies the vector run's environment 0, bit for bit
    assert n["single_env_return"] == n["single_env_return_vector_env0"]
    assert n["frame_shape"] == [360, 480, 3]
    page = (out / "replay.html").read_text()
    assert page.lstrip().lower().startswith("<!doctype html") and len(page) > 10_000
