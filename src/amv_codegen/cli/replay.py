"""``python -m amv_codegen.replay RUN_DIR [--open]``: build (or rebuild) a run directory's ``replay.html``.

The page (:mod:`amv_codegen.replay`) is one self-contained HTML file: a 3D
animation of the vehicle, the run's plots synchronised with it and the
summary; it opens from ``file://`` with no network.  ``amv-sim`` writes it
after every single run (unless ``--no-replay``); this command makes one for an
older run directory, or again with another ``--fps``; ``--video FILE.mp4|FILE.gif``
also writes the animation as a video (:mod:`amv_codegen.replay.video`; MP4 needs
``ffmpeg``, GIF only Pillow), ``--no-meshes`` draws the simple shapes even for a
model with bundled URDF visual meshes (:mod:`amv_codegen.replay.meshes`).

Exit status (:mod:`amv_codegen.cli.common`)
-------------------------------------------
0
    The page was written; its path and size are printed.
1
    The bundled model has not been generated (``make derive``).
2
    Bad input, one line: no such run directory, no readable log in it, an
    incomplete run directory, a model that is not the run's, an ``--out``
    that is not a replay page, a page that cannot be written.  Nothing is
    changed.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import webbrowser
from pathlib import Path
from typing import Sequence

from amv_codegen.cli.common import EXIT_BAD_INPUT, EXIT_FAILURE, EXIT_OK, BadInput, Parser, interruptible, parse_command_line, print_error

__all__ = ["PROG", "build_parser", "main"]

PROG = "python -m amv_codegen.replay"


def _frame_rate(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v) or v <= 0.0 or v > 1000.0:
        raise argparse.ArgumentTypeError(f"must be a number in (0, 1000] frames per simulated second, got {text!r}")
    return v


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v) or v <= 0.0 or v > 1000.0:
        raise argparse.ArgumentTypeError(f"must be a number in (0, 1000], got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m amv_codegen.replay`` (its ``error`` raises :class:`BadInput`)."""
    from amv_codegen.replay import DEFAULT_FRAME_RATE, MAX_FRAMES, REPLAY_FILE

    p = Parser(
        prog=PROG,
        description=(
            f"Build {REPLAY_FILE} for a run directory of amv-sim: a 3D replay of the flight (base, arm links and "
            "joints, end-effector frame, target, trail) with play/pause, scrub, speed and camera controls, the "
            "run's plots synchronised with it and the summary. One self-contained file; it works offline from "
            "file:// and fetches nothing."
        ),
        epilog="Exit status: 0 written; 1 the bundled model is not generated; 2 bad input (one line, nothing changed).",
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="run directory (log.npz or log.csv, summary.json)")
    p.add_argument("--open", action="store_true", help="open the page in the default web browser afterwards")
    p.add_argument(
        "--model", metavar="DIR", default=None,
        help="generated model directory the run was flown with (default: the bundled benchmark); the page "
        "is refused if its kinematics do not reproduce the logged end-effector position",
    )
    p.add_argument(
        "--out", metavar="FILE", default=None,
        help=f"write the page here instead of RUN_DIR/{REPLAY_FILE} (a new file or an earlier replay page)",
    )
    p.add_argument(
        "--fps", metavar="HZ", type=_frame_rate, default=DEFAULT_FRAME_RATE,
        help=f"frames kept per simulated second (default {DEFAULT_FRAME_RATE:g}; at most {MAX_FRAMES} frames "
        "in all). The page interpolates between frames; its plots also show the full-rate log's range "
        "between them.",
    )
    p.add_argument(
        "--no-meshes", action="store_true",
        help="draw the simple shapes from the kinematics even when the model has bundled URDF visual meshes",
    )
    p.add_argument(
        "--video", metavar="FILE", default=None,
        help="also write the animation as a video: FILE.mp4 (H.264, needs the ffmpeg program) or FILE.gif "
        "(Pillow only); drawn with matplotlib from the page's frames",
    )
    p.add_argument(
        "--video-fps", metavar="HZ", type=_positive, default=None,
        help="video frames per second (default 25)",
    )
    p.add_argument(
        "--video-speed", metavar="X", type=_positive, default=None,
        help="simulated seconds per video second (default 1, or faster so the video lasts at most 30 s)",
    )
    return p


def _run_model(log) -> tuple[str | None, str]:
    """The model a run was flown with, and what says so: ``summary.json``, else ``log.npz``'s own metadata."""
    for name, where in ((log.summary.get("model"), "summary.json"), (log.metadata.get("model"), log.source.name)):
        if isinstance(name, str) and name:
            return name, where
    return None, ""


def _load_model(value: str | None, run_model: str | None, where: str = "summary.json"):
    from amv_codegen.runtime.model import GeneratedModelError, load_model

    try:
        model = load_model(value)
    except FileNotFoundError as exc:
        if value is None:
            raise _NoBundledModel(str(exc)) from None
        raise BadInput(f"--model {value!r}: {exc}") from None
    except (GeneratedModelError, ValueError) as exc:
        raise BadInput(f"--model {value!r}: {exc}") from None
    if run_model and run_model != model.name:
        raise BadInput(
            f"the run was flown with model {run_model!r} ({where}), "
            + (f"--model {value!r} is {model.name!r}" if value else f"the bundled model is {model.name!r}: pass its generated directory with --model")
        )
    return model


class _NoBundledModel(Exception):
    """The bundled model has not been generated (``make derive``)."""


@interruptible(PROG)
def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name; ``sys.argv[1:]`` by default.

    Returns
    -------
    int
        :data:`EXIT_OK`, :data:`EXIT_FAILURE` or :data:`EXIT_BAD_INPUT` (``--help``: 0).
    """
    from amv_codegen.replay import REPLAY_FILE, RunReadError, build_replay, read_run, write_replay
    from amv_codegen.sim.rundir import RunDirError

    args, status = parse_command_line(build_parser(), argv, prog=PROG)
    if args is None:
        return status

    try:
        log = read_run(args.run_dir)
        model = _load_model(args.model, *_run_model(log))
        if args.video is not None:
            from amv_codegen.replay.video import VIDEO_SUFFIXES

            if Path(args.video).suffix.lower() not in VIDEO_SUFFIXES:
                raise BadInput(f"--video {args.video!r}: expected a file name ending in {' or '.join(VIDEO_SUFFIXES)}")
            if Path(args.video).suffix.lower() == ".mp4" and shutil.which("ffmpeg") is None:
                raise BadInput(f"--video {args.video!r}: MP4 needs the ffmpeg program (apt-get install ffmpeg); "
                               "a .gif needs only Pillow")
        if args.out is None:
            path = write_replay(args.run_dir, log, model=model, frame_rate=args.fps, meshes=not args.no_meshes)
        else:
            path = build_replay(log, model, args.out, frame_rate=args.fps, meshes=not args.no_meshes)
    except _NoBundledModel as exc:
        print_error(exc, prog=PROG)
        return EXIT_FAILURE
    except (BadInput, RunReadError, RunDirError, FileExistsError, ValueError) as exc:
        print_error(exc, prog=PROG)
        return EXIT_BAD_INPUT
    except OSError as exc:
        where = args.out or str(Path(args.run_dir) / REPLAY_FILE)
        print_error(f"{where!r}: cannot write the page: {exc.strerror or exc}", prog=PROG)
        return EXIT_BAD_INPUT

    print(f"{path} ({path.stat().st_size / 1e6:.2f} MB)")
    if args.video is not None:
        from amv_codegen.replay.page import replay_payload
        from amv_codegen.replay.video import DEFAULT_FPS, run_span, write_video

        from amv_codegen.cli.sim import ProgressBar

        payload = replay_payload(log, model, frame_rate=args.fps, meshes=False)
        bar = ProgressBar(run_span(payload), delay=1.0)  # a frame takes 50-100 ms: a long video takes minutes
        try:
            info = write_video(payload, args.video, fps=args.video_fps or DEFAULT_FPS, speed=args.video_speed,
                               progress=bar)
        except (OSError, RuntimeError, ValueError) as exc:
            bar.close()
            print_error(f"--video {args.video!r}: cannot write the video: {getattr(exc, 'strerror', None) or exc}", prog=PROG)
            return EXIT_BAD_INPUT
        bar.close()
        print(f"{info['path']} ({info['frames']} frames, {info['seconds']:.1f} s at {info['speed']:g}x, "
              f"{Path(info['path']).stat().st_size / 1e6:.2f} MB)")
    if args.open:
        webbrowser.open(path.resolve().as_uri())
    return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
