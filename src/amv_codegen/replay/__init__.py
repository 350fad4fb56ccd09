"""A 3D replay of a simulation run in the browser, offline: ``replay.html`` in the run directory.

``python -m amv_codegen.replay RUN_DIR [--open]`` builds (or rebuilds) it from a
run directory (:mod:`amv_codegen.cli.replay`); ``amv-sim`` writes it after every
single run unless given ``--no-replay``.

Modules
-------
kinematics
    Poses of the base, the arm's links and the end effector for many rows at
    once, from the model file's kinematics (checked against the logged ``ee_pos``).
run
    Reading a run directory's log (``log.npz`` or ``log.csv``) and ``summary.json``.
page
    The page: the data (decimated frames, plots with the full-rate envelope,
    summary), three.js (``vendor/three``, MIT) and the player (``assets/``), inline.
meshes
    A bundled URDF model's visual meshes (STL beside its URDF), checked against
    the model, decimated and quantised for the page.
entries
    Batch entries chosen by index or as the worst N, re-run alone into run
    directories with their pages (``amv-sim --batch ... --replays``).
video
    The animation as an MP4 (ffmpeg) or a GIF (Pillow), drawn with matplotlib.
"""

from amv_codegen.replay.page import (
    DEFAULT_FRAME_RATE,
    GENERATOR,
    MAX_FRAMES,
    REPLAY_FILE,
    build_replay,
    is_replay,
    replay_html,
    replay_payload,
    write_replay,
)
from amv_codegen.replay.entries import select_entries, write_entry_run
from amv_codegen.replay.run import RunLog, RunReadError, read_run
from amv_codegen.replay.video import write_video

__all__ = [
    "DEFAULT_FRAME_RATE",
    "GENERATOR",
    "MAX_FRAMES",
    "REPLAY_FILE",
    "RunLog",
    "RunReadError",
    "build_replay",
    "is_replay",
    "read_run",
    "replay_html",
    "replay_payload",
    "select_entries",
    "write_entry_run",
    "write_replay",
    "write_video",
]
