"""Symbols of a vehicle: generalized coordinates, inputs and (baked or symbolic) parameters."""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from amv_codegen.spec.model import ModelSpec

from .program import Program, num

__all__ = ["Body", "SymbolicVehicle", "build_vehicle", "cached", "INERTIAL_PER_LINK", "INERTIAL_BASE"]

INERTIAL_BASE = 7  # mass, ixx iyy izz ixy ixz iyz
INERTIAL_PER_LINK = 10  # mass, com (3), ixx iyy izz ixy ixz iyz


@dataclass
class Body:
    """Inertial parameters of one body, as SymPy numbers or symbols."""

    mass: sp.Expr
    com: list  # (3,) in the body frame
    inertia: list  # 3x3 about the CoM, body frame


@dataclass
class SymbolicVehicle:
    """Everything the derivation functions share.

    Attributes
    ----------
    chi, dchi, u : list of sympy.Symbol
        Generalized coordinates, velocities, forces, each (nq,).
    payload : list of sympy.Symbol
        ``[m, cx, cy, cz]``: point mass (kg) at ``c`` (m, end-effector frame).
    inertial : list of sympy.Symbol or None
        With ``parametric_inertia``: base ``[m, I6]`` then per link ``[m, com3, I6]``.
    """

    spec: ModelSpec
    prog: Program
    chi: list
    dchi: list
    u: list
    payload: list
    inertial: list | None
    base: Body
    links: list
    sc: dict  # angle symbol -> (sin placeholder, cos placeholder)
    payload_terms: list = None  # what the dynamics use: the payload symbols, or zeros when baked

    def __post_init__(self):
        if self.payload_terms is None:
            self.payload_terms = list(self.payload)

    @property
    def nq(self) -> int:
        return len(self.chi)

    @property
    def n(self) -> int:
        return len(self.chi) - 6

    @property
    def angles(self) -> list:
        return self.chi[3:6]

    @property
    def q(self) -> list:
        return self.chi[6:]


def cached(v: "SymbolicVehicle", key: str, build):
    """``build()`` once per vehicle: derivation functions share their symbolic results through it."""
    cache = v.__dict__.setdefault("_cache", {})
    if key not in cache:
        cache[key] = build()
    return cache[key]


def _inertia3(six) -> list:
    ixx, iyy, izz, ixy, ixz, iyz = six
    return [[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]


def build_vehicle(spec: ModelSpec, *, parametric_inertia: bool = False, bake_zero_payload: bool = False) -> SymbolicVehicle:
    """Create the program inputs for ``spec``.

    Parameters
    ----------
    spec : ModelSpec
    parametric_inertia : bool
        Make every inertial parameter (base and links) an input instead of a baked number.
    bake_zero_payload : bool
        Build the dynamics without a payload (the ``payload`` input stays in the
        signatures but is ignored): the fully baked variant, for benchmarks and
        minimal firmware.
    """
    prog = Program()
    n = spec.n_joints
    names = ["x", "y", "z", "psi", "theta", "phi"] + [f"q{i + 1}" for i in range(n)]
    chi = [prog.input(nm) for nm in names]
    dchi = [prog.input(f"d{nm}") for nm in names]
    u = [prog.input(f"u_{nm}") for nm in names]
    payload = [prog.input(nm) for nm in ("m_pl", "cx_pl", "cy_pl", "cz_pl")]

    inertial = None
    if parametric_inertia:
        inertial = [prog.input(nm) for nm in ("m_base", "Ixx_base", "Iyy_base", "Izz_base", "Ixy_base", "Ixz_base", "Iyz_base")]
        # the base CoM is geometry, not an identified parameter: it stays baked
        base = Body(inertial[0], [num(c) for c in spec.base.com], _inertia3(inertial[1:7]))
        links = []
        for i, link in enumerate(spec.links):
            tag = f"L{i + 1}"
            syms = [
                prog.input(nm)
                for nm in (
                    f"m_{tag}", f"cx_{tag}", f"cy_{tag}", f"cz_{tag}",
                    f"Ixx_{tag}", f"Iyy_{tag}", f"Izz_{tag}", f"Ixy_{tag}", f"Ixz_{tag}", f"Iyz_{tag}",
                )
            ]
            inertial += syms
            links.append(Body(syms[0], syms[1:4], _inertia3(syms[4:10])))
    else:
        base = Body(num(spec.base.mass), [num(c) for c in spec.base.com], _inertia3([num(v) for v in spec.base.inertia]))
        links = [Body(num(l.mass), [num(v) for v in l.com], _inertia3([num(v) for v in l.inertia])) for l in spec.links]

    sc = {}
    for a in chi[3:6]:
        sc[a] = prog.trig(a)
    for j, qi in zip(spec.joints, chi[6:]):
        if j.type == "revolute":
            sc[qi] = prog.trig(qi)
    terms = [sp.Integer(0)] * 4 if bake_zero_payload else list(payload)
    return SymbolicVehicle(spec, prog, chi, dchi, u, payload, inertial, base, links, sc, terms)


def inertial_defaults(spec: ModelSpec) -> list[float]:
    """The model file's inertial parameters in the order of ``SymbolicVehicle.inertial``."""
    out = [spec.base.mass, *spec.base.inertia]
    for l in spec.links:
        out += [l.mass, *l.com, *l.inertia]
    return out
