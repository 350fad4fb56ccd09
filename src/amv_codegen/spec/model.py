"""Model files: parse and validate the TOML description of an AMV.

The format is the one of ``src/amv_codegen/models/pelican_2dof.toml``: a
``[base]`` rigid body, a serial chain of ``[[joint]]`` / ``[[link]]`` tables
(URDF-style ``origin_xyz`` + ``origin_rpy``, ``axis`` in the joint frame),
an ``[end_effector]`` frame and ``[environment]``.  ``[scenario]``,
``[gains]``, ``[limits]`` and ``[controller]`` belong to the simulator and
are passed through untouched here.

This module is pure Python (no SymPy, no CasADi): ``derive/`` uses it to read
the model and the runtime uses it to read the vehicle's totals.

Every problem raises :class:`ModelFileError`, whose message names the file,
the field and the offending value.
"""

from __future__ import annotations

import copy
import hashlib
import math
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from amv_codegen.spec import validate
from amv_codegen.spec.validate import SpecError
from amv_codegen.spec.files import InputFileError, read_input

__all__ = [
    "MAX_JOINTS",
    "JOINT_TYPES",
    "ModelFileError",
    "BaseSpec",
    "BASE_COORDINATES",
    "JointSpec",
    "LinkSpec",
    "EndEffectorSpec",
    "ModelSpec",
    "load_model_spec",
    "parse_model_spec",
    "rpy_to_matrix",
    "ROTOR_SPINS",
    "DEFAULT_MIN_ROTORS",
    "RotorSpec",
    "rotor_wrench_matrix",
]

MAX_JOINTS = 7
JOINT_TYPES = ("revolute", "prismatic")

_TOP_KEYS = {
    "name",
    "base",
    "joint",
    "link",
    "end_effector",
    "environment",
    "actuator",
    "scenario",
    "gains",
    "limits",
    "controller",
    "rotor",
    "wind",
    "drag",
    "sensing",
    "motor",
    "fault",
    "trajectory",
    "event",
}
_REQUIRED_TOP = ("base", "end_effector")
#: The top-level sections that describe the vehicle (the rest of _TOP_KEYS are the simulator's,
#: read by spec/config.py, which ignores these in a scenario file).
MODEL_SECTIONS = frozenset({"name", "base", "joint", "link", "end_effector", "environment", "actuator", "rotor"})
_BASE_KEYS = {"mass", "inertia", "com", "coordinates"}
#: ``[base] coordinates``: the plant's base coordinates (the paper's ZYX Euler angles, or the free flyer).
BASE_COORDINATES = ("zyx", "freeflyer")
#: Top-level keys that refer to URDF files; only derive/ resolves them (``derive.urdf.load_source``).
URDF_KEYS = ("urdf", "arm")
_JOINT_KEYS = {"name", "type", "parent", "child", "origin_xyz", "origin_rpy", "axis", "velocity_limit"}
_JOINT_OPTIONAL = {"origin_xyz": [0.0, 0.0, 0.0], "origin_rpy": [0.0, 0.0, 0.0], "velocity_limit": None}
_LINK_KEYS = {"name", "mass", "com", "inertia"}
_EE_KEYS = {"parent", "origin_xyz", "origin_rpy"}
_ENV_KEYS = {"gravity"}
DEFAULT_GRAVITY = 9.81

#: A model name: it becomes part of every C symbol (``amv_<name>_...``, :mod:`amv_codegen.contract.names`).
NAME_PATTERN = r"[A-Za-z][A-Za-z0-9]*(?:[_-][A-Za-z0-9]+)*"
MAX_NAME_LENGTH = 64

#: Physical ranges of a model file (beyond them the numbers cannot describe a flying vehicle and the
#: derivation would only fail later as NaN): masses in (0, MAX_MASS] kg, every length (joint and
#: end-effector origins, centres of mass) within MAX_LENGTH m of its frame, inertia entries within
#: MAX_INERTIA kg m^2, gravity in [0, MAX_GRAVITY] m/s^2.
MAX_MASS = 1.0e4
MAX_LENGTH = 100.0
MAX_INERTIA = 1.0e4
MAX_GRAVITY = 100.0


class ModelFileError(SpecError):
    """A model file is malformed; the message names file, field and value (a :class:`SpecError`)."""

    placeholder = "<model>"


def rpy_to_matrix(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw to a rotation matrix, ``Rz(yaw) Ry(pitch) Rx(roll)``.

    Parameters
    ----------
    rpy : array_like, shape (3,)
        ``[roll, pitch, yaw]`` in rad.

    Returns
    -------
    numpy.ndarray, shape (3, 3)
    """
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def inertia_matrix(six) -> np.ndarray:
    """``[ixx, iyy, izz, ixy, ixz, iyz]`` to the symmetric 3x3 tensor (kg m^2)."""
    ixx, iyy, izz, ixy, ixz, iyz = (float(v) for v in six)
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


@dataclass(frozen=True)
class BaseSpec:
    """Quadrotor body; frame B is its reference frame (the URDF root link's frame).

    Attributes
    ----------
    mass : float
        kg.
    inertia : tuple of 6 floats
        ``ixx iyy izz ixy ixz iyz`` about the CoM in B, kg m^2.
    com : tuple of 3 floats
        Centre of mass in B, m; 0 (the default) puts B at the CoM, as the paper does.
    coordinates : {"zyx", "freeflyer"}
        The base coordinates the plant integrates by default for runs of this model:
        ``"zyx"`` (the paper's: position and ZYX Euler angles, Euler-angle rates) or
        ``"freeflyer"`` (Pinocchio's ``JointModelFreeFlyer``: position and unit quaternion,
        body twist; docs/conventions.md).  Every model gets the kernels of both.
    """

    mass: float
    inertia: tuple[float, float, float, float, float, float]
    com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    coordinates: str = "zyx"


@dataclass(frozen=True)
class JointSpec:
    """One arm joint (URDF semantics).

    The child frame is ``parent * Trans(origin_xyz) * Rot(origin_rpy) * motion(q)``,
    ``motion`` a rotation about (revolute) or translation along (prismatic)
    the unit ``axis``, expressed in the joint frame.
    """

    name: str
    type: str
    parent: str
    child: str
    origin_xyz: tuple[float, float, float]
    origin_rpy: tuple[float, float, float]
    axis: tuple[float, float, float]
    #: the URDF's ``<limit velocity>`` (rad/s or m/s), recorded only: the controller has no velocity limit
    velocity_limit: float | None = None


@dataclass(frozen=True)
class LinkSpec:
    """A rigid arm link; ``com`` and ``inertia`` in the frame of the joint that carries it.

    ``mass = 0`` with a zero ``inertia`` is a massless link (a URDF link without
    ``<inertial>`` between two joints); some link beyond it must carry mass.
    """

    name: str
    mass: float
    com: tuple[float, float, float]
    inertia: tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class EndEffectorSpec:
    """End-effector frame E, fixed to link ``parent`` (or ``"base"`` with no arm)."""

    parent: str
    origin_xyz: tuple[float, float, float]
    origin_rpy: tuple[float, float, float]


@dataclass(frozen=True)
class ModelSpec:
    """A validated model: base + serial chain (in chain order) + end effector.

    ``links[i]`` is the child of ``joints[i]``.  ``extra`` holds the
    simulator's sections (``scenario``, ``gains``, ...) as parsed.
    """

    name: str
    base: BaseSpec
    joints: tuple[JointSpec, ...]
    links: tuple[LinkSpec, ...]
    end_effector: EndEffectorSpec
    gravity: float
    source: str = "<model>"
    sha256: str = ""
    extra: dict = field(default_factory=dict, compare=False, hash=False)
    #: the ``[actuator]`` table as written (``kind`` and its options): the controller's command model, interpreted
    #: by :func:`amv_codegen.contract.actuators.actuator_for`; empty = the paper's ideal wrench (how the plant
    #: produces the commands is the run's actuation, "ideal" or "rotors": docs/architecture.md, Names)
    actuator: dict = field(default_factory=dict, compare=False, hash=False)
    #: the ``[[rotor]]`` tables in file order (empty: the paper's ideal wrench drives the plant)
    rotors: tuple = ()

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def nq(self) -> int:
        return 6 + len(self.joints)

    @property
    def total_mass(self) -> float:
        """Base plus arm mass, kg (no payload)."""
        return self.base.mass + sum(link.mass for link in self.links)


# --------------------------------------------------------------------------- checks


_is_number = validate.is_number


def _number(path, name, v, *, positive=False) -> float:
    return validate.number(ModelFileError, path, name, v, positive=positive)


def _vector(path, name, v, n) -> tuple[float, ...]:
    return validate.vector(ModelFileError, path, name, v, n)


def _within(path, name, value, limit: float, unit: str):
    """``value`` (a number or a tuple) with every entry within ``limit``; ModelFileError otherwise."""
    entries = value if isinstance(value, tuple) else (value,)
    if any(abs(x) > limit for x in entries):
        raise ModelFileError(path, name, value, f"outside the physical range: |value| <= {limit:g} {unit}")
    return value


def _string(path, name, v) -> str:
    return validate.string(ModelFileError, path, name, v)


def _table(path, name, v) -> dict:
    return validate.table(ModelFileError, path, name, v)


def _keys(path, name, table: dict, allowed: set, required) -> None:
    validate.check_keys(ModelFileError, path, name, table, allowed, required)


def _inertia(path, name, v, *, allow_principal: bool, massless: bool = False) -> tuple[float, ...]:
    if allow_principal and isinstance(v, list) and len(v) == 3:
        six = _vector(path, name, v, 3) + (0.0, 0.0, 0.0)
    else:
        if not isinstance(v, list) or len(v) != 6:
            want = "3 principal moments or 6 numbers (ixx iyy izz ixy ixz iyz)" if allow_principal else "6 numbers (ixx iyy izz ixy ixz iyz)"
            raise ModelFileError(path, name, v, f"expected {want}")
        six = _vector(path, name, v, 6)
    _within(path, name, six, MAX_INERTIA, "kg m^2")
    if massless:
        return six
    eig = np.linalg.eigvalsh(inertia_matrix(six))
    if eig[0] <= 0.0:
        raise ModelFileError(path, name, v, f"inertia tensor is not positive definite (eigenvalues {eig.tolist()})")
    a, b, c = eig
    tol = 1e-12 * c
    if a + b < c - tol:
        raise ModelFileError(
            path, name, v, f"principal moments {eig.tolist()} violate the triangle inequality (I1 + I2 >= I3)"
        )
    return six


def parse_model_spec(data: dict, *, source: str | Path = "<model>", default_name: str = "model", sha256: str = "") -> ModelSpec:
    """Validate a parsed TOML document and build a :class:`ModelSpec`.

    Raises
    ------
    ModelFileError
        On the first problem found.
    """
    p = str(source)
    for key in URDF_KEYS:
        if key in data:
            raise ModelFileError(p, key, data[key], "this model refers to a URDF file, which only derive reads: "
                                 "derive it (python -m derive) and load the generated directory")
    _keys(p, "", data, _TOP_KEYS, _REQUIRED_TOP)

    name = data.get("name", default_name)
    name = _string(p, "name", name)
    if len(name) > MAX_NAME_LENGTH or not re.fullmatch(NAME_PATTERN, name):
        raise ModelFileError(p, "name", name[:80], f"a model name becomes part of C identifiers: ASCII letters and "
                             f"digits, starting with a letter, in runs joined by single '_' or '-', at most "
                             f"{MAX_NAME_LENGTH} characters (e.g. 'pelican_2dof')")

    base_t = _table(p, "base", data["base"])
    _keys(p, "base", base_t, _BASE_KEYS, ("mass", "inertia"))
    base = BaseSpec(
        mass=_within(p, "base.mass", _number(p, "base.mass", base_t["mass"], positive=True), MAX_MASS, "kg"),
        inertia=_inertia(p, "base.inertia", base_t["inertia"], allow_principal=True),
        com=_within(p, "base.com", _vector(p, "base.com", base_t.get("com", [0.0, 0.0, 0.0]), 3), MAX_LENGTH, "m"),
        coordinates=_string(p, "base.coordinates", base_t.get("coordinates", "zyx")),
    )
    if base.coordinates not in BASE_COORDINATES:
        raise ModelFileError(p, "base.coordinates", base.coordinates,
                             f"must be one of {', '.join(repr(c) for c in BASE_COORDINATES)}")

    env_t = _table(p, "environment", data.get("environment", {}))
    _keys(p, "environment", env_t, _ENV_KEYS, ())
    gravity = _within(p, "environment.gravity", _number(p, "environment.gravity", env_t.get("gravity", DEFAULT_GRAVITY)),
                      MAX_GRAVITY, "m/s^2")
    if gravity < 0.0:
        raise ModelFileError(p, "environment.gravity", gravity, "must be >= 0 (it acts along -z of the world frame)")

    joints_raw = data.get("joint", [])
    links_raw = data.get("link", [])
    if not isinstance(joints_raw, list):
        raise ModelFileError(p, "joint", joints_raw, "expected an array of tables [[joint]]")
    if not isinstance(links_raw, list):
        raise ModelFileError(p, "link", links_raw, "expected an array of tables [[link]]")
    if len(joints_raw) > MAX_JOINTS:
        raise ModelFileError(p, "joint", f"{len(joints_raw)} joints", f"at most {MAX_JOINTS} joints are supported")

    joints: list[JointSpec] = []
    for i, jt in enumerate(joints_raw):
        f = f"joint[{i}]"
        jt = _table(p, f, jt)
        _keys(p, f, jt, _JOINT_KEYS, sorted(_JOINT_KEYS - set(_JOINT_OPTIONAL)))
        jtype = _string(p, f"{f}.type", jt["type"])
        if jtype not in JOINT_TYPES:
            raise ModelFileError(p, f"{f}.type", jtype, f"unknown joint type (allowed: {', '.join(JOINT_TYPES)})")
        axis = _vector(p, f"{f}.axis", jt["axis"], 3)
        norm = math.sqrt(sum(a * a for a in axis))
        if norm < 1e-9:
            raise ModelFileError(p, f"{f}.axis", jt["axis"], "zero-length axis")
        joints.append(
            JointSpec(
                name=_string(p, f"{f}.name", jt["name"]),
                type=jtype,
                parent=_string(p, f"{f}.parent", jt["parent"]),
                child=_string(p, f"{f}.child", jt["child"]),
                origin_xyz=_within(p, f"{f}.origin_xyz", _vector(p, f"{f}.origin_xyz", jt.get("origin_xyz", _JOINT_OPTIONAL["origin_xyz"]), 3),
                                   MAX_LENGTH, "m"),
                origin_rpy=_vector(p, f"{f}.origin_rpy", jt.get("origin_rpy", _JOINT_OPTIONAL["origin_rpy"]), 3),
                axis=tuple(a / norm for a in axis),
                velocity_limit=None if jt.get("velocity_limit") is None else
                _number(p, f"{f}.velocity_limit", jt["velocity_limit"], positive=True),
            )
        )

    links: dict[str, LinkSpec] = {}
    link_index: dict[str, int] = {}
    for i, lt in enumerate(links_raw):
        f = f"link[{i}]"
        lt = _table(p, f, lt)
        _keys(p, f, lt, _LINK_KEYS, sorted(_LINK_KEYS))
        lname = _string(p, f"{f}.name", lt["name"])
        if lname in links or lname == "base":
            raise ModelFileError(p, f"{f}.name", lname, "duplicate name ('base' is reserved for the quadrotor)")
        mass = _within(p, f"{f}.mass", _number(p, f"{f}.mass", lt["mass"]), MAX_MASS, "kg")
        if mass < 0.0:
            raise ModelFileError(p, f"{f}.mass", mass, "must be >= 0 (0 = a massless link, with a zero inertia)")
        if mass == 0.0 and (not isinstance(lt["inertia"], list) or any(x != 0 for x in lt["inertia"])):
            raise ModelFileError(p, f"{f}.mass", mass, "a massless link (mass = 0) must have a zero inertia")
        links[lname] = LinkSpec(
            name=lname,
            mass=mass,
            com=_within(p, f"{f}.com", _vector(p, f"{f}.com", lt["com"], 3), MAX_LENGTH, "m"),
            inertia=_inertia(p, f"{f}.inertia", lt["inertia"], allow_principal=False, massless=mass == 0.0),
        )
        link_index[lname] = i

    seen_joint_names: dict[str, int] = {}
    for i, j in enumerate(joints):
        if j.name in seen_joint_names:
            raise ModelFileError(p, f"joint[{i}].name", j.name, f"duplicate name (also joint[{seen_joint_names[j.name]}])")
        seen_joint_names[j.name] = i

    # The chain: base -> joint -> link -> joint -> ... ; exactly one path, no branches.
    children_of: dict[str, list[int]] = {}
    child_seen: dict[str, int] = {}
    for i, j in enumerate(joints):
        if j.child == "base":
            raise ModelFileError(p, f"joint[{i}].child", j.child, "cyclic chain: the base cannot be a child")
        if j.child not in links:
            raise ModelFileError(p, f"joint[{i}].child", j.child, f"no [[link]] with this name (links: {sorted(links)})")
        if j.child in child_seen:
            raise ModelFileError(
                p, f"joint[{i}].child", j.child, f"link already carried by joint[{child_seen[j.child]}] (cyclic or duplicated chain)"
            )
        child_seen[j.child] = i
        if j.parent != "base" and j.parent not in links:
            raise ModelFileError(p, f"joint[{i}].parent", j.parent, f"broken chain: no link with this name (links: {sorted(links)})")
        children_of.setdefault(j.parent, []).append(i)
    for parent, idx in children_of.items():
        if len(idx) > 1:
            raise ModelFileError(
                p, f"joint[{idx[1]}].parent", parent, f"branched chain: joints {idx} share this parent; only serial arms are supported"
            )

    order: list[int] = []
    current = "base"
    visited = {"base"}
    while current in children_of:
        i = children_of[current][0]
        order.append(i)
        current = joints[i].child
        if current in visited:
            raise ModelFileError(p, f"joint[{i}].child", current, "cyclic chain")
        visited.add(current)
    if len(order) != len(joints):
        stray = [i for i in range(len(joints)) if i not in order][0]
        raise ModelFileError(
            p, f"joint[{stray}].parent", joints[stray].parent, "broken or cyclic chain: this joint is not reachable from 'base'"
        )
    for lname, i in link_index.items():
        if lname not in child_seen:
            raise ModelFileError(p, f"link[{i}].name", lname, "broken chain: no joint carries this link")

    # A joint that moves no mass makes the inertia matrix singular.
    for k, i in enumerate(order):
        if all(links[joints[j].child].mass == 0.0 for j in order[k:]):
            raise ModelFileError(p, f"joint[{i}].child", joints[i].child, "the links this joint moves are all massless "
                                 "(the inertia matrix would be singular)")

    ee_t = _table(p, "end_effector", data["end_effector"])
    _keys(p, "end_effector", ee_t, _EE_KEYS, ("parent",))
    tip = current
    ee_parent = _string(p, "end_effector.parent", ee_t["parent"])
    if ee_parent != tip:
        raise ModelFileError(p, "end_effector.parent", ee_parent, f"the end effector must sit on the last link of the chain, '{tip}'")
    ee = EndEffectorSpec(
        parent=ee_parent,
        origin_xyz=_within(p, "end_effector.origin_xyz", _vector(p, "end_effector.origin_xyz", ee_t.get("origin_xyz", [0.0, 0.0, 0.0]), 3),
                           MAX_LENGTH, "m"),
        origin_rpy=_vector(p, "end_effector.origin_rpy", ee_t.get("origin_rpy", [0.0, 0.0, 0.0]), 3),
    )

    extra = {k: data[k] for k in ("scenario", "gains", "limits", "controller", "wind", "drag", "sensing", "motor",
                               "fault", "trajectory", "event")
             if k in data}
    actuator = dict(_table(p, "actuator", data.get("actuator", {})))
    # min_rotors belongs to the [[rotor]] checks, not to the actuator kind's options
    rotors = _parse_rotors(p, data.get("rotor", []), actuator.pop("min_rotors", DEFAULT_MIN_ROTORS))
    if "kind" in actuator:
        _string(p, "actuator.kind", actuator["kind"])
    elif actuator:
        raise ModelFileError(p, "actuator", dict(actuator), "needs a 'kind' (e.g. kind = \"ideal\")")
    ordered_joints = tuple(joints[i] for i in order)
    return ModelSpec(
        name=name,
        base=base,
        joints=ordered_joints,
        links=tuple(links[j.child] for j in ordered_joints),
        end_effector=ee,
        gravity=gravity,
        source=p,
        sha256=sha256,
        extra=extra,
        actuator=dict(actuator),
        rotors=rotors,
    )



# --------------------------------------------------------------------------- rotors
# A self-contained block: [[rotor]] tables -> RotorSpec, their wrench matrix and its checks.

#: ``spin`` values: the propeller's rotation about ``axis``.  Its drag moment on the body is
#: ``-kappa f axis`` for ``"ccw"`` and ``+kappa f axis`` for ``"cw"`` (Crocoddyl's Thruster types, PX4's KM sign).
ROTOR_SPINS = {"ccw": -1.0, "cw": 1.0}
#: Fewest rotors a model may have unless ``[actuator] min_rotors`` says otherwise.
DEFAULT_MIN_ROTORS = 4
_ROTOR_KEYS = {"position", "axis", "spin", "torque_to_thrust", "thrust_min", "thrust_max", "time_constant",
               "thrust_coefficient"}
_ROTOR_REQUIRED = ("position", "spin", "torque_to_thrust", "thrust_max")
_ROTOR_DEFAULTS = {"axis": (0.0, 0.0, 1.0), "thrust_min": 0.0, "time_constant": 0.0}
#: Largest rotor thrust (N) and motor time constant (s) a model file may give.
MAX_ROTOR_THRUST = 1.0e4
MAX_TIME_CONSTANT = 10.0
#: Smallest singular value of the [fz, mx, my, mz] rows of W, relative to the largest, for the
#: rotors to command thrust and three moments independently.
ROTOR_RANK_TOL = 1.0e-9


@dataclass(frozen=True)
class RotorSpec:
    """One rotor (``[[rotor]]``): a thrust ``f`` in [thrust_min, thrust_max] along ``axis`` at ``position``.

    Attributes
    ----------
    position : tuple of 3 floats
        Rotor centre in B, m.
    axis : tuple of 3 floats
        Unit thrust direction in B.
    spin : str
        ``"ccw"`` or ``"cw"`` about ``axis`` (:data:`ROTOR_SPINS`).
    torque_to_thrust : float
        ``kappa = c_m / c_f``, m: drag moment per newton of thrust.
    thrust_min, thrust_max : float
        N, ``0 <= thrust_min < thrust_max``.
    time_constant : float
        s, first-order motor lag on the thrust (0: the thrust follows its command at once).
    thrust_coefficient : float or None
        ``c_f`` (N s^2/rad^2, ``f = c_f omega^2``), only to report rotor speeds.
    """

    position: tuple[float, float, float]
    axis: tuple[float, float, float]
    spin: str
    torque_to_thrust: float
    thrust_min: float
    thrust_max: float
    time_constant: float = 0.0
    thrust_coefficient: float | None = None

    @property
    def spin_sign(self) -> float:
        """-1 for ``"ccw"``, +1 for ``"cw"``: the sign of the drag moment along ``axis``."""
        return ROTOR_SPINS[self.spin]


def rotor_wrench_matrix(rotors) -> np.ndarray:
    """The body wrench per newton of each rotor, ``W``, shape (6, nr).

    Column ``i``: ``[a_i; p_i x a_i + s_i kappa_i a_i]`` with ``a_i`` the axis, ``p_i`` the
    position in B, ``s_i`` the spin sign (:attr:`RotorSpec.spin_sign`).  Rows: force along
    ``x_B, y_B, z_B`` (N) and moment about B's origin along them (N m), the rows of
    :meth:`amv_codegen.contract.actuators.Actuator.wrench_matrix`.  The one home of ``W``:
    the validation below, the contract's allocation and the runtime read it from here.
    """
    W = np.zeros((6, len(rotors)))
    for i, r in enumerate(rotors):
        a, pos = np.asarray(r.axis, dtype=float), np.asarray(r.position, dtype=float)
        W[:3, i] = a
        W[3:, i] = np.cross(pos, a) + r.spin_sign * r.torque_to_thrust * a
    return W


def _parse_rotors(p: str, raw, min_rotors) -> tuple[RotorSpec, ...]:
    """The ``[[rotor]]`` tables, validated one by one and then as a set (count, axes, rank of W)."""
    if not isinstance(raw, list):
        raise ModelFileError(p, "rotor", raw, "expected an array of tables [[rotor]]")
    if isinstance(min_rotors, bool) or not isinstance(min_rotors, int) or min_rotors < 1:
        raise ModelFileError(p, "actuator.min_rotors", min_rotors, "expected an integer >= 1")
    rotors = []
    for i, rt in enumerate(raw):
        f = f"rotor[{i}]"
        rt = _table(p, f, rt)
        _keys(p, f, rt, _ROTOR_KEYS, _ROTOR_REQUIRED)
        pos = _within(p, f"{f}.position", _vector(p, f"{f}.position", rt["position"], 3), MAX_LENGTH, "m")
        axis = _vector(p, f"{f}.axis", rt.get("axis", list(_ROTOR_DEFAULTS["axis"])), 3)
        norm = math.sqrt(sum(a * a for a in axis))
        if norm < 1e-9:
            raise ModelFileError(p, f"{f}.axis", rt["axis"], "zero-length axis")
        spin = _string(p, f"{f}.spin", rt["spin"])
        if spin not in ROTOR_SPINS:
            raise ModelFileError(p, f"{f}.spin", spin, f"expected {' or '.join(repr(s) for s in ROTOR_SPINS)}")
        kappa = _within(p, f"{f}.torque_to_thrust", _number(p, f"{f}.torque_to_thrust", rt["torque_to_thrust"]),
                        MAX_LENGTH, "m")
        if kappa < 0.0:
            raise ModelFileError(p, f"{f}.torque_to_thrust", kappa, "must be >= 0 (the spin gives the sign)")
        tmin = _number(p, f"{f}.thrust_min", rt.get("thrust_min", _ROTOR_DEFAULTS["thrust_min"]))
        tmax = _within(p, f"{f}.thrust_max", _number(p, f"{f}.thrust_max", rt["thrust_max"], positive=True),
                       MAX_ROTOR_THRUST, "N")
        if tmin < 0.0 or tmin >= tmax:
            raise ModelFileError(p, f"{f}.thrust_min", tmin, f"must be in [0, thrust_max = {tmax:g}) N")
        tau = _within(p, f"{f}.time_constant", _number(p, f"{f}.time_constant", rt.get("time_constant", 0.0)),
                      MAX_TIME_CONSTANT, "s")
        if tau < 0.0:
            raise ModelFileError(p, f"{f}.time_constant", tau, "must be >= 0 (0: no motor lag)")
        cf = rt.get("thrust_coefficient")
        if cf is not None:
            cf = _number(p, f"{f}.thrust_coefficient", cf, positive=True)
        rotors.append(RotorSpec(position=pos, axis=tuple(a / norm for a in axis), spin=spin, torque_to_thrust=kappa,
                                thrust_min=tmin, thrust_max=tmax, time_constant=tau, thrust_coefficient=cf))
    if not rotors:
        return ()
    if len(rotors) < min_rotors:
        raise ModelFileError(p, "rotor", f"{len(rotors)} rotors",
                             f"at least {min_rotors} rotors are needed (set [actuator] min_rotors to allow fewer)")
    if all(abs(r.axis[2]) < 1e-9 for r in rotors):
        raise ModelFileError(p, "rotor", [list(r.axis) for r in rotors],
                             "every rotor axis lies in the body x-y plane: no thrust along z_B")
    sv = np.linalg.svd(rotor_wrench_matrix(rotors)[2:, :], compute_uv=False)
    if len(sv) < 4 or sv[3] <= ROTOR_RANK_TOL * sv[0]:
        raise ModelFileError(p, "rotor", f"{len(rotors)} rotors",
                             "the rotors cannot produce thrust along z_B and three body moments independently "
                             f"(the [fz, mx, my, mz] rows of their wrench matrix have rank < 4; singular values "
                             f"{np.round(sv, 6).tolist()})")
    return tuple(rotors)


def default_model_name(stem: str) -> str:
    """A valid model name from a file stem: other characters become ``_``, a leading digit gets ``m``."""
    name = re.sub(r"[^A-Za-z0-9]+", "_", stem).strip("_")[:MAX_NAME_LENGTH] or "model"
    return name if name[0].isalpha() else ("m" + name)[:MAX_NAME_LENGTH]


def load_model_spec(path: str | Path, *, default_name: str | None = None) -> ModelSpec:
    """Read and validate a model TOML file.

    Parameters
    ----------
    path : str or Path
        The model file.  The model's name is its ``name`` field, else ``default_name``,
        else the file stem.

    Raises
    ------
    ModelFileError
        Unreadable file, TOML syntax error or any invalid field.
    """
    path = Path(path)
    try:
        raw = read_input(path, field="<file>")  # a regular file of at most TEXT_FILE_LIMIT bytes
    except InputFileError as exc:
        raise ModelFileError(path, "<file>", str(path), exc.problem) from None
    except OSError as exc:
        raise ModelFileError(path, "<file>", str(path), f"cannot read: {exc.strerror}") from None
    sha = hashlib.sha256(raw).hexdigest()
    key = (str(path), default_name, sha)
    hit = _SPEC_CACHE.get(key)
    if hit is not None:  # the same bytes parse to the same spec: every sim.run() loads its model
        return replace(hit, extra=copy.deepcopy(hit.extra), actuator=copy.deepcopy(hit.actuator))  # mutable members, not shared
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except RecursionError:  # tomllib recurses per nesting level
        raise ModelFileError(path, "<toml>", path.name, "not valid TOML: arrays or tables nested too deeply") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ModelFileError(path, "<toml>", path.name, f"not valid TOML: {exc}") from None
    spec = parse_model_spec(data, source=path, default_name=default_name or default_model_name(path.stem), sha256=sha)
    if len(_SPEC_CACHE) >= 64:
        _SPEC_CACHE.clear()
    _SPEC_CACHE[key] = replace(spec, extra=copy.deepcopy(spec.extra), actuator=copy.deepcopy(spec.actuator))
    return spec


_SPEC_CACHE: dict = {}
