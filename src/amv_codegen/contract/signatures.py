"""Signatures of the CasADi functions of a generated model: names and shapes of every input and output.

``derive/emit.py`` refuses to write a function whose inputs or outputs differ
from :data:`SIGNATURES`, and :func:`amv_codegen.runtime.model.load_model`
refuses a ``MANIFEST.json`` whose recorded shapes differ from
:func:`expected_signatures` of the model file: the runtime sizes its call
buffers from those shapes, so a wrong one would make the C write past them.

A size is an int or a symbolic size of :func:`signature_sizes`: those of
:func:`amv_codegen.contract.layouts.symbolic_sizes` (``nq``, ``nj``,
``ng``, ``nu``, ``ni``) plus ``nsc`` (``sc``: sine and cosine of psi,
theta, phi and each revolute joint) and ``nc_rest`` (``1 + n``, the
commands held in the kdd loop) and ``n3j`` (``3 n``), and the free flyer's ``nqf`` (``7 + n``: position,
quaternion, joints) and ``nvf`` (``6 + n``: body twist, joint rates).  An output shape is a size (a column) or
``(rows, cols)``.  MANIFEST writes a column ``[rows]`` and a matrix
``[rows, cols]``, a matrix with one column as a column (CasADi's dense
``n x 1``).
"""

from __future__ import annotations

from dataclasses import dataclass

from amv_codegen.contract.actuators import IdealWrench
from amv_codegen.contract.layouts import symbolic_sizes

__all__ = ["MODEL_INPUTS", "Signature", "SIGNATURES", "inertial_count", "signature_sizes", "expected_signatures"]

#: Inputs every dynamics function takes after its own: the payload, then (``--parametric-inertia`` only) the
#: inertial parameters.
MODEL_INPUTS = (("payload", 4), ("inertial", "ni"))


@dataclass(frozen=True)
class Signature:
    """The inputs and outputs of one generated function ``amv_<model>_<name>``.

    Attributes
    ----------
    name : str
        Function name (MANIFEST ``functions[i].name``).
    inputs : tuple of (str, int or str)
        Its own inputs, in order: name and length.
    outputs : tuple of (str, int or str or tuple)
        Name and shape: a length (a column) or ``(rows, cols)``.
    model_inputs : bool
        Whether :data:`MODEL_INPUTS` follow ``inputs``.
    needs_joints : bool
        Generated only for a model with arm joints (a quantity of the links).
    """

    name: str
    inputs: tuple
    outputs: tuple
    model_inputs: bool
    needs_joints: bool = False


_CHI = ("chi", "nq")
_DCHI = ("dchi", "nq")
_SC = ("sc", "nsc")
_NQ2 = ("nq", "nq")
_QF = ("q", "nqf")
_VF = ("v", "nvf")
_NV2 = ("nvf", "nvf")

#: Every function derive generates, in MANIFEST order.
SIGNATURES = (
    Signature("ee_pose", (_CHI,), (("p_e", 3), ("R_e", (3, 3))), False),
    Signature("jacobians", (_CHI,), (("J_gamma", (6, "ng")), ("J_sigma", (6, 2)), ("J_b", (6, 6)), ("J_eb", (6, "nj"))),
              False),
    Signature("clik_kinematics", (_CHI, _SC), (("p_e", 3), ("R_e", (3, 3)), ("J_gamma", (6, "ng")), ("J_sigma", (6, 2))),
              False),
    Signature("input_matrix", (_CHI,), (("G", ("nq", "nu")),), False),
    # one input per command group of the (ideal) actuator: thrust, body_moment, joint_torque
    Signature("generalized_force", (_CHI, *((g.name, g.size) for g in IdealWrench.groups)), (("u", "nq"),),
              False),
    Signature("mass_matrix", (_CHI,), (("A", _NQ2),), True),
    Signature("gravity", (_CHI,), (("g", "nq"),), True),
    Signature("energy", (_CHI, _DCHI), (("T", 1), ("V", 1)), True),
    Signature("mass_matrix_rate", (_CHI, _DCHI), (("A_dot", _NQ2),), True),
    Signature("coriolis_matrix", (_CHI, _DCHI), (("B", _NQ2),), True),
    Signature("bias", (_CHI, _DCHI), (("h", "nq"),), True),
    Signature("forward_dynamics", (_CHI, _DCHI, ("u", "nq")), (("ddchi", "nq"),), True),
    Signature("inverse_dynamics", (_CHI, _DCHI, ("ddchi", "nq")), (("u", "nq"),), True),
    Signature("fd_derivatives", (_CHI, _DCHI, ("u", "nq")),
              (("d_ddchi_d_chi", _NQ2), ("d_ddchi_d_dchi", _NQ2), ("d_ddchi_d_u", _NQ2)), True),
    Signature("fd_commands", (_CHI, _SC, _DCHI, ("c", "nu")), (("ddchi", "nq"),), True),
    Signature("command_response", (_CHI, _SC, _DCHI, ("c_rest", "nc_rest")), (("R", ("nq", 3)), ("d", "nq")), True),
    Signature("fd_external", (_CHI, _SC, _DCHI, ("c", "nu"), ("w_ext", 6)), (("ddchi", "nq"),), True),
    Signature("link_points", (_CHI, _SC), (("c", (3, "nj")), ("Jc", ("n3j", "nj"))), True, needs_joints=True),
    # the free flyer (Pinocchio's JointModelFreeFlyer root): q = [p; quaternion xyzw; q_arm], v = [v^B; omega^B; dq]
    Signature("ff_ee_pose", (_QF,), (("p_e", 3), ("R_e", (3, 3))), False),
    Signature("ff_jacobians", (_QF,), (("J", (6, "nvf")),), False),
    Signature("ff_mass_matrix", (_QF,), (("M", _NV2),), True),
    Signature("ff_gravity", (_QF,), (("g", "nvf"),), True),
    Signature("ff_bias", (_QF, _VF), (("h", "nvf"),), True),
    Signature("ff_energy", (_QF, _VF), (("T", 1), ("V", 1)), True),
    Signature("ff_forward_dynamics", (_QF, _VF, ("u", "nvf")), (("dv", "nvf"),), True),
    Signature("ff_fd_commands", (_QF, _VF, ("c", "nu")), (("dv", "nvf"),), True),
    Signature("ff_fd_external", (_QF, _VF, ("c", "nu"), ("w_ext", 6)), (("dv", "nvf"),), True),
)


def inertial_count(n_joints: int) -> int:
    """Length of the ``inertial`` input of a ``--parametric-inertia`` model: base ``[m, I (6)]``, per link ``[m, com (3), I (6)]``."""
    return 7 + 10 * int(n_joints)


def signature_sizes(n_joints: int, n_revolute: int, parametric_inertia: bool) -> dict:
    """Values of the symbolic sizes of :data:`SIGNATURES` for an arm of ``n_joints`` joints, ``n_revolute`` of them revolute."""
    n = int(n_joints)
    sizes = symbolic_sizes(n, inertial_count(n) if parametric_inertia else 0)
    sizes.update(nsc=2 * (3 + int(n_revolute)), nc_rest=1 + n, n3j=3 * n, nqf=7 + n, nvf=6 + n)
    return sizes


def _dims(shape, sizes: dict) -> list[int]:
    """MANIFEST form of a shape: ``[rows]`` for a column (also a one-column matrix), else ``[rows, cols]``."""
    rows, cols = shape if isinstance(shape, tuple) else (shape, 1)
    rows, cols = (d if isinstance(d, int) else sizes[d] for d in (rows, cols))
    return [rows] if cols == 1 else [rows, cols]


def expected_signatures(n_joints: int, n_revolute: int, parametric_inertia: bool) -> dict:
    """``{name: {"inputs": [[name, shape], ...], "outputs": [[name, shape], ...]}}`` as MANIFEST records them.

    Parameters
    ----------
    n_joints : int
        Arm joints.
    n_revolute : int
        How many of them are revolute (their angle enters ``sc``).
    parametric_inertia : bool
        Derived with ``--parametric-inertia`` (the dynamics take ``inertial``).

    Returns
    -------
    dict
        Concrete shapes of every function of :data:`SIGNATURES`, in its order.
    """
    sizes = signature_sizes(n_joints, n_revolute, parametric_inertia)
    extra = MODEL_INPUTS if parametric_inertia else MODEL_INPUTS[:1]
    out = {}
    for s in SIGNATURES:
        if s.needs_joints and not n_joints:
            continue
        inputs = (*s.inputs, *extra) if s.model_inputs else s.inputs
        out[s.name] = {
            "inputs": [[nm, _dims(size, sizes)] for nm, size in inputs],
            "outputs": [[nm, _dims(shape, sizes)] for nm, shape in s.outputs],
        }
    return out
