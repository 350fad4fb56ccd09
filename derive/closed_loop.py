"""The hierarchical controller and the closed-loop rollout as C99, rendered from Jinja2 templates.

Writes into the model's output directory (beside the CasADi kernels it calls):

* ``amv_<model>_controller.h/.c`` -- one control period of the runtime's
  controller (:class:`amv_codegen.laws.HierarchicalController`):
  CLIK (10), x-y (13) / z (14) / yaw (12) / roll-pitch (11) loops, joint PD
  (15), the exact ``kdd`` loop solve and the optional limits; plus thin
  wrappers of the kernels (``amv_<model>_model_*``) and the packed-array
  entry points used by ctypes.
* ``amv_<model>_rollout.h/.c`` -- N control periods inside C: RK4 / Euler /
  semi-implicit Euler with the commands held (zero-order hold), per-period
  log rows into caller buffers, divergence detection.

C99, no dynamic memory, no globals, no I/O; all state in caller-owned
structs; CasADi work arrays on the stack, sized by compile-time constants
taken from the CasADi Function objects (``sz_arg`` ...) and checked against
the kernels' own headers with ``#error``.  The flat-array layouts come from
:mod:`amv_codegen.contract.layouts`, the defaults of ``amv_<model>_params_default``
from the model file's ``[gains]``/``[scenario]`` over the paper's values
(:func:`amv_codegen.spec.config.config_from_spec`).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import jinja2
import numpy as np

from amv_codegen.contract import layouts, names
from amv_codegen.spec.config import config_from_spec
from amv_codegen.contract.actuators import YAW_HEADROOM, actuator_for, rotors_for
from amv_codegen.contract.constants import CONSTANTS
from amv_codegen.contract.params import params_values
from amv_codegen.spec import integrators

from .emit import HEADER_TAG, Emitter
from .firmware_check import FIRMWARE_MATH
from .vehicle import SymbolicVehicle, inertial_defaults

__all__ = ["generate_closed_loop", "generate_firmware", "to_real_c", "TEMPLATE_DIR", "render_context", "FIRMWARE_DIR"]

#: Where the ``*.j2`` templates live.
TEMPLATE_DIR = Path(__file__).resolve().parent / "templates"

_CTYPE = {"real": "double", "flag": "int", "count": "long", "mask": "unsigned long"}


def _cnum(x) -> str:
    """A double as a C literal (shortest round-trip repr; HUGE_VAL for infinities)."""
    x = float(x)
    if math.isinf(x):
        return "HUGE_VAL" if x > 0 else "(-HUGE_VAL)"
    if math.isnan(x):
        raise ValueError("NaN has no C literal")
    s = repr(x)
    return s if ("." in s or "e" in s) else s + ".0"


def _cexp(x) -> str:
    """A power-of-ten threshold as a short C literal (1e-06 -> 1e-6)."""
    return re.sub(r"e([+-])0*(\d)", r"e\1\2", repr(float(x))).replace("e+", "e")


def _environment() -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(TEMPLATE_DIR)),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        autoescape=False,
    )
    env.filters["cnum"] = _cnum
    env.filters["cexp"] = _cexp
    # a registry's C snippet (spec/integrators.py) rendered in the calling template's context
    env.filters["render"] = jinja2.pass_context(lambda ctx, text: env.from_string(text).render(ctx.get_all()).rstrip("\n"))
    return env


def _layout_ctx(layout: layouts.Layout, tag: str, M: str, members: dict | None = None) -> dict:
    """Fields of a layout with their C declarations, offsets and (un)pack statements.

    ``members`` maps a field name to its member path in the C struct (default: the name).
    """
    fields = []
    members = members or {}
    for f in layout.fields:
        n = layout.lengths[f.name]
        mem = members.get(f.name, f.name)
        ctype = _CTYPE[f.kind]
        if f.size == 1:
            decl = f"{ctype} {f.name};"
        elif isinstance(f.size, int):
            decl = f"{ctype} {f.name}[{f.size}];"
        else:
            dim = {"nq": "NQ", "ng": "NG", "nu": "NU", "nj": "NJ_ALLOC", "ni": "NI_ALLOC", "nr": "NR", "nqf": "NQF",
                   "nvf": "NVF"}[f.size]
            decl = f"{ctype} {f.name}[{M}{dim}];"
        off = f"{M}{tag}_{f.name.upper()}"
        if f.size == 1:
            cast = {"real": "", "flag": "", "count": "(long)", "mask": "(unsigned long)"}[f.kind]
            rhs = f"(v[{off}] != 0.0)" if f.kind == "flag" else f"{cast}v[{off}]"
            unpack = [f"d->{mem} = {rhs};"]
            pack = [f"v[{off}] = (double)d->{mem};"]
        elif n == 0:
            unpack, pack = [], []
        else:
            unpack = [f"for (i = 0; i < {n}; ++i) d->{mem}[i] = v[{off} + i];"]
            pack = [f"for (i = 0; i < {n}; ++i) v[{off} + i] = d->{mem}[i];"]
        size_doc = f.size if isinstance(f.size, int) else f"{f.size} = {n}"
        fields.append(
            {
                "name": f.name,
                "n": n,
                "size_doc": size_doc,
                "kind": f.kind,
                "unit": f.unit.replace("<MODEL>", M[4:-1]),
                "doc": f.doc.replace("AMV_<MODEL>_", M),
                "decl": decl,
                "offset_macro": off,
                "offset": layout.offsets[f.name],
                "unpack": unpack,
                "pack": pack,
                "is_array": f.size != 1,
            }
        )
    needs_i = any(f["is_array"] and f["n"] > 0 for f in fields)
    return {"tag": tag, "fields": fields, "size": layout.size, "size_macro": f"{M}{tag}_SIZE", "needs_i": needs_i}


def _kernel_ctx(em: Emitter, name: str, M: str) -> dict:
    entry = next(e for e in em.functions if e["name"] == name)
    f = em.sx_functions[name]
    params = {"payload": "p->payload", "inertial": "p->inertial"}
    inputs, outputs = [], []
    for i, g in enumerate(entry["inputs"]):
        inputs.append(
            {
                "index": i,
                "name": g["name"],
                "size": int(g["shape"][0]),
                "doc": g["doc"],
                "from_params": g["name"] in params,
                "expr": params.get(g["name"], g["name"]),
            }
        )
    for i, o in enumerate(entry["outputs"]):
        shape = tuple(o["shape"])
        outputs.append(
            {
                "index": i,
                "name": o["name"],
                "size": int(math.prod(shape)),
                "shape": "x".join(str(s) for s in shape) if len(shape) == 2 else str(shape[0]),
                "doc": o["doc"],
            }
        )
    up = f"{M}{name.upper()}"
    # The generated C needs less work than the Function's sz_w() (CasADi's SX interpreter keeps
    # its registers in w; the C keeps them in locals): take the generated header's own sizes.
    header = (Path(em.out_dir) / f"{entry['symbol']}.h").read_text()
    sz = {}
    for key, fallback in (("ARG", f.sz_arg()), ("RES", f.sz_res()), ("IW", f.sz_iw()), ("W", f.sz_w())):
        m = re.search(rf"#define {re.escape(entry['symbol'])}_SZ_{key} (\d+)", header)
        sz[key] = int(m.group(1)) if m else int(fallback)
    return {
        "name": name,
        "symbol": entry["symbol"],
        "doc": entry["doc"],
        "M": up,
        "inputs": inputs,
        "outputs": outputs,
        "uses_params": any(i["from_params"] for i in inputs),
        "sz_arg": max(sz["ARG"], len(inputs)),
        "sz_res": max(sz["RES"], len(outputs)),
        "sz_iw": sz["IW"],
        "sz_w": sz["W"],
        "sz_w_interpreter": int(f.sz_w()),
    }


def _geometric_ctx(v) -> dict:
    """``[controller] attitude = "geometric"``: the base's inertia about its CoM in B (row-major, C literals)."""
    ixx, iyy, izz, ixy, ixz, iyz = (float(x) for x in v.spec.base.inertia)
    return {"inertia": [_cnum(x) for x in (ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz)]}


def trig_index(v: SymbolicVehicle) -> list[int]:
    """chi indices of the angles whose sin/cos the kernels take as ``sc``: psi, theta, phi, revolute joints."""
    return [v.chi.index(a) for a in v.sc]


def _defaults(v: SymbolicVehicle) -> list[tuple[str, str]]:
    """``(member, C literal)`` assignments of ``params_default``: the model file's sections over the paper's."""
    spec = v.spec
    cfg = config_from_spec(spec)
    g, o = cfg.gains, cfg.options
    n = v.n

    vals = params_values(
        n, g, dt=cfg.scenario.control_period, limits=cfg.limits, options=o, m_total=spec.total_mass,
        gravity=spec.gravity, payload=[0.0] * 4, inertial=inertial_defaults(spec) if v.inertial is not None else [],
        actuator=actuator_for(spec),
    )
    out = []
    for f in layouts.PARAMS_FIELDS:
        val = vals[f.name]
        if f.size == 1:
            lit = str(int(val)) if f.kind == "flag" else _cnum(val)
            out.append((f.name, lit))
        else:
            for i, x in enumerate(val):
                out.append((f"{f.name}[{i}]", _cnum(x)))
    return out


def _log_writes(v: SymbolicVehicle) -> list[str]:
    """The blocks of the rollout's ``write_row``, in :data:`~amv_codegen.contract.layouts.LOG_WRITE_ORDER`.

    Each is a Jinja2 snippet (rendered in the template's context); the actuator's
    command groups are copied from ``c->commands``.
    """
    by_name = {f.name: f for f in layouts.LOG_FIELDS}
    out = []
    for name in layouts.LOG_WRITE_ORDER:
        if name != layouts.COMMANDS:
            out.append(by_name[name].c_write)
            continue
        for grp in actuator_for(v.spec).groups:
            if grp.size == 1:
                out.append(f"    if (log->{grp.name}) log->{grp.name}[k] = c->commands[{grp.offset}];")
            else:
                cols = "{{ M }}NJ" if grp.size == "nj" else str(grp.size)
                out.append(f"    if (log->{grp.name}) {{\n        for (i = 0; i < {cols}; ++i) "
                           f"log->{grp.name}[{cols} * k + i] = c->commands[{grp.offset} + i];\n    }}")
    return out


def _rotor_ctx(v: SymbolicVehicle, em: Emitter, M: str, p: str) -> dict | None:
    """The rotor tables of the templates (``controller/rotors.*.j2``, the rollout's rotor plant); None without rotors.

    The constants are those of :func:`amv_codegen.contract.actuators.rotors_for` (``A``, ``W``,
    limits), written as shortest round-trip literals; each integrator's C body is rendered a
    second time for the rotor plant's extended state ``[chi; integral of f]``, ``[dchi; f]``.
    Rotors with a force along x_B or y_B (``lateral``) drive the plant through the
    ``forward_dynamics`` kernel (``fd``), whose generalized force takes any body wrench.
    """
    rs = rotors_for(v.spec)
    if rs is None:
        return None
    lit = lambda a: [_cnum(x) for x in a]  # noqa: E731
    lo, hi = rs.thrust_min, rs.thrust_max
    inv_tau = [0.0 if t == 0.0 else 1.0 / t for t in rs.time_constant.tolist()]
    env = _environment()
    bodies = {i.name: env.from_string(i.c_body).render(M=f"{M}ROTOR_", p=f"{p}rotor_").rstrip("\n")
              for i in integrators.REGISTRY}
    lateral = bool(abs(rs.wrench_matrix[:2]).max() > 0.0)
    return {
        "nr": rs.count,
        "square": rs.count == 4,
        "lateral": lateral,
        "fd": _kernel_ctx(em, "forward_dynamics", M) if lateral else None,
        "A": [lit(rs.allocation[:, j]) for j in range(4)],
        "W": [lit(rs.wrench_matrix[:, i]) for i in range(rs.count)],
        "lo": lit(lo),
        "hi": lit(hi),
        "hi_yaw": lit(hi + YAW_HEADROOM * (hi - lo)),
        "headroom_pct": f"{100 * YAW_HEADROOM:g}",
        "inv_tau": lit(inv_tau),
        "hub": lit(np.concatenate([np.asarray(r.position, dtype=float) for r in v.spec.rotors])),
        "axis": lit(np.concatenate([np.asarray(r.axis, dtype=float) / np.linalg.norm(np.asarray(r.axis, dtype=float))
                                    for r in v.spec.rotors])),
        "f_hover": _cnum(rs.hover_thrust) if rs.hover_thrust > 0.0 else None,
        "speeds": rs.thrust_coefficient is not None,
        "cf": lit(rs.thrust_coefficient) if rs.thrust_coefficient is not None else [],
        "log_fields": [f for f in layouts.ROTOR_LOG_FIELDS if f.name != "rotor_speed"],
        "integrator_bodies": bodies,
    }


def _banner(v: SymbolicVehicle, em: Emitter, lines: list[str]) -> str:
    out = [
        f"/* {HEADER_TAG}.",
        f" * Model: {v.spec.name} (from {em.source_name}); regenerate with `make derive`.",
    ]
    out += [f" * {s}" if s else " *" for s in lines]
    out.append(" */")
    return "\n".join(out) + "\n"


def render_context(v: SymbolicVehicle, em: Emitter) -> dict:
    """Everything the templates use (also handy for tests)."""
    model = names.c_identifier(v.spec.name)
    p = em.prefix
    M = p.upper()
    n = v.n
    ni = len(v.inertial) if v.inertial is not None else 0
    missing = [k for k in layouts.KERNELS if k not in em.sx_functions]
    if missing:
        raise RuntimeError(f"generate_closed_loop needs the kernels {missing}; list it after them in GENERATORS")
    kernels = [_kernel_ctx(em, k, M) for k in layouts.KERNELS]
    layout_ctx = {
        "params": _layout_ctx(layouts.params_layout(n, ni), "PARAMS", M),
        "ctrl_state": _layout_ctx(layouts.ctrl_state_layout(n), "CTRL_STATE", M),
        "target": _layout_ctx(layouts.target_layout(), "TARGET", M),
        "command": _layout_ctx(layouts.output_layout(n), "COMMAND", M),
        "sim": _layout_ctx(layouts.sim_state_layout(n), "SIM", M,
                           {f.name: f"ctrl.{f.name}" for f in layouts.CTRL_STATE_FIELDS}),
        "rollout_config": _layout_ctx(layouts.rollout_config_layout(), "ROLLOUT_CONFIG", M),
        "reference": _layout_ctx(layouts.reference_layout(), "REFERENCE", M),
    }
    log_fields = []
    for f in layouts.LOG_FIELDS:
        ncols = f.cols if isinstance(f.cols, int) else layouts.symbolic_sizes(n, ni)[f.cols]
        log_fields.append({"name": f.name, "cols": ncols, "ctype": f.ctype, "unit": f.unit,
                           "doc": f.doc.replace("AMV_<MODEL>_", M)})
    return {
        "model": model,
        "p": p,
        "M": M,
        "nq": v.nq,
        "nj": n,
        "ng": 4 + n,
        "nu": 4 + n,
        "ni": ni,
        "pi": repr(math.pi),
        "kernels": kernels,
        "k": {kc["name"]: kc for kc in kernels},
        "layouts": layout_ctx,
        "log_fields": log_fields,
        "log_writes": _log_writes(v),
        "sat_bits": layouts.saturation_bits(n),
        "stop_reasons": layouts.STOP_REASONS,
        "ctrl_status": layouts.CTRL_STATUS,
        "integrators": integrators.REGISTRY,
        **CONSTANTS,
        "defaults": _defaults(v),
        "max_svd_sweeps": 60,
        "trig_index": trig_index(v),
        "trig_joints": [(k, i - 6) for k, i in enumerate(trig_index(v)) if i >= 6],
        "lu_sizes": sorted({3} | ({6} if 4 + n == 6 else set())),  # the 3x3 fallback, a square J_gamma
        "rotors": _rotor_ctx(v, em, M, p),
        "link_points": _kernel_ctx(em, "link_points", M) if "link_points" in em.sx_functions else None,
        "clik": _kernel_ctx(em, "clik_kinematics", M),
        # the free-flyer base (plants/freeflyer.c.j2): its stage kernels, ff_forward_dynamics for the rotor plant
        "ff_kernels": [_kernel_ctx(em, k, M) for k in ("ff_fd_commands", "ff_forward_dynamics")
                       if k in em.sx_functions and (k == "ff_fd_commands" or rotors_for(v.spec) is not None)],
        "base_coordinates": layouts.BASE_COORDINATES,
        "conditions_arrays": layouts.CONDITIONS_ARRAYS,
        "geometric": _geometric_ctx(v),
        **_plants_ctx(v, M),
    }


def _plants_ctx(v: SymbolicVehicle, M: str) -> dict:
    """The plants this model's rollout flies (``plants/<name>.c.j2`` each, :data:`~amv_codegen.contract.layouts.PLANTS`):
    ``plants`` (names), ``plant_codes``, ``plant_states`` (those with a state of their own: its layout and log)."""
    rs = rotors_for(v.spec)
    plants = ["ideal"] + (["rotors"] if rs is not None else [])
    states = []
    for name in plants:
        if not layouts.PLANT_STATE_FIELDS[name]:
            continue
        lay = _layout_ctx(layouts.plant_state_layout(name, rs.count if rs is not None else 0), f"{name.upper()}_STATE", M)
        states.append({"name": name, "layout": lay, "log_fields": [
            {"name": f.name, "ctype": f.ctype, "unit": f.unit, "doc": f.doc, "cols": rs.count if f.cols == "nr" else f.cols}
            for f in layouts.PLANT_LOG_FIELDS[name]]})
    return {"plants": plants, "plant_codes": layouts.PLANTS, "plant_states": states}


_FILES = (
    ("controller.h.j2", "controller.h", [
        "The hierarchical controller of the paper (section CONTROL, Figure 3) as C99:",
        "one control period of amv_codegen.laws.HierarchicalController (the Python reference).",
        "No dynamic memory, no globals, no I/O; all state in caller-owned structs.",
    ]),
    ("controller.c.j2", "controller.c", [
        "The hierarchical controller (see the header for the API and the algorithm).",
    ]),
    ("rollout.h.j2", "rollout.h", [
        "Closed-loop rollout: the controller of *_controller.h and a fixed-step integrator",
        "(RK4 / Euler / semi-implicit Euler, commands held over the step), N periods inside C.",
    ]),
    ("rollout.c.j2", "rollout.c", [
        "Closed-loop rollout (see the header).",
    ]),
)


def generate_closed_loop(v: SymbolicVehicle, em: Emitter) -> None:
    """Render the controller and rollout C into ``em.out_dir`` (after the kernels they call).

    Parameters
    ----------
    v : SymbolicVehicle
    em : Emitter
        Must already hold the kernels of :data:`amv_codegen.contract.layouts.KERNELS`.
    """
    env = _environment()
    ctx = render_context(v, em)
    for tmpl, suffix, lines in _FILES:
        text = env.get_template(tmpl).render(banner=_banner(v, em, lines), firmware=False, **ctx)
        (Path(em.out_dir) / f"{em.prefix}{suffix}").write_text(text)
    generate_firmware(v, em, env=env, ctx=ctx)


# ---------------------------------------------------------------- firmware

#: Sub-directory of the model's output with the embeddable C (``make firmware``).
FIRMWARE_DIR = "firmware"


_C_SKIP = re.compile(r'/\*.*?\*/|//[^\n]*|"(?:\\.|[^"\\\n])*"|\'(?:\\.|[^\'\\\n])*\'', re.S)
_C_FLOAT = re.compile(r"(?<![\w.])((?:\d+\.\d*|\.\d+)(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)(?![\w.])")
_C_MATH = re.compile(r"\b(" + "|".join(FIRMWARE_MATH) + r")\s*\(")


def _to_real_code(code: str) -> str:
    code = re.sub(r"\bdouble\b", "AMV_REAL", code)
    code = re.sub(r"\bHUGE_VAL\b", "AMV_HUGE", code)
    code = _C_FLOAT.sub(r"AMV_R(\1)", code)
    return _C_MATH.sub(lambda m: f"AMV_{m.group(1).upper()}(", code)


def to_real_c(text: str) -> str:
    """C text with ``double`` -> ``AMV_REAL``, real literals -> ``AMV_R(x)``, math calls -> ``AMV_<F>(``.

    Comments, string and character literals are left alone.
    """
    out, pos = [], 0
    for m in _C_SKIP.finditer(text):
        out.append(_to_real_code(text[pos:m.start()]))
        out.append(m.group(0))
        pos = m.end()
    out.append(_to_real_code(text[pos:]))
    return "".join(out)


_CASADI_REAL = "#ifndef casadi_real\n#define casadi_real double\n#endif\n"
_CASADI_F0 = re.compile(r"(static int casadi_f0\(const casadi_real\*\* arg, casadi_real\*\* res, casadi_int\* iw, "
                        r"casadi_real\* w, int mem\) \{\n)")


def _firmware_kernel(text: str, symbol: str) -> str:
    """A CasADi kernel (.c or .h) made scalar-generic and -Wall -Wextra -Wpedantic clean."""
    if _CASADI_REAL not in text:
        raise RuntimeError(f"{symbol}: unexpected CasADi output (no casadi_real default)")
    text = text.replace(_CASADI_REAL, '#include "amv_real.h"\n\n#ifndef casadi_real\n#define casadi_real AMV_REAL\n#endif\n')
    text = text.replace("regenerate with `make derive`", "regenerate with `make firmware`")
    text = _CASADI_F0.sub(r"\1  (void)iw;\n  (void)w;\n  (void)mem;\n", text)
    text = text.replace(f"void {symbol}_release(int mem) {{\n}}", f"void {symbol}_release(int mem) {{\n  (void)mem;\n}}")
    return to_real_c(text)


def generate_firmware(v: SymbolicVehicle, em: Emitter, *, env=None, ctx=None) -> Path:
    """Write ``<out>/firmware/``: controller + kernels as scalar-generic C99, amv_real.h, README.md.

    The controller is the same template as the host build, rendered with
    ``firmware=True`` (packed entry points behind ``AMV_<MODEL>_PACKED_API``) and
    passed through :func:`to_real_c`; the kernels are the CasADi C of the host
    build, made generic the same way.
    """
    env = env or _environment()
    ctx = ctx or render_context(v, em)
    out = Path(em.out_dir) / FIRMWARE_DIR
    out.mkdir(exist_ok=True)
    for k in ctx["kernels"]:
        for ext in (".c", ".h"):
            src = Path(em.out_dir) / f"{k['symbol']}{ext}"
            (out / src.name).write_text(_firmware_kernel(src.read_text(), k["symbol"]))
    for tmpl, suffix, lines in _FILES[:2]:
        text = env.get_template(tmpl).render(banner=_banner(v, em, lines).replace("`make derive`", "`make firmware`"),
                                             firmware=True, **ctx)
        (out / f"{em.prefix}{suffix}").write_text(to_real_c(text))
    common = {"tag": HEADER_TAG, "model_name": v.spec.name, "source": em.source_name, "math": FIRMWARE_MATH}
    (out / "amv_real.h").write_text(env.get_template("firmware_real.h.j2").render(**common))
    readme = env.get_template("firmware_readme.md.j2")
    (out / "README.md").write_text(readme.render(**common, **ctx))
    return out
