"""The first five minutes: the first-compile message, video-export progress and tune's run-time estimate."""

from __future__ import annotations

import types

import pytest

from amv_codegen import sim
from amv_codegen.cli import tune as tune_cli
from amv_codegen.replay.page import replay_payload
from amv_codegen.replay.video import run_span, write_video
from amv_codegen.runtime import compiled
from amv_codegen.runtime.model import load_model


def test_a_first_compile_that_lasts_says_so_once_on_stderr(tmp_path, monkeypatch, capfd):
    monkeypatch.setenv("AMV_CODEGEN_CACHE", str(tmp_path / "cache"))
    src = tmp_path / "big.c"
    # 90 kB of source: over a second at -O3 by the throughput table, though a comment compiles in no time
    src.write_text("/*" + "x" * 90_000 + "*/\nint amv_front_door(void) { return 7; }\n")
    compiled.compile_library([src], tag="front-door")
    err = capfd.readouterr().err
    assert "compiling front-door (first run, ~3 s;" in err and str(tmp_path / "cache") in err
    compiled.compile_library([src], tag="front-door")  # cached: silent
    assert capfd.readouterr().err == ""


def test_a_small_first_compile_is_silent(tmp_path, monkeypatch, capfd):
    monkeypatch.setenv("AMV_CODEGEN_CACHE", str(tmp_path / "cache"))
    src = tmp_path / "small.c"
    src.write_text("int amv_front_door_small(void) { return 1; }\n")
    compiled.compile_library([src], tag="front-door-small")
    assert capfd.readouterr().err == ""


def test_video_export_reports_its_progress_frame_by_frame(tmp_path):
    model = load_model()
    payload = replay_payload(sim.run(duration=2.0, model=model), model, frame_rate=10, meshes=False)
    assert run_span(payload) == pytest.approx(2.0, abs=0.11)
    seen = []
    info = write_video(payload, tmp_path / "v.gif", fps=2, speed=1.0, progress=seen.append)
    assert len(seen) == info["frames"] >= 4
    assert seen == sorted(seen) and seen[-1] == 1.0 and seen[0] > 0


def test_tune_run_time_estimate_counts_the_budget_and_the_validation():
    tuner = types.SimpleNamespace(cost_cases=[1, 2, 3], robust=0.2,
                                  scenario=types.SimpleNamespace(duration=120.0),
                                  search_scenario=types.SimpleNamespace(duration=30.0))
    # each candidate: 0.3 s of runs and up to 1 + CHEAP_FACTOR stability checks of 0.1 s; a full-scenario run 0.1 s x 4
    n_val = 2 * (1 + 9 + len(tune_cli.tuning.CHECK_TARGETS))
    per_candidate = 0.3 + (1 + tune_cli.CHEAP_FACTOR) * 0.1
    assert tune_cli._expected_seconds(tuner, 100, 0.3, 0.1) == pytest.approx(100 * per_candidate + n_val * 0.4)
