"""One digest of the contract: what a generated directory and the runtime that loads it must agree on.

``derive`` records :func:`contract_digest` in every ``MANIFEST.json``;
:func:`amv_codegen.runtime.model.load_model` refuses a directory whose
digest differs from the current one (it was generated for another contract
and is stale), because the runtime would fill the generated C's buffers with
layouts, codes and constants the C was not written for.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json

from amv_codegen.contract import actuators, constants, layouts, names, signatures
from amv_codegen.spec import integrators
from amv_codegen.spec.model import MAX_JOINTS

__all__ = ["FORMAT_VERSION", "contract_digest"]

#: Version of what the digest covers and of the MANIFEST integrity records (``contract_digest``, ``files``);
#: bump it when their meaning changes without a change of the covered values.
FORMAT_VERSION = 1

#: Model names the naming scheme is evaluated on (one with the ``-`` that C identifiers cannot hold).
_SAMPLE_MODELS = ("x", "a-b")


def _content() -> dict:
    """The covered values as plain JSON data (module attributes read at call time, so a change is seen)."""
    fields = {
        name: [dataclasses.asdict(f) for f in getattr(layouts, name)]
        for name in ("PARAMS_FIELDS", "CTRL_STATE_FIELDS", "SIM_STATE_FIELDS", "TARGET_FIELDS", "OUTPUT_FIELDS",
                     "ROLLOUT_CONFIG_FIELDS")
    }
    n_values = range(MAX_JOINTS + 1)
    return {
        "format_version": FORMAT_VERSION,
        "layouts": fields,
        "log_fields": [{k: v for k, v in dataclasses.asdict(f).items() if k != "python"} for f in layouts.LOG_FIELDS],
        "log_write_order": list(layouts.LOG_WRITE_ORDER),
        # the rotor rollout's log buffers (generated only for models with [[rotor]] tables) and the
        # allocation's yaw headroom baked into the generated C
        "rotor_log_fields": [dataclasses.asdict(f) for f in layouts.ROTOR_LOG_FIELDS],
        "plants": [list(pl) for pl in layouts.PLANTS],
        "base_coordinates": [list(c) for c in layouts.BASE_COORDINATES],
        "plant_state_fields": {k: [dataclasses.asdict(f) for f in v] for k, v in layouts.PLANT_STATE_FIELDS.items()},
        "plant_log_fields": {k: [f.name for f in v] for k, v in layouts.PLANT_LOG_FIELDS.items()},
        "yaw_headroom": actuators.YAW_HEADROOM,
        "stop_reasons": [list(r) for r in layouts.STOP_REASONS],
        "ctrl_status": [list(r) for r in layouts.CTRL_STATUS],
        "kernels": list(layouts.KERNELS),
        "conditions_arrays": list(layouts.CONDITIONS_ARRAYS),
        "symbolic_sizes": {str(n): layouts.symbolic_sizes(n) for n in n_values},
        "saturation_bits": {str(n): [list(b) for b in layouts.saturation_bits(n)] for n in n_values},
        "integrators": [
            {"name": i.name, "code": i.code, "order": i.order, "formula": i.formula, "c_body": i.c_body,
             "lie_c_body": i.lie_c_body}
            for i in integrators.REGISTRY
        ],
        "constants": dict(constants.CONSTANTS),
        "actuators": {
            kind: {"groups": [dataclasses.asdict(g) for g in cls.groups],
                   "command_names": {str(n): cls().command_names(n) for n in n_values},
                   "wrench_matrix": cls().wrench_matrix().tolist()}
            for kind, cls in sorted(actuators.ACTUATORS.items())
        },
        "names": {
            m: {"c_identifier": names.c_identifier(m), "c_prefix": names.c_prefix(m),
                "macro_prefix": names.macro_prefix(m), "symbol": names.symbol(m, "f")}
            for m in _SAMPLE_MODELS
        },
        "signatures": [dataclasses.asdict(s) for s in signatures.SIGNATURES],
        "model_inputs": [list(i) for i in signatures.MODEL_INPUTS],
        "inertial_count": {str(n): signatures.inertial_count(n) for n in n_values},
    }


def contract_digest() -> str:
    """SHA-256 of the contract between the generator and the runtime.

    Covers every :class:`~amv_codegen.contract.layouts.Field` of the packed
    layouts (params, controller state, simulation state, target, output,
    rollout settings), the log fields, stop reasons, kernels, symbolic sizes
    and saturation bits of :mod:`amv_codegen.contract.layouts`; the
    integrator registry of :mod:`amv_codegen.spec.integrators` (name, code,
    order, formula, C body); :data:`amv_codegen.contract.constants.CONSTANTS`;
    the actuators of :mod:`amv_codegen.contract.actuators` (command groups,
    names, wrench matrix);
    the naming scheme of :mod:`amv_codegen.contract.names`; the function
    signatures of :mod:`amv_codegen.contract.signatures`; and
    :data:`FORMAT_VERSION`.

    Returns
    -------
    str
        64 hex digits.  The same on every process and machine for the same
        contract: the values are serialised as canonical JSON (sorted keys,
        no whitespace, ASCII), nothing depends on object identity or
        ``hash()``.
    """
    text = json.dumps(_content(), sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)
    return hashlib.sha256(text.encode("ascii")).hexdigest()
