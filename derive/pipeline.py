"""The whole derivation of one model file into ``OUT/<model name>/``."""

from __future__ import annotations

import ctypes
import errno
import json
import os
import secrets
import shutil
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import sympy as sp

from amv_codegen.contract.digest import contract_digest
from amv_codegen.spec.model import ModelSpec

from . import closed_loop, dynamics, freeflyer, kinematics
from .emit import CASADI_INT, HEADER_TAG, Emitter
from .urdf import load_source
from .vehicle import build_vehicle, inertial_defaults

__all__ = ["GENERATORS", "OutputError", "derive_manifest", "derive_model", "write_model"]

# Order matters only for the manifest's function list; every generator is independent.
GENERATORS = (
    kinematics.generate_ee_pose,
    kinematics.generate_jacobians,
    kinematics.generate_clik_kinematics,
    dynamics.generate_input_matrix,
    dynamics.generate_generalized_force,
    dynamics.generate_mass_matrix,
    dynamics.generate_gravity,
    dynamics.generate_energy,
    dynamics.generate_mass_matrix_rate,
    dynamics.generate_coriolis_matrix,
    dynamics.generate_bias,
    dynamics.generate_forward_dynamics,
    dynamics.generate_inverse_dynamics,
    dynamics.generate_fd_derivatives,
    dynamics.generate_fd_commands,
    dynamics.generate_command_response,
    dynamics.generate_fd_external,
    dynamics.generate_link_points,
    *freeflyer.GENERATORS,
    closed_loop.generate_closed_loop,
)


def write_model(spec: ModelSpec, out_dir: Path, *, parametric_inertia: bool = False, bake_zero_payload: bool = False, log=None,
                model_text: str | None = None) -> dict:
    """Derive ``spec`` and write every file into the existing, empty ``out_dir``.

    ``model.toml`` is a copy of ``spec.source``, or ``model_text`` when given: the
    resolved model of a URDF source (:func:`derive.urdf.load_source`), whose sha256 is
    ``spec.sha256``.

    ``MANIFEST.json`` is written last: it records the sha256 of every other
    file and the contract digest, which the runtime checks before loading.
    Returns the manifest.
    """
    t0 = time.perf_counter()
    v = build_vehicle(spec, parametric_inertia=parametric_inertia, bake_zero_payload=bake_zero_payload)
    src_name = Path(spec.source).name
    em = Emitter(v, out_dir, source_name=src_name)
    for gen in GENERATORS:
        t = time.perf_counter()
        gen(v, em)
        if log:
            log(f"  {gen.__name__.removeprefix('generate_'):<20s} {time.perf_counter() - t:6.2f} s")
    if model_text is None:
        shutil.copyfile(spec.source, out_dir / "model.toml")
    else:
        (out_dir / "model.toml").write_bytes(model_text.encode())
    manifest = {
        "generator": HEADER_TAG,
        "contract_digest": contract_digest(),
        "model": spec.name,
        "source": src_name,
        "source_sha256": spec.sha256,
        "nq": spec.nq,
        "n_joints": spec.n_joints,
        "joints": [{"name": j.name, "type": j.type} for j in spec.joints],
        "parametric_inertia": parametric_inertia,
        "payload_input": not bake_zero_payload,
        "inertial_defaults": inertial_defaults(spec) if parametric_inertia else None,
        "payload_default": [0.0, 0.0, 0.0, 0.0],
        "tools": {"sympy": sp.__version__, "casadi": ca.__version__},
        "casadi_int": CASADI_INT,
        "placeholders": len(v.prog.defs),
        "trig_index": closed_loop.trig_index(v),
    }
    em.write_manifest(manifest)
    if log:
        log(f"  total                {time.perf_counter() - t0:6.2f} s")
    return manifest


class OutputError(Exception):
    """``OUT/<model name>`` cannot be written safely; the message is one line naming the path and why.

    Raised before anything under ``OUT`` is touched: ``OUT`` is not a directory
    or cannot be created or written, or ``OUT/<model name>`` is something derive
    did not write (see :func:`derive_model`).
    """


def derive_manifest(path: Path, name: str) -> dict | None:
    """The MANIFEST of ``path`` if it is a directory (not a symlink) that derive wrote for model ``name``, else None.

    Derive's own means: ``MANIFEST.json`` parses, its ``generator`` is
    :data:`HEADER_TAG` and its ``model`` is ``name``. Its file hashes are not
    checked: a stale generation is exactly what a new derive replaces.
    """
    if path.is_symlink() or not path.is_dir():
        return None
    try:
        manifest = json.loads((path / "MANIFEST.json").read_text())
    except (OSError, ValueError):
        return None
    if isinstance(manifest, dict) and manifest.get("generator") == HEADER_TAG and manifest.get("model") == name:
        return manifest
    return None


def _is_empty_dir(path: Path) -> bool:
    return path.is_dir() and not path.is_symlink() and not any(path.iterdir())


def _prepare_root(out_root: Path, target: Path, name: str) -> None:
    """Create ``out_root`` if needed; raise :class:`OutputError` unless ``target`` is absent, empty or derive's."""
    if out_root.exists() and not out_root.is_dir():
        raise OutputError(f"output directory {out_root} is not a directory")
    try:
        out_root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create output directory {out_root}: {exc.strerror}") from None
    if target.is_symlink():
        why = "is a symbolic link"
    elif not target.exists() or _is_empty_dir(target) or derive_manifest(target, name) is not None:
        return
    elif not target.is_dir():
        why = "is not a directory"
    else:
        why = f"is a directory without derive's MANIFEST.json for model '{name}'"
    raise OutputError(f"{target} {why}; derive replaces only a model it wrote (move it away or choose another --out)")


def _remove_copy(path: Path) -> None:
    """Remove a model directory, ``MANIFEST.json`` last.

    A kill half-way therefore leaves a directory that is still recognisably
    derive's (its MANIFEST is there), which the next derive cleans.
    """
    for child in path.iterdir():
        if child.name == "MANIFEST.json":
            continue
        if child.is_dir() and not child.is_symlink():
            shutil.rmtree(child)
        else:
            child.unlink()
    (path / "MANIFEST.json").unlink(missing_ok=True)
    path.rmdir()


def _is_complete(path: Path, name: str) -> bool:
    """Whether ``path`` is derive's model ``name`` with every file its MANIFEST lists (contents are not hashed)."""
    manifest = derive_manifest(path, name)
    return manifest is not None and all((path / rel).is_file() for rel in manifest.get("files", {}))


def _clean_leftovers(out_root: Path, target: Path, name: str) -> None:
    """Remove what an interrupted derive of ``name`` left in ``out_root``; restore a moved-away model first.

    - ``.<name>.tmp-*`` directories are derive's by name (``mkdtemp``'s
      prefix): partial builds, or the previous model after an exchange.
    - ``.<name>.old-*`` directories are removed when they carry derive's
      MANIFEST for ``name`` or are empty; anything else is left alone.
    - If ``target`` is missing and a complete ``.<name>.old-*`` exists (a kill
      between the two renames of the fallback swap), the newest one is moved
      back to ``target`` rather than deleted: should this derive fail too, the
      previous model is still in place.
    """
    tmps = [p for p in out_root.glob(f".{name}.tmp-*") if p.is_dir() and not p.is_symlink()]
    olds = [p for p in out_root.glob(f".{name}.old-*") if _is_empty_dir(p) or derive_manifest(p, name) is not None]
    if not target.exists() and not target.is_symlink():
        complete = [p for p in olds if _is_complete(p, name)]
        if complete:
            newest = max(complete, key=lambda p: p.stat().st_mtime)
            newest.rename(target)
            olds.remove(newest)
    for p in tmps + olds:
        if (p / "MANIFEST.json").exists():
            _remove_copy(p)
        else:
            shutil.rmtree(p)


_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> bool:
    """Swap the two existing paths ``a`` and ``b`` in one step; False where the system cannot.

    Linux's ``renameat2(RENAME_EXCHANGE)`` leaves no instant at which ``b`` is
    missing. Other systems, old C libraries and file systems without it
    return False and the caller falls back to two renames.
    """
    if sys.platform != "linux":
        return False
    fn = getattr(ctypes.CDLL(None, use_errno=True), "renameat2", None)
    if fn is None:
        return False
    fn.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint)
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _swap_in(new: Path, target: Path) -> Path | None:
    """Move the complete directory ``new`` to ``target``; return where the previous ``target`` now is (None if none).

    ``target`` is at every instant the old or the new model when the system can
    exchange (:func:`_exchange`). Otherwise the old model is renamed to
    ``.<name>.old-<random>`` first; a kill between the two renames leaves it
    there, and the next derive moves it back (:func:`_clean_leftovers`).
    """
    if not target.exists():
        new.rename(target)
        return None
    if _is_empty_dir(target):
        os.replace(new, target)  # POSIX rename replaces an empty directory in one step
        return None
    if _exchange(new, target):
        return new
    old = target.with_name(f".{target.name}.old-{secrets.token_hex(4)}")
    target.rename(old)
    try:
        new.rename(target)
    except BaseException:
        old.rename(target)
        raise
    return old


def derive_model(
    model_file: str | Path, out_root: str | Path, *, parametric_inertia: bool = False, bake_zero_payload: bool = False, log=None,
    name: str | None = None, end_effector: str | None = None, lock: dict | None = None,
) -> Path:
    """Validate ``model_file``, derive it into a temporary directory, then swap it into ``out_root/<name>``.

    Parameters
    ----------
    model_file : str or Path
        The model TOML file, or a URDF file (``.urdf``).
    out_root : str or Path
        Output root, created if missing; the model goes to ``out_root/<name>``.
    parametric_inertia, bake_zero_payload : bool
        Passed to :func:`write_model`.
    name, end_effector, lock
        For a URDF file: :func:`derive.urdf.load_source`.
    log : callable, optional
        Called with one progress line per step.

    Returns
    -------
    Path
        ``out_root/<name>``.

    Raises
    ------
    ModelFileError
        The model file is invalid; raised before anything is written.
    OutputError
        ``out_root`` is not a usable directory, or ``out_root/<name>`` is a
        symlink, a file or a non-empty directory without derive's MANIFEST for
        ``<name>`` (:func:`derive_manifest`). Nothing is touched.

    Notes
    -----
    Only an absent ``out_root/<name>``, an empty directory or a model derive
    wrote for ``<name>`` is replaced. The build happens in
    ``out_root/.<name>.tmp-<random>``, removed on any error, and is swapped in
    complete (:func:`_swap_in`). Leftovers of an interrupted derive of
    ``<name>`` are cleaned first; a previous model moved aside by a kill
    between two renames is put back rather than deleted (:func:`_clean_leftovers`).
    """
    spec, model_text = load_source(model_file, name=name, end_effector=end_effector, lock=lock)
    out_root = Path(out_root)
    target = out_root / spec.name
    _prepare_root(out_root, target, spec.name)
    _clean_leftovers(out_root, target, spec.name)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{spec.name}.tmp-", dir=out_root))
    except OSError as exc:
        raise OutputError(f"cannot write into output directory {out_root}: {exc.strerror}") from None
    try:
        write_model(spec, tmp, parametric_inertia=parametric_inertia, bake_zero_payload=bake_zero_payload, log=log,
                    model_text=model_text)
        os.chmod(tmp, 0o755)
        previous = _swap_in(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if previous is not None:
        _remove_copy(previous)
    return target
