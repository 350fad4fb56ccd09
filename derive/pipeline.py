"""The whole derivation of one model file into ``OUT/<model name>/``."""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import sympy as sp

from amv_codegen.contract.digest import contract_digest
from amv_codegen.spec.model import ModelSpec, load_model_spec

from . import closed_loop, dynamics, kinematics
from .emit import CASADI_INT, HEADER_TAG, Emitter
from .vehicle import build_vehicle, inertial_defaults

__all__ = ["GENERATORS", "derive_model", "write_model"]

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
    closed_loop.generate_closed_loop,
)


def write_model(spec: ModelSpec, out_dir: Path, *, parametric_inertia: bool = False, bake_zero_payload: bool = False, log=None) -> dict:
    """Derive ``spec`` and write every file into the existing, empty ``out_dir``.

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
    shutil.copyfile(spec.source, out_dir / "model.toml")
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


def derive_model(
    model_file: str | Path, out_root: str | Path, *, parametric_inertia: bool = False, bake_zero_payload: bool = False, log=None
) -> Path:
    """Validate ``model_file``, derive it into a temporary directory, then move it to ``out_root/<name>``.

    Nothing is written if the model file is invalid (ModelFileError is raised first).
    """
    spec = load_model_spec(model_file)
    out_root = Path(out_root)
    out_root.mkdir(parents=True, exist_ok=True)
    target = out_root / spec.name
    tmp = Path(tempfile.mkdtemp(prefix=f".{spec.name}.tmp-", dir=out_root))
    try:
        write_model(spec, tmp, parametric_inertia=parametric_inertia, bake_zero_payload=bake_zero_payload, log=log)
        os.chmod(tmp, 0o755)
        old = None
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{spec.name}.old-", dir=out_root))
            os.rmdir(old)
            target.rename(old)
        tmp.rename(target)
        if old is not None:
            shutil.rmtree(old)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target
