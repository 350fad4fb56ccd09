"""The replay page: one self-contained HTML file with a 3D animation, plots and the run's summary.

:func:`replay_html` turns a run (a ``Result``, a :class:`~amv_codegen.replay.run.RunLog`
or a mapping of arrays named as ``Result``'s attributes) and its model into
the text of the page; :func:`build_replay` writes it to a file and
:func:`write_replay` into a run directory (``replay.html``, recorded in the
directory's ``RUN.json``).

What the page holds
-------------------
- the frames: every ``1 / frame_rate`` s of the log (at most
  :data:`MAX_FRAMES`, and the last row), with the world poses of the base, of
  each arm link and of the end effector computed here
  (:mod:`amv_codegen.replay.kinematics`) and the thrust command; the page
  interpolates between them (positions linearly, orientations by slerp);
- the plots (the paper's Fig. 4 and 5, base, joints, commands): at every
  frame the logged value, and the minimum and maximum of the full-rate log
  since the previous frame, so a fast oscillation keeps its amplitude;
- the summary (model, scenario, gains when known, outcome, notes);
- three.js (vendored in ``vendor/three``, MIT) and the player
  (``assets/player.js``), inline.

Numbers are float32 (7 significant digits), little-endian, base64.  The page
has a Content-Security-Policy of ``default-src 'none'``: it cannot fetch
anything, and a blocked request would be recorded in its ``data-errors``.
"""

from __future__ import annotations

import base64
import json
import math
import os
import re
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np

import amv_codegen.replay.kinematics as kinematics
from amv_codegen.replay.meshes import mesh_payload, visual_meshes
from amv_codegen.replay.run import LOG_FILES, RunLog, read_run
from amv_codegen.spec import files
from amv_codegen.spec.model import ModelSpec

__all__ = [
    "REPLAY_FILE",
    "GENERATOR",
    "DEFAULT_FRAME_RATE",
    "MAX_FRAMES",
    "THREE_VERSION",
    "frame_indices",
    "replay_payload",
    "replay_html",
    "build_replay",
    "write_replay",
    "is_replay",
]

#: File name of the page in a run directory.
REPLAY_FILE = "replay.html"
#: The page's ``<meta name="generator">``: how a file is recognised as a replay this package wrote.
GENERATOR = "amv-codegen replay"
#: Frames per simulated second kept for the animation and the plots.
DEFAULT_FRAME_RATE = 50.0
#: Most frames a page holds (a longer run gets a lower frame rate): bounds the page at ~10 MB.
MAX_FRAMES = 20_000
#: The vendored three.js release (``vendor/three/VENDOR.md``).
THREE_VERSION = "0.185.1"

_VENDOR = ("three.core.min.js", "three.module.min.js", "OrbitControls.js")

#: Colours of the scene (the tests look for the base's and the links' in screenshots).
COLORS = {
    "background": "#eef1f5",
    "base": "#e8702a",
    "base_dark": "#9a4a1c",
    "link": "#2b6cb0",
    "joint": "#f2b705",
    "thrust": "#0e9fb8",
    "target": "#c026d3",
    "trail": "#7c3aed",
    "base_trail": "#94a3b8",
}
_XYZ = ("#d62728", "#2ca02c", "#1f77b4")
_MORE = ("#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")


# --------------------------------------------------------------------------- input


def _spec_of(model) -> ModelSpec:
    spec = getattr(model, "spec", model)
    if not isinstance(spec, ModelSpec):
        raise TypeError(f"model must be a runtime Model or a ModelSpec, got {type(model).__name__}")
    return spec


_ARRAY_NAMES = ("t", "chi", "ee_pos", "ee_euler", "ee_pos_err", "ee_euler_err", "thrust", "body_moment",
                "joint_torque", "rotor_thrust", "target", "q")


def _source_parts(source) -> tuple[dict[str, np.ndarray], dict[str, Any], dict | None, dict]:
    """``(arrays, summary, gains, context)`` of a Result, a RunLog or a mapping."""
    if isinstance(source, RunLog):
        return dict(source.arrays), dict(source.summary), None, {"log": source.source.name, "metadata": source.metadata}
    if isinstance(source, Mapping):
        arrays = {k: np.asarray(v) for k, v in source.items() if k in _ARRAY_NAMES}
        return arrays, {}, None, {}
    arrays = {k: np.asarray(getattr(source, k)) for k in _ARRAY_NAMES if getattr(source, k, None) is not None}
    summary = source.summary() if callable(getattr(source, "summary", None)) else {}
    gains = getattr(source, "gains", None)
    gains = gains.as_dict() if callable(getattr(gains, "as_dict", None)) else None
    return arrays, dict(summary), gains, {}


def frame_indices(t: np.ndarray, *, frame_rate: float = DEFAULT_FRAME_RATE, max_frames: int = MAX_FRAMES) -> np.ndarray:
    """Rows of the log kept as frames.

    Parameters
    ----------
    t : numpy.ndarray, shape (N,)
        Log times, s, increasing.
    frame_rate : float, optional
        Frames per simulated second (> 0).
    max_frames : int, optional
        Upper bound on the frames (>= 2).

    Returns
    -------
    numpy.ndarray of int, shape (M,)
        ``0, s, 2 s, ...`` and ``N - 1``, with the stride ``s`` the log rows
        per ``1 / frame_rate`` s (at least 1), raised so that ``M <= max_frames``.
    """
    if not (frame_rate > 0 and math.isfinite(frame_rate)):
        raise ValueError(f"frame_rate must be a finite number > 0, got {frame_rate!r}")
    if max_frames < 2:
        raise ValueError(f"max_frames must be >= 2, got {max_frames!r}")
    t = np.asarray(t, dtype=float).reshape(-1)
    n = t.size
    if n <= 2:
        return np.arange(n)
    dt = float(np.median(np.diff(t)))
    stride = max(1, int(round(1.0 / (frame_rate * dt)))) if dt > 0 else 1
    stride = max(stride, math.ceil((n - 1) / (max_frames - 1)))
    idx = np.arange(0, n, stride)
    return idx if idx[-1] == n - 1 else np.append(idx, n - 1)


def _b64(values: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(values, dtype="<f4").tobytes()).decode("ascii")


# --------------------------------------------------------------------------- payload


def _geometry(spec: ModelSpec, *, total_mass: float, gravity: float, base_path: np.ndarray, target: np.ndarray | None,
              meshes: bool = True) -> dict:
    """Shapes and sizes of the scene, in the frames the page poses (link frames, B, world)."""
    rest = kinematics.vehicle_frames(spec, np.zeros((1, spec.nq)))
    # the model gives no base geometry: it is drawn to the arm's scale (its reach at q = 0)
    L = max(float(np.linalg.norm(rest.ee_p[0] - rest.base_p[0])), 0.15)
    n = len(spec.joints)
    links = []
    for i, joint in enumerate(spec.joints):
        end = spec.joints[i + 1].origin_xyz if i + 1 < n else spec.end_effector.origin_xyz
        links.append({"name": spec.links[i].name, "joint": joint.name, "type": joint.type,
                      "axis": [float(a) for a in joint.axis], "end": [float(x) for x in end]})
    mount = spec.joints[0].origin_xyz if n else spec.end_effector.origin_xyz
    rotors = getattr(spec, "rotors", ()) or ()
    if rotors:  # the model's rotors: a strut from B's origin to each, a disc per rotor
        pos = np.array([r.position for r in rotors], dtype=float)
        gaps = [np.linalg.norm(a - b) for i, a in enumerate(pos) for b in pos[i + 1:]]
        pad_radius = float(min(0.45 * min(gaps), 0.4 * L) if gaps else 0.3 * L)
        struts = [[[0.0, 0.0, 0.0], [float(x) for x in p]] for p in pos]
        pads = [{"position": [float(x) for x in r.position], "axis": [float(a) for a in r.axis],
                 "thrust_min": float(r.thrust_min), "thrust_max": float(r.thrust_max)} for r in rotors]
    else:  # no rotors in the model (the paper's ideal wrench): a generic body, its total thrust as one arrow
        r = 0.75 * L
        struts = [[[0.0, 0.0, 0.0], [r * sx / math.sqrt(2), r * sy / math.sqrt(2), 0.0]] for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
        pads, pad_radius = [], 0.0
    pts = base_path[np.all(np.isfinite(base_path), axis=1)].reshape(-1, 3)
    if target is not None:
        pts = np.vstack([pts, target[:3]])
    if pts.shape[0] == 0:
        pts = np.zeros((1, 3))
    lo, hi = pts.min(axis=0) - L, pts.max(axis=0) + L
    center = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo))
    direction = np.array([0.45, -1.0, 0.42])
    distance = max(4.0 * L, 0.75 * radius / math.tan(math.radians(20.0)))
    camera = center + distance * direction / np.linalg.norm(direction)
    extent = float(np.max(np.abs(pts[:, :2] - np.round(center[:2])))) if pts.size else 1.0
    size = float(max(2, 2 * math.ceil(extent + 1.0)))
    return {
        "scale": L,
        "base": {"size": [0.42 * L, 0.42 * L, 0.13 * L], "struts": struts, "strut_radius": 0.028 * L,
                 "pads": pads, "pad_radius": pad_radius},
        "mount": [float(x) for x in mount],
        "links": links,
        "link_radius": 0.035 * L,
        "joint_radius": 0.065 * L,
        "joint_length": 0.17 * L,
        "ee_axes": 0.3 * L,
        "thrust": {"hover": float(total_mass * gravity) or 1.0, "hover_length": 0.9 * L},
        "grid": {"size": size, "divisions": int(size / 0.25) if size <= 8 else int(size), "center": [float(round(c)) for c in center[:2]]},
        "world_axes": 0.5,
        "view": {"target": center.tolist(), "camera": camera.tolist()},
        "colors": COLORS,
        # the URDF's visual meshes where the model has bundled ones within the budget (replay.meshes)
        "meshes": mesh_payload(visual_meshes(spec)) if meshes else {"items": [], "triangles": 0, "bytes": 0,
                                                                    "note": "visual meshes not asked for"},
    }


#: The envelope of a series is left out when it is within this fraction of the series' range of the
#: frames' samples everywhere (it would not show: a plot is ~130 px high).
_ENVELOPE_SHOWS = 2e-3


def _series(name: str, color: str, y: np.ndarray, idx: np.ndarray, *, dash: bool = False) -> dict:
    """One curve: its samples at the frames (``v``) and the envelope of the full-rate log between frames."""
    y = np.asarray(y, dtype=float).reshape(-1)
    v, lo, hi = y[idx], np.fmin.reduceat(y, idx), np.fmax.reduceat(y, idx)
    out = {"name": name, "color": color, "dash": dash, "v": _b64(v), "lo": None, "hi": None}
    with np.errstate(invalid="ignore"):
        finite = np.isfinite(v)
        span = float(np.ptp(v[finite])) if finite.any() else 0.0
        spread = np.nanmax(np.abs(np.concatenate([hi - v, v - lo]))) if finite.any() else 0.0
    if spread > _ENVELOPE_SHOWS * span or not np.all(finite):
        out["lo"], out["hi"] = _b64(lo), _b64(hi)
    return out


def _angle_scale(values: np.ndarray) -> tuple[float, str]:
    finite = np.asarray(values, dtype=float)
    finite = finite[np.isfinite(finite)]
    peak = float(np.max(np.abs(finite))) if finite.size else 0.0
    return (1000.0, "mrad") if peak < 0.2 else (1.0, "rad")


def _plots(arrays: dict, idx: np.ndarray, spec: ModelSpec) -> list[dict]:
    """The plots of the page, in the order of the run's figures (Fig. 4, Fig. 5, base and joints, commands)."""
    out = []
    if "ee_pos_err" in arrays:
        e = arrays["ee_pos_err"].reshape(-1, 3)
        norm = np.linalg.norm(e, axis=1)
        out.append({"id": "ee_pos_err", "title": "EE position error p_ed - p_e (Fig. 4)", "unit": "m", "log": False,
                    "series": [_series(c, col, e[:, k], idx, dash=k == 1) for k, (c, col) in enumerate(zip("xyz", _XYZ))]
                    + [_series("|e|", "#111827", norm, idx, dash=True)]})
        out.append({"id": "ee_pos_err_norm", "title": "|p_ed - p_e|, log scale", "unit": "m", "log": True,
                    "refs": [{"value": 1e-2, "label": "1 cm", "color": "#d62728"}, {"value": 1e-3, "label": "1 mm", "color": "#9467bd"}],
                    "series": [_series("|e|", "#111827", np.where(norm > 0, norm, np.nan), idx)]})
    if "ee_euler_err" in arrays:
        e = arrays["ee_euler_err"].reshape(-1, 3)
        scale, unit = _angle_scale(e)
        out.append({"id": "ee_euler_err", "title": "EE attitude error phi_ed - phi_e (Fig. 5)", "unit": unit, "log": False,
                    "series": [_series(c, col, scale * e[:, k], idx) for k, (c, col) in enumerate(zip(("yaw", "pitch", "roll"), _XYZ))]})
    chi = arrays["chi"]
    out.append({"id": "base_position", "title": "base position", "unit": "m", "log": False,
                "series": [_series(c, col, chi[:, k], idx) for k, (c, col) in enumerate(zip("xyz", _XYZ))]})
    scale, unit = _angle_scale(chi[:, 3:6])
    out.append({"id": "base_attitude", "title": "base attitude (ZYX)", "unit": unit, "log": False,
                "series": [_series(c, col, scale * chi[:, 3 + k], idx) for k, (c, col) in enumerate(zip(("yaw psi", "pitch theta", "roll phi"), _XYZ))]})
    if spec.joints:
        units = {"rad" if j.type == "revolute" else "m" for j in spec.joints}
        out.append({"id": "joints", "title": "arm joints", "unit": " / ".join(sorted(units)), "log": False,
                    "series": [_series(f"q{i + 1} {j.name}", _MORE[i % len(_MORE)], chi[:, 6 + i], idx) for i, j in enumerate(spec.joints)]})
    if "thrust" in arrays:
        out.append({"id": "thrust", "title": "thrust command", "unit": "N", "log": False,
                    "series": [_series("thrust", COLORS["thrust"], arrays["thrust"], idx)]})
    rotors = getattr(spec, "rotors", ()) or ()
    if "rotor_thrust" in arrays and rotors and arrays["rotor_thrust"].shape[1] == len(rotors):
        f = arrays["rotor_thrust"]
        out.append({"id": "rotor_thrust", "title": "rotor thrusts (achieved)", "unit": "N", "log": False,
                    "refs": [{"value": rotors[0].thrust_max, "label": "max", "color": "#d62728"}]
                    if len({r.thrust_max for r in rotors}) == 1 else [],
                    "series": [_series(f"f{i + 1}", (_XYZ + _MORE)[i % 9], f[:, i], idx) for i in range(f.shape[1])]})
    if "body_moment" in arrays and arrays["body_moment"].shape[1] == 3:
        m = arrays["body_moment"]
        out.append({"id": "body_moment", "title": "body moment command", "unit": "N m", "log": False,
                    "series": [_series(c, col, m[:, k], idx) for k, (c, col) in enumerate(zip(("tau_x", "tau_y", "tau_z"), _XYZ))]})
    if "joint_torque" in arrays and arrays["joint_torque"].shape[1] == len(spec.joints) and spec.joints:
        tau = arrays["joint_torque"]
        units = {"N m" if j.type == "revolute" else "N" for j in spec.joints}
        out.append({"id": "joint_torque", "title": "joint torque command", "unit": " / ".join(sorted(units)), "log": False,
                    "series": [_series(f"tau{i + 1}", _MORE[i % len(_MORE)], tau[:, i], idx) for i in range(tau.shape[1])]})
    return out


def _num(v, fmt: str, default: str = "-") -> str:
    return default if v is None or not isinstance(v, (int, float)) or not math.isfinite(v) else format(v, fmt)


def _meta(spec: ModelSpec, arrays: dict, summary: dict, gains: dict | None, *, n_frames: int, frame_rate: float,
          log_name: str | None, target: np.ndarray | None) -> dict:
    """Title, outcome badge, rows and notes of the side panel (from the summary where it says, else from the arrays)."""
    t = arrays["t"]
    model = summary.get("model") or spec.name
    scenario = summary.get("scenario") or "run"
    rows: list[tuple[str, str]] = [("model", f"{model} ({len(spec.joints)} arm joints)"), ("scenario", str(scenario))]
    if "integrator" in summary:
        dt, cp = summary.get("dt_s"), summary.get("control_period_s")
        rows.append(("integration", f"{summary['integrator']}, dt {_num(dt and dt * 1e3, 'g')} ms, "
                                    f"control period {_num(cp and cp * 1e3, 'g')} ms"))
    rows.append(("simulated", f"{_num(float(t[-1]) if t.size else 0.0, '.4g')} s ({t.size} logged periods)"))
    if target is not None:
        rows.append(("target p_ed", "(" + ", ".join(f"{v:.4g}" for v in target[:3]) + ") m"))
        rows.append(("target phi_ed", "(" + ", ".join(f"{v:.4g}" for v in target[3:6]) + ") rad (yaw, pitch, roll)"))
    status = summary.get("status")
    if status is not None:
        rows.append(("status", str(status) + (f": {summary['divergence']}" if summary.get("divergence") else "")))
    if "ee_pos_err" in arrays and t.size:
        e = arrays["ee_pos_err"][-1]
        rows.append(("final EE position error", f"{_num(float(np.linalg.norm(e)), '.3e')} m"))
    if "ee_euler_err" in arrays and t.size:
        a = 1e3 * arrays["ee_euler_err"][-1]
        rows.append(("final EE attitude error", f"yaw {a[0]:+.3f}, pitch {a[1]:+.3f}, roll {a[2]:+.3f} mrad"))
    for key, label in (("time_below_1cm_s", "1 cm"), ("time_below_1mm_s", "1 mm")):
        if key in summary:
            v = summary[key]
            rows.append((f"EE error stays < {label} from", "not reached" if v is None else f"{v:.2f} s"))
    if summary.get("peak_tilt_rad") is not None:
        rows.append(("peak tilt", f"{math.degrees(summary['peak_tilt_rad']):.3g} deg"))
    if "gravity_compensation" in summary:
        rows.append(("joint gravity compensation", "on" if summary["gravity_compensation"] else "off (as in the paper)"))
    for key, label in (("dls_active_periods", "CLIK damped periods"), ("saturated_periods", "saturated periods")):
        if key in summary:
            rows.append((label, str(summary[key])))
    if summary.get("wall_time_s"):
        rtf = summary.get("real_time_factor")
        rows.append(("wall time", f"{summary['wall_time_s']:.3f} s" + (f" ({rtf:.0f}x real time)" if rtf else "")))
    rows.append(("this page", f"{n_frames} frames ({_num(frame_rate, '.3g')} per simulated s)"
                 + (f"; full-rate log in {log_name}" if log_name else "")))
    if status == "diverged":
        outcome = {"text": "diverged", "kind": "bad"}
    elif "converged" in summary:
        outcome = {"text": "converged", "kind": "ok"} if summary["converged"] else {"text": "not converged", "kind": "warn"}
    else:
        outcome = {"text": "outcome not recorded", "kind": "none"}
    return {
        "title": f"{model} · {scenario} · replay",
        "outcome": outcome,
        "rows": [list(r) for r in rows],
        "notes": [str(n) for n in summary.get("notes", [])],
        "gains": gains,
        "gains_note": "not recorded in this run directory (the page was built from its log; the sim writes "
                      "the gains into the page it builds itself)",
    }


def replay_payload(source, model, *, frame_rate: float = DEFAULT_FRAME_RATE, max_frames: int = MAX_FRAMES,
                   summary: Mapping | None = None, gains: Mapping | None = None, log_name: str | None = None,
                   meshes: bool = True) -> dict:
    """The data of the page (what ``script#replay-data`` holds), as a JSON-ready dict.

    Parameters
    ----------
    source : Result, RunLog or mapping
        The run: arrays ``t`` (N,), ``chi`` (N, 6 + n), ``ee_pos`` (N, 3)
        and ``ee_euler`` (N, 3) at least; ``ee_pos_err``, ``ee_euler_err``,
        ``thrust``, ``body_moment``, ``joint_torque`` and ``target`` (6,)
        when there.  A ``Result`` also gives its summary and gains.
    model : Model or ModelSpec
        The run's model (its kinematics and mass).
    frame_rate, max_frames : optional
        See :func:`frame_indices`.
    summary : mapping, optional
        ``Result.summary()`` (``summary.json``); overrides the source's.
    gains : mapping, optional
        ``Gains.as_dict()``; overrides the source's.
    log_name : str, optional
        The file holding the full-rate log, for the panel (a ``RunLog`` names its own).
    meshes : bool, optional
        Draw the URDF's visual meshes when the model has bundled ones
        (:mod:`amv_codegen.replay.meshes`); False: the simple shapes only.

    Returns
    -------
    dict
        ``format``, ``version``, ``meta`` (the side panel), ``geometry``,
        ``frames`` (``n``, ``t``, ``base_p``, ``base_q``, ``link_p``,
        ``link_q``, ``ee_p``, ``ee_q``, ``thrust``: base64 float32, quaternions
        ``[x, y, z, w]``), ``target`` (``p``, ``q``; None when the run does
        not say) and ``plots``.

    Raises
    ------
    ValueError
        An array is missing or of the wrong shape, or the model's kinematics
        do not give the logged end effector (:func:`kinematics.check_against_log`).
    """
    spec = _spec_of(model)
    arrays, src_summary, src_gains, context = _source_parts(source)
    summary = dict(summary) if summary is not None else src_summary
    gains = dict(gains) if gains is not None else src_gains
    missing = [k for k in ("t", "chi", "ee_pos", "ee_euler") if k not in arrays]
    if missing:
        raise ValueError(f"the run has no {', '.join(missing)}")
    t = np.asarray(arrays["t"], dtype=float).reshape(-1)
    n_rows = t.size
    for name, value in list(arrays.items()):
        value = np.asarray(value, dtype=float)
        if name in ("t", "thrust", "target"):
            arrays[name] = value.reshape(-1)
        elif value.ndim == 2 and value.shape[0] == n_rows:
            arrays[name] = value
        elif value.ndim == 1 and value.shape[0] == n_rows:  # a quantity of one column
            arrays[name] = value[:, None]
        else:
            raise ValueError(f"{name} has shape {value.shape}, expected ({n_rows}, k) for the {n_rows} rows of t")
    if "thrust" in arrays and arrays["thrust"].shape[0] != n_rows:
        raise ValueError(f"thrust has {arrays['thrust'].shape[0]} values, t has {n_rows}")
    chi = arrays["chi"]
    target = arrays.pop("target", None)
    if target is None and summary.get("target") is not None:
        target = np.asarray(summary["target"], dtype=float)
    if target is None and context.get("metadata", {}).get("target"):
        target = np.asarray(context["metadata"]["target"], dtype=float)
    target = None if target is None or target.size != 6 or not np.all(np.isfinite(target)) else target.reshape(6)
    if "ee_pos_err" not in arrays and target is not None:
        arrays["ee_pos_err"] = target[:3] - arrays["ee_pos"]
    if "ee_euler_err" not in arrays and target is not None:
        arrays["ee_euler_err"] = (target[3:] - arrays["ee_euler"] + math.pi) % (2 * math.pi) - math.pi

    idx = frame_indices(t, frame_rate=frame_rate, max_frames=max_frames) if n_rows else np.zeros(0, dtype=int)
    # the kinematics at the kept rows only (what is drawn), checked there against the logged end effector
    # a free-flyer run's base pose from its quaternion (large attitudes replay exactly)
    frames = kinematics.vehicle_frames(spec, chi[idx], q=arrays["q"][idx] if "q" in arrays else None)
    kinematics.check_against_log(frames, arrays["ee_pos"][idx], model_name=spec.name)
    total_mass = float(getattr(model, "total_mass", spec.total_mass))
    frames_out = {
        "n": int(idx.size),
        "t": _b64(t[idx]),
        "base_p": _b64(frames.base_p),
        "base_q": _b64(kinematics.matrices_to_quaternions(frames.base_R)),
        "link_p": _b64(frames.link_p),
        "link_q": _b64(kinematics.matrices_to_quaternions(frames.link_R)),
        "ee_p": _b64(frames.ee_p),
        "ee_q": _b64(kinematics.matrices_to_quaternions(frames.ee_R)),
        "thrust": _b64(arrays["thrust"][idx]) if "thrust" in arrays else None,
        "rotor_thrust": _b64(arrays["rotor_thrust"][idx]) if "rotor_thrust" in arrays else None,
    }
    target_out = None
    if target is not None:
        q = kinematics.matrices_to_quaternions(kinematics.zyx_matrices(target[3:6].reshape(1, 3)))[0]
        target_out = {"p": target[:3].tolist(), "q": q.tolist()}
    duration = float(t[-1] - t[0]) if n_rows > 1 else 0.0
    rate = (idx.size - 1) / duration if duration > 0 else float(frame_rate)
    geometry = _geometry(spec, total_mass=total_mass, gravity=float(spec.gravity), base_path=frames.base_p,
                         target=target, meshes=meshes)
    meta = _meta(spec, arrays, summary, gains, n_frames=int(idx.size), frame_rate=rate,
                 log_name=log_name or context.get("log"), target=target)
    meta["rows"].insert(len(meta["rows"]) - 1, ["3D model", geometry["meshes"]["note"] if geometry["meshes"]["items"]
                                                else "simple shapes from the kinematics ("
                                                + geometry["meshes"]["note"] + ")"])
    return {
        "format": GENERATOR,
        "version": 1,
        "meta": meta,
        "geometry": geometry,
        "frames": frames_out,
        "target": target_out,
        "plots": _plots(arrays, idx, spec) if n_rows else [],
    }


# --------------------------------------------------------------------------- page


def _text(*parts: str) -> str:
    return (resources.files("amv_codegen.replay").joinpath(*parts)).read_text(encoding="utf-8")


def _inline_safe(name: str, text: str) -> str:
    # a script element ends at the first "</script"; "<!--" could open an escaped section
    if re.search(r"</script|<!--", text, flags=re.IGNORECASE):
        raise RuntimeError(f"{name} cannot be inlined in a <script> element (it contains '</script' or '<!--')")
    return text


def replay_html(source, model, *, frame_rate: float = DEFAULT_FRAME_RATE, max_frames: int = MAX_FRAMES,
                summary: Mapping | None = None, gains: Mapping | None = None, log_name: str | None = None,
                meshes: bool = True) -> str:
    """The replay page of a run, as text (see :func:`replay_payload` for the parameters).

    Returns
    -------
    str
        One HTML document that needs nothing else: the player, its styles,
        three.js and the data are inline.
    """
    payload = replay_payload(source, model, frame_rate=frame_rate, max_frames=max_frames, summary=summary, gains=gains,
                             log_name=log_name, meshes=meshes)
    # "<" never appears in the JSON as such, so no "</script" can end its element early
    data = json.dumps(payload, separators=(",", ":"), allow_nan=False).replace("<", "\\u003c")
    html_escape = {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;"}
    title = "".join(html_escape.get(c, c) for c in payload["meta"]["title"])
    parts = {
        "GENERATOR": GENERATOR,
        "TITLE": title,
        "CSS": _inline_safe("player.css", _text("assets", "player.css")),
        "DATA": data,
        "THREE_CORE": _inline_safe("three.core.min.js", _text("vendor", "three", _VENDOR[0])),
        "THREE_MODULE": _inline_safe("three.module.min.js", _text("vendor", "three", _VENDOR[1])),
        "THREE_ORBIT": _inline_safe("OrbitControls.js", _text("vendor", "three", _VENDOR[2])),
        "PLAYER": _inline_safe("player.js", _text("assets", "player.js")),
        "FOOTER": f"amv-codegen replay · 3D by three.js {THREE_VERSION} (MIT licence, vendored and inline) · "
                  "works offline, fetches nothing",
    }
    # one pass: a placeholder inside an inserted part is never replaced
    return re.sub(r"%%([A-Z_0-9]+)%%", lambda m: parts[m.group(1)], _text("assets", "page.html"))


def is_replay(path: str | Path) -> bool:
    """Whether a file is a replay page this package wrote (its ``<meta name="generator">``)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(1024)
    except OSError:
        return False
    return f'<meta name="generator" content="{GENERATOR}">'.encode() in head


def _write_text(path: Path, text: str) -> None:
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text)


def build_replay(source, model, out_path: str | Path, *, frame_rate: float = DEFAULT_FRAME_RATE,
                 max_frames: int = MAX_FRAMES, summary: Mapping | None = None, gains: Mapping | None = None,
                 meshes: bool = True) -> Path:
    """Write the replay page of a run to a file.

    Parameters
    ----------
    source, model, frame_rate, max_frames, summary, gains, meshes
        As :func:`replay_payload`.
    out_path : str or Path
        The file to write: new, or a replay page written before (replaced).

    Returns
    -------
    Path
        ``out_path``.

    Raises
    ------
    FileExistsError
        ``out_path`` exists and is not a replay page (it is left untouched).
    ValueError
        As :func:`replay_payload` (nothing is written).
    """
    out_path = Path(out_path)
    if out_path.exists() and not (out_path.is_file() and is_replay(out_path)):
        raise FileExistsError(f"{str(out_path)!r} exists and is not a replay page; nothing was written")
    html = replay_html(source, model, frame_rate=frame_rate, max_frames=max_frames, summary=summary, gains=gains,
                       meshes=meshes)
    # a fresh temporary created exclusively, then renamed: never written through a planted link
    return files.write_text(out_path, html)


def write_replay(run_dir: str | Path, source=None, *, model=None, frame_rate: float = DEFAULT_FRAME_RATE,
                 max_frames: int = MAX_FRAMES, meshes: bool = True) -> Path:
    """Write ``replay.html`` into a run directory, recorded in its ``RUN.json``.

    Parameters
    ----------
    run_dir : str or Path
        A run directory of ``amv-sim``.
    source : Result, optional
        The run just simulated (its gains appear in the page); by default the
        directory's own log and summary (:func:`~amv_codegen.replay.run.read_run`).
    model : Model or ModelSpec, optional
        The run's model; the bundled benchmark by default.
    frame_rate, max_frames : optional
        See :func:`frame_indices`.
    meshes : bool, optional
        As :func:`replay_payload`.

    Returns
    -------
    Path
        ``run_dir / "replay.html"``.

    Raises
    ------
    RunReadError
        ``source`` is None and the directory's log cannot be read.
    ValueError
        The model is not the run's (the message says so).
    RunDirError
        The directory is incomplete, or holds a ``replay.html`` that is not ours.
    OSError
        The page cannot be written.
    """
    from amv_codegen.sim.rundir import add_run_file

    run_dir = Path(run_dir)
    if source is None:
        source = read_run(run_dir)
    if model is None:
        from amv_codegen.runtime.model import load_model

        model = load_model()
    log_name = next((f for f in LOG_FILES if (run_dir / f).is_file()), None)
    html = replay_html(source, model, frame_rate=frame_rate, max_frames=max_frames, log_name=log_name, meshes=meshes)
    return add_run_file(run_dir, REPLAY_FILE, lambda p: _write_text(p, html), ours=is_replay)
