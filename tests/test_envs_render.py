"""amv_codegen.envs.render: rgb_array frames of a reach environment and the replay page of an episode."""

from __future__ import annotations

import base64
import html
import json
import re
import subprocess

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from amv_codegen.envs import REACH_ID, ReachEnv, ReachVectorEnv
from amv_codegen.replay import is_replay

pytestmark = pytest.mark.tools("cc")


def _payload(text: str) -> dict:
    m = re.search(r'<script type="application/json" id="replay-data">(.*?)</script>', text, re.S)
    assert m, "no replay-data element"
    return json.loads(m.group(1))


def _f32(b64: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(b64), dtype="<f4").astype(float)


def test_a_frame_is_an_rgb_uint8_image_that_changes_with_the_state():
    env = ReachVectorEnv(2, frame_skip=10, render_mode="rgb_array", render_size=(320, 240), render_envs=(0, 1))
    env.reset(seed=0)
    f0, g0 = env.render()
    assert f0.shape == g0.shape == (240, 320, 3) and f0.dtype == np.uint8
    assert len(np.unique(f0.reshape(-1, 3), axis=0)) > 10  # a drawing, not a blank
    again = env.render()[0]
    assert np.array_equal(f0, again)  # the same state draws the same image
    for _ in range(30):
        env.step(np.ones((2, 6)))
    assert np.count_nonzero(np.any(env.render()[0] != f0, axis=2)) > 100
    assert ReachVectorEnv(1).render() is None  # no render_mode: no frames


def test_the_single_environment_renders_through_gymnasium_make():
    env = gymnasium.make(REACH_ID, render_mode="rgb_array", model="pelican_2dof_quadx", actuation="rotors")
    env.reset(seed=1)
    frame = env.render()
    assert frame.shape == (360, 480, 3) and frame.dtype == np.uint8
    with pytest.raises(ValueError, match="render_mode"):
        ReachEnv(render_mode="human")
    check_env(ReachEnv(render_mode="rgb_array", frame_skip=5))  # Gymnasium's checker, its render check included


def test_the_replay_page_of_a_finished_episode_is_written_and_holds_its_rows(tmp_path):
    steps = 12
    env = ReachVectorEnv(3, frame_skip=10, max_episode_steps=steps, record_envs=(1,))
    env.reset(seed=4)
    states = []
    for t in range(steps):
        env.step(np.full((3, 6), 0.3))
        states.append(env.states()[0][1])
    goal = env.goals[1]
    env.step(np.zeros((3, 6)))  # the autoreset step: a new episode begins, the finished one is kept
    env.step(np.zeros((3, 6)))
    path = env.write_replay(tmp_path / "replay.html", env_index=1)
    assert is_replay(path)
    data = _payload(path.read_text())
    fr = data["frames"]
    assert fr["n"] == steps + 1  # the reset row and one row per step
    np.testing.assert_allclose(_f32(fr["t"]), np.arange(steps + 1) * 10 * env.control_period, atol=1e-6)
    np.testing.assert_allclose(_f32(fr["base_p"]).reshape(-1, 3)[1:], np.array(states)[:, :3], atol=1e-6)
    np.testing.assert_allclose(data["target"]["p"], goal[:3])
    assert "truncated" in data["meta"]["title"]
    with pytest.raises(ValueError, match="record_envs"):
        env.write_replay(tmp_path / "other.html", env_index=0)
    mine = tmp_path / "notes.html"
    mine.write_text("my notes")
    with pytest.raises(FileExistsError):
        env.write_replay(mine, env_index=1)
    assert mine.read_text() == "my notes"


@pytest.mark.tools("chromium")
def test_the_episode_page_loads_in_a_browser_without_errors(tmp_path):
    env = ReachEnv(frame_skip=10, max_episode_steps=20, render_mode="rgb_array")
    env.reset(seed=2)
    done = False
    while not done:
        _, _, te, tr, _ = env.step(np.zeros(6))
        done = te or tr
    path = env.write_replay(tmp_path / "replay.html")
    flags = ["--headless", "--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--no-first-run",
             "--disable-extensions", "--disable-background-networking", "--window-size=1280,800",
             "--virtual-time-budget=8000", f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom"]
    proc = subprocess.run(["chromium", *flags, f"{path.resolve().as_uri()}#t=0.1"], capture_output=True, text=True,
                          timeout=300, check=True)
    attrs = dict(re.findall(r'([a-z0-9-]+)="([^"]*)"', re.search(r"<html([^>]*)>", proc.stdout).group(1)))
    assert attrs.get("data-status") == "ready", attrs
    assert json.loads(html.unescape(attrs["data-errors"])) == []
