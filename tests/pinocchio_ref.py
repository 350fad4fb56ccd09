"""Independent reference dynamics of an AMV model, built with Pinocchio.

The multibody chain is the one of ``docs/conventions.md``: prismatic
joints along world x, y, z, then revolute joints about z, the new y and the
new x, then the arm.  Its configuration and velocity vectors are therefore
exactly ``chi = [x, y, z, psi, theta, phi, q_1..q_n]`` and ``dchi`` (all
joints have ``nq = nv = 1``), so Pinocchio's quantities compare directly with
the generated model of ``derive/`` and the runtime ``amv_codegen.load_model``.

Nothing here uses the lead's derivation: the only input is a
:class:`amv_codegen.spec.model.ModelSpec`.

Notes on Pinocchio (4.1) used below
-----------------------------------
* ``pin.crba`` fills only the upper triangle of ``data.M``; it is symmetrized.
* ``pin.rnea(q, v, 0)`` is ``B(chi, dchi) dchi + g(chi)``.
* ``pin.computeCoriolisMatrix`` returns a factorization with
  ``dA/dt - 2 C`` skew-symmetric.  A skew-consistent factorization is not
  unique in general, but for chains of 1-DoF joints (every model here) it
  coincides with the Christoffel form of eq. (8); ``tests/test_pinocchio_ref.py``
  checks this against :func:`christoffel_coriolis_matrix`, which builds the
  Christoffel form from the exact derivatives of ``A``
  (``pin.computeRNEADerivatives``).  With multi-DoF joints (free-flyer,
  spherical) it would not hold.
* A frame Jacobian in ``LOCAL_WORLD_ALIGNED`` maps ``dchi`` to
  ``[dp_e; omega_e]`` (origin velocity and angular velocity, both in world
  coordinates): the ``v_e`` of the paper.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pinocchio as pin

REPO_ROOT = Path(__file__).resolve().parents[1]
try:  # the package may not be installed (no editable install yet)
    import amv_codegen.spec.model
except ImportError:  # pragma: no cover - depends on the environment
    sys.path.insert(0, str(REPO_ROOT / "src"))

from amv_codegen.spec.model import ModelSpec, inertia_matrix, rpy_to_matrix

__all__ = [
    "REPO_ROOT",
    "BENCHMARK_TOML",
    "TEST_MODEL_NAMES",
    "MODEL_TOMLS",
    "BASE_JOINT_NAMES",
    "EE_FRAME_NAME",
    "build_pinocchio_model",
    "base_joint_id",
    "last_joint_id",
    "pin_mass_matrix",
    "pin_bias",
    "pin_gravity",
    "pin_aba",
    "pin_rnea",
    "pin_ee_pose",
    "pin_ee_jacobian",
    "pin_coriolis_matrix",
    "pin_mass_matrix_derivatives",
    "christoffel_coriolis_matrix",
    "pin_kinetic_energy",
    "pin_potential_energy",
    "pin_generalized_force",
    "pin_aba_derivatives",
    "THETA_MAX",
    "PRISMATIC_MAX",
    "random_state",
    "assert_close",
]

#: The benchmark model file.
BENCHMARK_TOML = REPO_ROOT / "src" / "amv_codegen" / "models" / "pelican_2dof.toml"
#: The extra test models, ``tests/models/<name>.toml``.
TEST_MODEL_NAMES = ("arm3_prismatic", "offset_com", "arm7", "arm0")
#: Every model file the cross-checks run on, by model name (benchmark first).
MODEL_TOMLS = {"pelican_2dof": BENCHMARK_TOML} | {
    name: REPO_ROOT / "tests" / "models" / f"{name}.toml" for name in TEST_MODEL_NAMES
}

#: Names of the six joints of the floating base, in the order of ``chi``.
BASE_JOINT_NAMES = ("base_x", "base_y", "base_z", "base_yaw", "base_pitch", "base_roll")
#: Name of the end-effector frame added by :func:`build_pinocchio_model`.
EE_FRAME_NAME = "end_effector"

_AXES = {
    (1.0, 0.0, 0.0): "X",
    (0.0, 1.0, 0.0): "Y",
    (0.0, 0.0, 1.0): "Z",
}


def _se3(xyz, rpy) -> pin.SE3:
    """URDF origin ``Trans(xyz) * Rot(rpy)`` as a Pinocchio placement."""
    return pin.SE3(rpy_to_matrix(rpy), np.asarray(xyz, dtype=float))


def _arm_joint_model(jtype: str, axis) -> pin.JointModel:
    """Pinocchio joint model for a revolute / prismatic joint about ``axis``.

    Aligned joint models (``RX``, ``PY``, ...) are used when ``axis`` is
    exactly a positive unit axis; otherwise the unaligned models with the
    normalized axis.
    """
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    key = tuple(float(v) for v in a)
    letter = _AXES.get(key)
    if jtype == "revolute":
        if letter is not None:
            return getattr(pin, f"JointModelR{letter}")()
        return pin.JointModelRevoluteUnaligned(a)
    if jtype == "prismatic":
        if letter is not None:
            return getattr(pin, f"JointModelP{letter}")()
        return pin.JointModelPrismaticUnaligned(a)
    raise ValueError(f"unknown joint type {jtype!r}")


def build_pinocchio_model(spec: ModelSpec, payload=None, *, freeflyer: bool = False) -> tuple[pin.Model, int]:
    """Build the equivalent Pinocchio multibody chain of an AMV model.

    Parameters
    ----------
    spec : amv_codegen.spec.model.ModelSpec
        Validated model (``load_model_spec``).
    payload : array_like, shape (4,), optional
        ``[m, cx, cy, cz]``: a point mass ``m`` (kg) at ``c`` (m) in the
        end-effector frame, rigidly attached to the last body (the base when
        there is no arm).  ``None`` or ``m == 0`` adds nothing.
    freeflyer : bool
        Root the chain on one ``JointModelFreeFlyer`` (configuration
        ``[p; quaternion xyzw; q]``, velocity ``[v^B; omega^B; dq]``) instead of
        the six joints of ``chi``.

    Returns
    -------
    model : pinocchio.Model
        ``model.nq == model.nv == spec.nq``; configuration = ``chi``,
        velocity = ``dchi``; gravity ``[0, 0, -spec.gravity]``.
    ee_frame_id : int
        Index of the end-effector frame (``OP_FRAME``) in ``model.frames``.
    """
    model = pin.Model()
    model.name = spec.name
    parent = 0  # universe
    base_models = (
        pin.JointModelPX(),
        pin.JointModelPY(),
        pin.JointModelPZ(),
        pin.JointModelRZ(),
        pin.JointModelRY(),
        pin.JointModelRX(),
    )
    if freeflyer:
        parent = model.addJoint(parent, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "base_freeflyer")
    else:
        for name, jm in zip(BASE_JOINT_NAMES, base_models):
            parent = model.addJoint(parent, jm, pin.SE3.Identity(), name)
    base_inertia = pin.Inertia(float(spec.base.mass), np.asarray(spec.base.com, dtype=float), inertia_matrix(spec.base.inertia))
    model.appendBodyToJoint(parent, base_inertia, pin.SE3.Identity())

    for joint, link in zip(spec.joints, spec.links):
        jm = _arm_joint_model(joint.type, joint.axis)
        parent = model.addJoint(parent, jm, _se3(joint.origin_xyz, joint.origin_rpy), joint.name)
        inertia = pin.Inertia(float(link.mass), np.asarray(link.com, dtype=float), inertia_matrix(link.inertia))
        model.appendBodyToJoint(parent, inertia, pin.SE3.Identity())

    ee_placement = _se3(spec.end_effector.origin_xyz, spec.end_effector.origin_rpy)
    fid = model.addFrame(pin.Frame(EE_FRAME_NAME, parent, ee_placement, pin.FrameType.OP_FRAME))

    if payload is not None:
        p = np.asarray(payload, dtype=float).reshape(-1)
        if p.shape != (4,):
            raise ValueError(f"payload must have shape (4,) = [m, cx, cy, cz], got {p.shape}")
        if p[0] < 0.0:
            raise ValueError(f"payload mass must be >= 0, got {p[0]}")
        if p[0] > 0.0:
            point = pin.Inertia(float(p[0]), p[1:].copy(), np.zeros((3, 3)))
            model.appendBodyToJoint(parent, point, ee_placement)

    model.gravity.linear = np.array([0.0, 0.0, -float(spec.gravity)])
    assert (model.nq, model.nv) == ((spec.nq + 1, spec.nq) if freeflyer else (spec.nq, spec.nq))
    return model, fid


def base_joint_id(model: pin.Model) -> int:
    """Index of the joint carrying the base body (the roll joint, frame B)."""
    return model.getJointId(BASE_JOINT_NAMES[-1])


def last_joint_id(model: pin.Model) -> int:
    """Index of the last joint of the chain (carries the end effector)."""
    return model.njoints - 1


def _vec(x, n, name) -> np.ndarray:
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {np.shape(x)}")
    return a


def pin_mass_matrix(model: pin.Model, chi) -> np.ndarray:
    """Generalized inertia matrix ``A(chi)`` (CRBA, symmetrized), shape (nq, nq)."""
    data = model.createData()
    M = pin.crba(model, data, _vec(chi, model.nq, "chi"))
    M = np.triu(M) + np.triu(M, 1).T
    return M


def pin_rnea(model: pin.Model, chi, dchi, ddchi) -> np.ndarray:
    """Inverse dynamics ``A ddchi + B dchi + g``, shape (nq,)."""
    data = model.createData()
    n = model.nq
    return pin.rnea(model, data, _vec(chi, n, "chi"), _vec(dchi, n, "dchi"), _vec(ddchi, n, "ddchi")).copy()


def pin_bias(model: pin.Model, chi, dchi) -> np.ndarray:
    """``B(chi, dchi) dchi + g(chi)`` = RNEA with zero acceleration, shape (nq,)."""
    return pin_rnea(model, chi, dchi, np.zeros(model.nv))


def pin_gravity(model: pin.Model, chi) -> np.ndarray:
    """Gravity vector ``g(chi)`` (``computeGeneralizedGravity``), shape (nq,)."""
    data = model.createData()
    return pin.computeGeneralizedGravity(model, data, _vec(chi, model.nq, "chi")).copy()


def pin_aba(model: pin.Model, chi, dchi, u) -> np.ndarray:
    """Forward dynamics ``ddchi = A^-1 (u - B dchi - g)`` (ABA), shape (nq,)."""
    data = model.createData()
    n = model.nq
    return pin.aba(model, data, _vec(chi, n, "chi"), _vec(dchi, n, "dchi"), _vec(u, n, "u")).copy()


def pin_aba_derivatives(model: pin.Model, chi, dchi, u) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Partial derivatives of the forward dynamics.

    Returns
    -------
    d_chi, d_dchi, d_u : numpy.ndarray, each (nq, nq)
        ``d ddchi / d chi``, ``d ddchi / d dchi`` and ``d ddchi / d u = A^-1``.
    """
    data = model.createData()
    n = model.nq
    pin.computeABADerivatives(model, data, _vec(chi, n, "chi"), _vec(dchi, n, "dchi"), _vec(u, n, "u"))
    minv = np.triu(data.Minv) + np.triu(data.Minv, 1).T
    return data.ddq_dq.copy(), data.ddq_dv.copy(), minv


def pin_ee_pose(model: pin.Model, fid: int, chi) -> tuple[np.ndarray, np.ndarray]:
    """End-effector pose in the world frame.

    Returns
    -------
    p_e : numpy.ndarray, shape (3,)
    R_e : numpy.ndarray, shape (3, 3)
    """
    data = model.createData()
    pin.framesForwardKinematics(model, data, _vec(chi, model.nq, "chi"))
    oMf = data.oMf[fid]
    return oMf.translation.copy(), oMf.rotation.copy()


def pin_ee_jacobian(model: pin.Model, fid: int, chi) -> np.ndarray:
    """Jacobian of ``v_e = [dp_e; omega_e]`` (world) w.r.t. ``dchi``, shape (6, nq).

    ``pin.getFrameJacobian(..., LOCAL_WORLD_ALIGNED)`` after
    ``computeJointJacobians``.
    """
    data = model.createData()
    q = _vec(chi, model.nq, "chi")
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    return pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).copy()


def pin_coriolis_matrix(model: pin.Model, chi, dchi) -> np.ndarray:
    """Pinocchio's Coriolis matrix ``C(chi, dchi)`` (``computeCoriolisMatrix``), shape (nq, nq).

    ``C @ dchi`` equals ``B @ dchi`` of eq. (8) and ``dA/dt - 2 C`` is
    skew-symmetric.  That ``C`` is also the Christoffel form is verified
    numerically in the tests for the models here (chains of 1-DoF joints);
    :func:`christoffel_coriolis_matrix` is the reference for ``B`` itself.
    """
    data = model.createData()
    n = model.nq
    return pin.computeCoriolisMatrix(model, data, _vec(chi, n, "chi"), _vec(dchi, n, "dchi")).copy()


def pin_mass_matrix_derivatives(model: pin.Model, chi) -> np.ndarray:
    """Exact partial derivatives of ``A``: ``D[i, j, k] = dA_ij / dchi_k``, shape (nq, nq, nq).

    From ``computeRNEADerivatives`` at zero velocity: with ``ddchi = e_j``,
    ``d tau / d chi = dA[:, j]/dchi + dg/dchi``.
    """
    n = model.nq
    q = _vec(chi, n, "chi")
    zero = np.zeros(n)
    data = model.createData()
    dg = pin.computeRNEADerivatives(model, data, q, zero, zero)[0].copy()
    D = np.empty((n, n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = 1.0
        dtau_dq = pin.computeRNEADerivatives(model, data, q, zero, e)[0]
        D[:, j, :] = dtau_dq - dg
    return D


def christoffel_coriolis_matrix(model: pin.Model, chi, dchi) -> np.ndarray:
    """The Christoffel-form ``B(chi, dchi)`` of eq. (8), shape (nq, nq).

    ``B_ij = sum_k 1/2 (dA_ij/dchi_k + dA_ik/dchi_j - dA_jk/dchi_i) dchi_k``,
    with the derivatives of :func:`pin_mass_matrix_derivatives`.
    """
    D = pin_mass_matrix_derivatives(model, chi)
    v = _vec(dchi, model.nv, "dchi")
    return 0.5 * (
        np.einsum("ijk,k->ij", D, v) + np.einsum("ikj,k->ij", D, v) - np.einsum("jki,k->ij", D, v)
    )


def pin_kinetic_energy(model: pin.Model, chi, dchi) -> float:
    """Kinetic energy (J)."""
    data = model.createData()
    n = model.nq
    return float(pin.computeKineticEnergy(model, data, _vec(chi, n, "chi"), _vec(dchi, n, "dchi")))


def pin_potential_energy(model: pin.Model, chi) -> float:
    """Potential energy ``sum_i m_i g z_ci`` (J), zero at ``z = 0``."""
    data = model.createData()
    return float(pin.computePotentialEnergy(model, data, _vec(chi, model.nq, "chi")))


def pin_generalized_force(model: pin.Model, chi, thrust, body_moment, joint_torque) -> np.ndarray:
    """Eq. (9) from the body Jacobian of frame B: ``u = J_B^T [f_b; nu_b] + [0; tau]``.

    ``J_B`` is the ``LOCAL`` Jacobian of the base joint (body-frame twist of B),
    so this is independent of the closed form ``[R_b f_b; T^T R_b nu_b; tau]``.

    Parameters
    ----------
    thrust : float
        N, along +z_B.
    body_moment : array_like, shape (3,)
        ``nu_b``, N m in B.
    joint_torque : array_like, shape (n,)
    """
    n = model.nq
    q = _vec(chi, n, "chi")
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    JB = pin.getJointJacobian(model, data, base_joint_id(model), pin.ReferenceFrame.LOCAL)
    wrench = np.concatenate([[0.0, 0.0, float(thrust)], _vec(body_moment, 3, "body_moment")])
    u = JB.T @ wrench
    u[6:] += _vec(joint_torque, n - 6, "joint_torque")
    return u


# --------------------------------------------------------------------------- test helpers

#: Bound on |theta| for random states (keeps away from the ZYX singularity theta = +-pi/2).
THETA_MAX = 1.2
#: Bound on prismatic joint positions in random states, m.
PRISMATIC_MAX = 0.2


def random_state(rng: np.random.Generator, spec: ModelSpec) -> tuple[np.ndarray, np.ndarray]:
    """A random ``(chi, dchi)`` away from the Euler-angle singularity.

    Base position uniform in +-2 m, yaw and roll in +-pi, ``|theta| < THETA_MAX``,
    revolute joints in +-pi, prismatic joints in +-``PRISMATIC_MAX``;
    ``dchi ~ N(0, 1)``.

    Parameters
    ----------
    rng : numpy.random.Generator
        Seeded generator (``np.random.default_rng(seed)``).
    spec : ModelSpec

    Returns
    -------
    chi, dchi : numpy.ndarray, each (nq,)
    """
    n = spec.n_joints
    base = np.concatenate(
        [
            rng.uniform(-2.0, 2.0, 3),
            [rng.uniform(-np.pi, np.pi), rng.uniform(-THETA_MAX, THETA_MAX), rng.uniform(-np.pi, np.pi)],
        ]
    )
    q = np.empty(n)
    for i, j in enumerate(spec.joints):
        q[i] = rng.uniform(-PRISMATIC_MAX, PRISMATIC_MAX) if j.type == "prismatic" else rng.uniform(-np.pi, np.pi)
    chi = np.concatenate([base, q])
    dchi = rng.normal(size=6 + n)
    return chi, dchi


def assert_close(actual, desired, rtol: float, what: str = "") -> None:
    """Norm-relative comparison: ``||a - b|| <= rtol * max(1, ||b||)`` (Frobenius / 2-norm).

    Raises
    ------
    AssertionError
        With both norms and the error in the message.
    """
    a = np.asarray(actual, dtype=float)
    b = np.asarray(desired, dtype=float)
    if a.shape != b.shape:
        raise AssertionError(f"{what}: shape {a.shape} != expected {b.shape}")
    err = float(np.linalg.norm(a - b))
    scale = max(1.0, float(np.linalg.norm(b)))
    if not err <= rtol * scale:
        raise AssertionError(
            f"{what}: ||a - b|| = {err:.3e} > {rtol:.1e} * max(1, ||b|| = {scale:.3e})\nactual=\n{a}\ndesired=\n{b}"
        )


# --------------------------------------------------------------------------- URDF models (Pinocchio's own parser)


def example_robot_data_dir() -> Path:
    """The ``robots/`` folder of the ``example-robot-data`` package (the ``dev`` extra's test URDFs)."""
    from example_robot_data.robots_loader import getModelPath

    # the package's EXAMPLE_ROBOT_DATA_MODEL_DIR is its build directory; getModelPath searches the installed one
    probe = "borinot_description/urdf/borinot_flying_arm_2.urdf"
    return Path(getModelPath(probe)).resolve()


def chi_root_joint() -> pin.JointModelComposite:
    """The free root joint ``PX, PY, PZ, RZ, RY, RX``: its configuration is ``chi[:6]`` (x, y, z, yaw, pitch, roll)."""
    root = pin.JointModelComposite()
    for jm in (pin.JointModelPX(), pin.JointModelPY(), pin.JointModelPZ(),
               pin.JointModelRZ(), pin.JointModelRY(), pin.JointModelRX()):
        root.addJoint(jm)
    return root


def mounted_urdf(arm_urdf, *, mass, com, inertia, mount_xyz, mount_rpy, base_link="amv_base") -> str:
    """The URDF text of an arm fixed under a base link (a multirotor body given by its inertial).

    Parameters
    ----------
    arm_urdf : path
    mass : float, kg
    com : (3,) m, in the base frame
    inertia : (6,) ``ixx iyy izz ixy ixz iyz`` about the CoM, kg m^2
    mount_xyz, mount_rpy : (3,)
        Placement of the arm's root link in the base frame (URDF origin).
    """
    import xml.etree.ElementTree as ET

    tree = ET.parse(arm_urdf)
    robot = tree.getroot()
    children = {j.find("child").get("link") for j in robot.findall("joint")}
    (arm_root,) = [l.get("name") for l in robot.findall("link") if l.get("name") not in children]
    link = ET.SubElement(robot, "link", name=base_link)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=" ".join(repr(float(c)) for c in com), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=repr(float(mass)))
    keys = ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")
    ET.SubElement(inertial, "inertia", {k: repr(float(v)) for k, v in zip(keys, inertia)})
    joint = ET.SubElement(robot, "joint", name="amv_mount", type="fixed")
    ET.SubElement(joint, "parent", link=base_link)
    ET.SubElement(joint, "child", link=arm_root)
    ET.SubElement(joint, "origin", xyz=" ".join(repr(float(c)) for c in mount_xyz), rpy=" ".join(repr(float(c)) for c in mount_rpy))
    return ET.tostring(robot, encoding="unicode")


def build_pinocchio_model_from_urdf(urdf, *, ee_link: str, lock=None, gravity: float = 9.81) -> tuple[pin.Model, int]:
    """Pinocchio's model of a URDF (a path or the XML text) with the root joint of :func:`chi_root_joint`.

    ``lock`` (``{joint name: value}``) is applied with ``pin.buildReducedModel``. Continuous
    joints keep Pinocchio's ``(cos, sin)`` configuration: use :func:`q_of_chi`.

    Returns
    -------
    model : pinocchio.Model
        ``model.nv == 6 + n``.
    ee_frame_id : int
        The frame of link ``ee_link``.
    """
    text = Path(urdf).read_text() if isinstance(urdf, Path) else urdf
    model = pin.buildModelFromXML(text, chi_root_joint())
    if lock:
        q_ref = pin.neutral(model)
        ids = []
        for name, value in lock.items():
            jid = model.getJointId(name)
            assert jid < model.njoints, f"no joint {name}"
            ids.append(jid)
            q_ref[model.joints[jid].idx_q] = value
        model = pin.buildReducedModel(model, ids, q_ref)
    model.gravity.linear = np.array([0.0, 0.0, -float(gravity)])
    assert model.existFrame(ee_link), ee_link
    return model, model.getFrameId(ee_link)


def q_of_chi(model: pin.Model, chi) -> np.ndarray:
    """Pinocchio's configuration of ``chi``: one-angle continuous joints become ``(cos, sin)``."""
    chi = np.asarray(chi, dtype=float)
    q, k = [], 0
    for j in list(model.joints)[1:]:
        if j.nq == 2 and j.nv == 1:
            q += [np.cos(chi[k]), np.sin(chi[k])]
        else:
            q += list(chi[k:k + j.nv])
        k += j.nv
    assert k == chi.size, (k, chi.size)
    return np.array(q)
