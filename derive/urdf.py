"""URDF to model document: the multibody tree of a URDF reduced to the project's base + serial chain.

The semantics are those of Pinocchio's URDF parser (``pinocchio.buildModelFromUrdf``
with a free root joint), the reference of ``tests/test_urdf.py``:

- the root link is the floating base, frame B; the movable joints on the path from
  the root to the end-effector link, in chain order, are ``q``;
- a ``fixed`` joint merges its child into its parent body: masses add, the centre of
  mass is the mass-weighted mean and the inertia is lumped with the parallel-axis
  theorem; the child's frame survives as a named frame (usable as end effector).
  Fixed branches off the chain (fingers, sensors, rotor links) are merged the same way;
- ``continuous`` joints are revolute angles (Pinocchio stores ``cos, sin``; we keep
  the angle);
- a locked joint (``--lock NAME=VALUE``) is a fixed joint frozen at ``VALUE``, its
  subtree merged (Pinocchio's ``buildReducedModel``);
- ``mimic``, ``floating`` and ``planar`` joints, and movable joints on branches off the
  root -> end-effector chain, are refused unless locked;
- URDF defaults: origin identity, axis ``(1, 0, 0)``, no ``<inertial>`` = massless.

The result is a plain model document of the TOML shape (``base``, ``joint``, ``link``,
``end_effector``, ``limits``), which :func:`amv_codegen.spec.model.parse_model_spec`
validates like any model file; :func:`load_source` also writes it as the TOML text that
derive stores as ``generated/<model>/model.toml``, so the runtime never reads URDF.

Parsing uses ``yourdfpy`` (the ``derive`` extra), imported here only. The XML is first
read by lxml's strict parser: yourdfpy recovers from malformed XML silently, and a
malformed file must be refused.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from amv_codegen.spec.files import InputFileError, read_input
from amv_codegen.spec.model import (
    MAX_JOINTS,
    URDF_KEYS,
    ModelFileError,
    ModelSpec,
    default_model_name,
    inertia_matrix,
    load_model_spec,
    parse_model_spec,
    rpy_to_matrix,
)

__all__ = ["UrdfTree", "read_urdf", "reduce_tree", "urdf_document", "expand_document", "load_source", "matrix_to_rpy",
           "parse_locks"]

#: URDF joint types and what they become: a chain joint of the model, or merged.
_MOVABLE = {"revolute": "revolute", "continuous": "revolute", "prismatic": "prismatic"}
_REFUSED = ("floating", "planar")
#: Relative tolerance of the physical-inertia checks on a URDF link (its numbers are often rounded).
_INERTIA_RTOL = 1e-9


# --------------------------------------------------------------------------- rigid-body helpers


def matrix_to_rpy(R) -> tuple[float, float, float]:
    """Rotation matrix to URDF ``(roll, pitch, yaw)``, the inverse of :func:`~amv_codegen.spec.model.rpy_to_matrix`.

    Parameters
    ----------
    R : array_like, shape (3, 3)

    Returns
    -------
    tuple of 3 floats, rad; at ``|pitch| = pi/2`` the yaw is set to 0.
    """
    R = np.asarray(R, dtype=float)
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    if math.hypot(R[0, 0], R[1, 0]) < 1e-12:  # gimbal lock: only roll - yaw (or roll + yaw) is defined
        return (math.atan2(-R[1, 2], R[1, 1]), pitch, 0.0)
    return (math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0]))


def _transform(xyz, rpy) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rpy_to_matrix(rpy)
    T[:3, 3] = np.asarray(xyz, dtype=float)
    return T


def _motion(jtype: str, axis, value: float) -> np.ndarray:
    """The joint's motion at ``value``: rotation about / translation along ``axis`` (joint frame), 4x4."""
    T = np.eye(4)
    a = np.asarray(axis, dtype=float)
    if jtype in ("revolute", "continuous"):
        K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        T[:3, :3] = np.eye(3) + math.sin(value) * K + (1.0 - math.cos(value)) * (K @ K)  # Rodrigues
    elif jtype == "prismatic":
        T[:3, 3] = value * a
    return T


@dataclass
class _Inertial:
    """Mass (kg), centre of mass (3,) and inertia about it (3, 3), in one frame."""

    mass: float
    com: np.ndarray
    inertia: np.ndarray

    def moved(self, T: np.ndarray) -> "_Inertial":
        """The same body seen from the frame in which ``T`` places this one."""
        R = T[:3, :3]
        return _Inertial(self.mass, T[:3, :3] @ self.com + T[:3, 3], R @ self.inertia @ R.T)


def _lump(parts: list[_Inertial]) -> _Inertial:
    """Sum of rigidly joined bodies (all in one frame): parallel-axis theorem about the common CoM."""
    if len(parts) == 1:  # nothing to lump (and m c / m would round the CoM)
        return parts[0]
    m = sum(p.mass for p in parts)
    if m == 0.0:
        return _Inertial(0.0, np.zeros(3), np.zeros((3, 3)))
    c = sum(p.mass * p.com for p in parts) / m
    inertia = np.zeros((3, 3))
    for p in parts:
        d = p.com - c
        inertia += p.inertia + p.mass * (float(d @ d) * np.eye(3) - np.outer(d, d))
    return _Inertial(m, c, 0.5 * (inertia + inertia.T))


# --------------------------------------------------------------------------- the tree


@dataclass
class _Joint:
    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray  # 4x4, parent link frame -> joint frame
    axis: np.ndarray  # (3,) unit, joint frame
    limit: tuple | None  # (lower, upper, effort, velocity), entries None when absent
    mimic: bool


@dataclass
class UrdfTree:
    """A URDF's links and joints as plain data (the part of it the dynamics need).

    ``links`` maps a link name to its inertial in the link frame; ``joints`` is in file order.
    """

    path: str
    name: str
    links: dict
    joints: list
    sha256: str = ""


def _float(path, element, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ModelFileError(path, element, value, "expected a number") from None
    if not math.isfinite(v):
        raise ModelFileError(path, element, value, "expected a finite number")
    return v


def read_urdf(path: str | Path) -> UrdfTree:
    """Parse a URDF file (yourdfpy, meshes off) into a :class:`UrdfTree`.

    Raises
    ------
    ModelFileError
        Unreadable file, malformed XML, a non-physical link inertia (naming the link).
    """
    path = Path(path)
    p = str(path)
    try:
        raw = read_input(path, field="<file>")  # a regular file (not a link to /dev/zero) of at most 16 MiB
    except InputFileError as exc:
        raise ModelFileError(p, "<file>", p, exc.problem) from None
    except OSError as exc:
        raise ModelFileError(p, "<file>", p, f"cannot read: {exc.strerror}") from None
    from lxml import etree  # yourdfpy's own XML parser, strict here
    import yourdfpy

    try:
        root = etree.fromstring(raw, parser=etree.XMLParser(resolve_entities=False, no_network=True))
    except etree.XMLSyntaxError as exc:
        raise ModelFileError(p, "<xml>", path.name, f"malformed XML: {exc}") from None
    if root.tag != "robot":
        raise ModelFileError(p, "<xml>", root.tag, "not a URDF: the root element must be <robot>")
    logger = logging.getLogger("yourdfpy")
    level = logger.level
    logger.setLevel(logging.CRITICAL)  # yourdfpy logs every missing optional attribute
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            robot = yourdfpy.URDF.load(io.BytesIO(raw), build_scene_graph=False, load_meshes=False).robot
    except Exception as exc:  # yourdfpy raises bare ValueError/TypeError/AttributeError on bad attributes
        raise ModelFileError(p, "<urdf>", path.name, f"not a valid URDF: {type(exc).__name__}: {exc}") from None
    finally:
        logger.setLevel(level)

    links = {}
    for link in robot.links:
        el = f"link[{link.name}]"
        if link.name in links:
            raise ModelFileError(p, el, link.name, "duplicate link name")
        links[link.name] = _link_inertial(p, el, link.inertial)
    joints = []
    seen = set()
    for j in robot.joints:
        el = f"joint[{j.name}]"
        if j.name in seen:
            raise ModelFileError(p, el, j.name, "duplicate joint name")
        seen.add(j.name)
        origin = np.eye(4) if j.origin is None else np.asarray(j.origin, dtype=float)
        axis = np.array([1.0, 0.0, 0.0]) if j.axis is None else np.asarray(j.axis, dtype=float)
        if j.type in _MOVABLE:
            norm = float(np.linalg.norm(axis))
            if not norm > 1e-9:
                raise ModelFileError(p, f"{el}.axis", axis.tolist(), "zero-length axis")
            axis = axis / norm
        lim = None
        if j.limit is not None:
            lim = tuple(None if x is None else _float(p, f"{el}.limit", x)
                        for x in (j.limit.lower, j.limit.upper, j.limit.effort, j.limit.velocity))
            if j.type in _MOVABLE and j.type != "continuous" and None not in lim[:2] and lim[0] > lim[1]:
                # an inverted range is an error, as limits.joint_position's in a model file (never dropped)
                raise ModelFileError(p, f"{el}.limit", [lim[0], lim[1]], "expected lower <= upper (the range is inverted)")
        joints.append(_Joint(j.name, j.type, j.parent, j.child, origin, axis, lim, j.mimic is not None))
    return UrdfTree(p, robot.name or path.stem, links, joints, hashlib.sha256(raw).hexdigest())


def _link_inertial(p, el, inertial) -> _Inertial:
    """A link's ``<inertial>`` in the link frame; absent = massless. Refuses a non-physical one."""
    if inertial is None:
        return _Inertial(0.0, np.zeros(3), np.zeros((3, 3)))
    m = _float(p, f"{el}.inertial.mass", 0.0 if inertial.mass is None else inertial.mass)
    inertia = np.zeros((3, 3)) if inertial.inertia is None else np.asarray(inertial.inertia, dtype=float)
    if not np.all(np.isfinite(inertia)):
        raise ModelFileError(p, f"{el}.inertial.inertia", inertia.tolist(), "non-physical inertia: not finite")
    if m < 0.0:
        raise ModelFileError(p, f"{el}.inertial.mass", m, "non-physical inertia: negative mass")
    eig = np.linalg.eigvalsh(0.5 * (inertia + inertia.T))
    tol = _INERTIA_RTOL * max(float(np.max(np.abs(eig))), 1e-300)
    six = [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]]
    if m == 0.0 and np.any(eig != 0.0):
        raise ModelFileError(p, f"{el}.inertial.inertia", six, "non-physical inertia: rotational inertia without mass")
    if eig[0] < -tol:
        raise ModelFileError(p, f"{el}.inertial.inertia", six, f"non-physical inertia: not positive semi-definite "
                             f"(eigenvalues {eig.tolist()})")
    if eig[0] + eig[1] < eig[2] - tol:
        raise ModelFileError(p, f"{el}.inertial.inertia", six, f"non-physical inertia: principal moments {eig.tolist()} "
                             "violate the triangle inequality (I1 + I2 >= I3)")
    T = np.eye(4) if inertial.origin is None else np.asarray(inertial.origin, dtype=float)
    return _Inertial(m, np.zeros(3), inertia).moved(T)


def parse_locks(path, items) -> dict[str, float]:
    """``["NAME=VALUE", ...]`` (the ``--lock`` options) to ``{name: value}``; ModelFileError on a bad one."""
    out = {}
    for item in items or ():
        name, sep, value = str(item).partition("=")
        if not sep or not name:
            raise ModelFileError(path, "--lock", item, "expected JOINT=VALUE (rad or m)")
        out[name] = _float(path, f"--lock {name}", value)
    return out


# --------------------------------------------------------------------------- reduction to base + chain


def _check_tree(tree: UrdfTree) -> str:
    """Every joint names existing links, every link has at most one parent, one root, no cycle; returns the root."""
    p = tree.path
    parent_joint: dict[str, _Joint] = {}
    for j in tree.joints:
        for role in ("parent", "child"):
            link = getattr(j, role)
            if link not in tree.links:
                raise ModelFileError(p, f"joint[{j.name}].{role}", link, "missing link: no <link> with this name")
        if j.child in parent_joint:
            raise ModelFileError(p, f"joint[{j.name}].child", j.child,
                                 f"link already the child of joint '{parent_joint[j.child].name}' (a cycle or a second parent)")
        parent_joint[j.child] = j
    roots = [name for name in tree.links if name not in parent_joint]
    if not roots:
        raise ModelFileError(p, "robot", tree.name, "cycle: every link is the child of a joint, there is no root link")
    if len(roots) > 1:
        raise ModelFileError(p, "robot", tree.name, f"several root links {roots}: the links must form one tree")
    for start in tree.links:  # a cycle not through the root leaves its links unreachable
        seen, link = set(), start
        while link in parent_joint:
            if link in seen:
                j = parent_joint[link]
                raise ModelFileError(p, f"joint[{j.name}]", j.name, "cycle in the kinematic tree")
            seen.add(link)
            link = parent_joint[link].parent
    return roots[0]


def reduce_tree(tree: UrdfTree, *, end_effector: str | None = None, lock: dict | None = None,
                ee_element: str = "--end-effector", lock_element: str = "--lock") -> dict:
    """Reduce a URDF tree to the model document's ``base``, ``joint``, ``link``, ``end_effector`` and ``limits``.

    Parameters
    ----------
    tree : UrdfTree
    end_effector : str, optional
        Link (any, fixed frames included) whose frame is the end effector E; default the one
        leaf of the chain (the root link when no joint moves).
    lock : dict, optional
        ``{joint name: value}`` (rad or m): joints frozen at that value and merged.
    ee_element, lock_element : str
        How the error messages name the end-effector and lock options.

    Returns
    -------
    dict
        The model document (TOML shape); joint limits of the chain go to ``limits``
        (``joint_torque`` from the efforts, ``joint_position`` from lower/upper when
        every chain joint has them) and the velocity limits to the joints' ``velocity_limit``.

    Raises
    ------
    ModelFileError
        Naming the file and the element: missing link, cycle, refused joint type, movable
        joint off the chain, more than :data:`MAX_JOINTS` chain joints, unknown end-effector
        link or locked joint, a massless base.
    """
    p = tree.path
    lock = dict(lock or {})
    root = _check_tree(tree)
    by_name = {j.name: j for j in tree.joints}
    def lock_field(name):  # "--lock NAME" on the command line, "lock.NAME" in a model file
        return f"{lock_element} {name}" if lock_element.startswith("-") else f"{lock_element}.{name}"

    for name, value in lock.items():
        if name not in by_name:
            raise ModelFileError(p, lock_field(name), value, f"no joint with this name in {Path(p).name}")
        j = by_name[name]
        if j.type == "fixed" or (j.type in _REFUSED and value != 0.0):
            raise ModelFileError(p, lock_field(name), value, f"a {j.type} joint can only be locked at 0"
                                 if j.type in _REFUSED else "the joint is fixed already")
    children: dict[str, list[_Joint]] = {}
    for j in tree.joints:
        children.setdefault(j.parent, []).append(j)

    def movable(j: _Joint) -> bool:
        return j.name not in lock and j.type != "fixed"

    # the end-effector link and the chain root -> EE
    parent_joint = {j.child: j for j in tree.joints}

    def path_to(link: str) -> list[_Joint]:
        out = []
        while link in parent_joint:
            out.append(parent_joint[link])
            link = parent_joint[link].parent
        return out[::-1]

    if end_effector is None:
        leaves = [name for name in tree.links if name not in children]
        n_movable = sum(movable(j) for j in tree.joints)
        full = [leaf for leaf in leaves if sum(movable(j) for j in path_to(leaf)) == n_movable]
        if n_movable == 0:  # a bare multirotor (rotors, sensors as fixed links): E on the base
            end_effector = root
        elif len(leaves) == 1 or len(full) == 1:
            end_effector = leaves[0] if len(leaves) == 1 else full[0]
        else:
            raise ModelFileError(p, ee_element, None, f"the tree has several leaves {full or leaves}: choose the "
                                 "end-effector link")
    elif end_effector not in tree.links:
        raise ModelFileError(p, ee_element, end_effector, f"unknown end-effector link (links: {sorted(tree.links)})")
    chain = path_to(end_effector)
    on_chain = {j.name for j in chain}
    for j in chain:
        if j.name in lock:
            continue
        if j.type in _REFUSED:
            raise ModelFileError(p, f"joint[{j.name}].type", j.type, f"{j.type} joints are not supported; lock it "
                                 f"({lock_element} {j.name}=0)")
        if j.mimic:
            raise ModelFileError(p, f"joint[{j.name}].mimic", j.name, "mimic joints are not supported; lock it "
                                 f"({lock_element} {j.name}=VALUE)")
        if j.type not in _MOVABLE and j.type != "fixed":
            raise ModelFileError(p, f"joint[{j.name}].type", j.type, "unknown joint type")
    q_joints = [j for j in chain if movable(j)]
    if len(q_joints) > MAX_JOINTS:
        raise ModelFileError(p, "robot", tree.name, f"the chain {root} -> {end_effector} has {len(q_joints)} movable "
                             f"joints {[j.name for j in q_joints]}; at most {MAX_JOINTS} are supported (lock some)")

    # every link to its body (0 = base, k = child of the k-th chain joint) and its placement in it
    body_name = {0: "base"}
    body_of = {root: 0}
    placement = {root: np.eye(4)}
    chain_joint_origin = {}
    stack = [root]
    while stack:
        link = stack.pop()
        for j in reversed(children.get(link, [])):
            if movable(j) and j.name in on_chain:
                k = len(chain_joint_origin) + 1
                chain_joint_origin[j.name] = placement[link] @ j.origin
                body_of[j.child] = k
                body_name[k] = j.child
                placement[j.child] = np.eye(4)
            elif movable(j):
                what = "mimic joint" if j.mimic else f"{j.type} joint"
                raise ModelFileError(p, f"joint[{j.name}]", j.name, f"{what} on a branch off the chain {root} -> "
                                     f"{end_effector}: lock it ({lock_element} {j.name}=VALUE) or choose another end effector")
            else:
                value = lock.get(j.name, 0.0)
                body_of[j.child] = body_of[link]
                placement[j.child] = placement[link] @ j.origin @ _motion(j.type, j.axis, value)
            stack.append(j.child)
    if any(body_name[k] == "base" for k in body_name if k):
        raise ModelFileError(p, "link[base]", "base", "a chain link named 'base' clashes with the floating base's name")

    parts: dict[int, list[_Inertial]] = {k: [] for k in body_name}
    for link, k in body_of.items():
        parts[k].append(tree.links[link].moved(placement[link]))
    bodies = {k: _lump(v) for k, v in parts.items()}
    if not bodies[0].mass > 0.0:
        raise ModelFileError(p, f"link[{root}].inertial", root, "the root link (the floating base), with what is fixed "
                             "to it, has no mass")

    def six(I):
        return [float(I[0, 0]), float(I[1, 1]), float(I[2, 2]), float(I[0, 1]), float(I[0, 2]), float(I[1, 2])]

    def xyz_rpy(T):
        return [float(x) for x in T[:3, 3]], [float(x) for x in matrix_to_rpy(T[:3, :3])]

    b = bodies[0]
    doc = {"base": {"mass": b.mass, "com": [float(x) for x in b.com], "inertia": six(b.inertia)}, "joint": [], "link": []}
    for k, j in enumerate(q_joints, start=1):
        xyz, rpy = xyz_rpy(chain_joint_origin[j.name])
        jt = {"name": j.name, "type": _MOVABLE[j.type], "parent": body_name[body_of[j.parent]], "child": j.child,
              "origin_xyz": xyz, "origin_rpy": rpy, "axis": [float(a) for a in j.axis]}
        if j.limit is not None and j.limit[3] is not None and j.limit[3] > 0.0:
            jt["velocity_limit"] = j.limit[3]
        doc["joint"].append(jt)
        bk = bodies[k]
        doc["link"].append({"name": j.child, "mass": bk.mass, "com": [float(x) for x in bk.com], "inertia": six(bk.inertia)})
    xyz, rpy = xyz_rpy(placement[end_effector])
    doc["end_effector"] = {"parent": body_name[body_of[end_effector]], "origin_xyz": xyz, "origin_rpy": rpy}
    limits = {}
    efforts = [j.limit[2] if j.limit else None for j in q_joints]
    if q_joints and all(e is not None and e > 0.0 for e in efforts):
        limits["joint_torque"] = efforts
    bounds = [(j.limit[0], j.limit[1]) if j.limit and j.type != "continuous" else (None, None) for j in q_joints]
    if q_joints and all(lo is not None and hi is not None and lo < hi for lo, hi in bounds):
        limits["joint_position"] = [list(b) for b in bounds]
    if limits:
        doc["limits"] = limits
    return doc


def urdf_document(path, *, name: str | None = None, end_effector: str | None = None,
                  lock: dict | None = None) -> tuple[dict, list[UrdfTree]]:
    """The model document of a URDF file on its own (``python -m derive ROBOT.urdf``), and the tree it came from."""
    tree = read_urdf(path)
    doc = {"name": name or default_model_name(tree.name)}
    doc.update(reduce_tree(tree, end_effector=end_effector, lock=lock))
    return doc, [tree]


# --------------------------------------------------------------------------- model files that refer to URDF

#: Sections of a model file with ``urdf = ...`` that are the project's own and kept as written.
_KEPT = ("name", "environment", "scenario", "gains", "limits", "controller", "actuator", "rotor")
_EE_URDF_KEYS = {"link", "origin_xyz", "origin_rpy"}
_ARM_KEYS = {"urdf", "mount_xyz", "mount_rpy"}


def _ee_table(p, data) -> tuple[str | None, np.ndarray | None]:
    """``[end_effector] link = ..., origin_xyz/rpy = ...`` of a URDF model file: the link and an offset from it (None: none)."""
    ee = data.get("end_effector", {})
    if not isinstance(ee, dict):
        raise ModelFileError(p, "end_effector", ee, "expected a table")
    bad = sorted(set(ee) - _EE_URDF_KEYS)
    if bad:
        raise ModelFileError(p, f"end_effector.{bad[0]}", ee[bad[0]], f"unknown key for a URDF model (allowed: "
                             f"{', '.join(sorted(_EE_URDF_KEYS))}; 'link' names a URDF link)")
    link = ee.get("link")
    if link is not None and not isinstance(link, str):
        raise ModelFileError(p, "end_effector.link", link, "expected a link name")
    if "origin_xyz" not in ee and "origin_rpy" not in ee:
        return link, None
    xyz = _vec3(p, "end_effector.origin_xyz", ee.get("origin_xyz", [0.0, 0.0, 0.0]))
    rpy = _vec3(p, "end_effector.origin_rpy", ee.get("origin_rpy", [0.0, 0.0, 0.0]))
    return link, _transform(xyz, rpy)


def _vec3(p, element, v) -> list[float]:
    if not isinstance(v, list) or len(v) != 3:
        raise ModelFileError(p, element, v, "expected 3 numbers")
    return [_float(p, element, x) for x in v]


def _lock_table(p, data) -> dict:
    lock = data.get("lock", {})
    if not isinstance(lock, dict):
        raise ModelFileError(p, "lock", lock, "expected a table of joint = value (rad or m)")
    return {k: _float(p, f"lock.{k}", v) for k, v in lock.items()}


def _resolve(p, rel, element) -> Path:
    if not isinstance(rel, str) or not rel:
        raise ModelFileError(p, element, rel, "expected the path of a URDF file, relative to this model file")
    target = (Path(p).parent / rel)
    if not target.is_file():
        raise ModelFileError(p, element, rel, f"no such file: {target}")
    return target


def _frame_in_base(p, tree: UrdfTree, link: str, lock: dict, element: str) -> np.ndarray:
    """The 4x4 placement of ``link``'s frame in the root link's frame B; the link must be rigidly attached
    to the root (fixed or locked joints only), as a rotor is."""
    if link not in tree.links:
        raise ModelFileError(p, element, link, f"unknown link (links: {sorted(tree.links)})")
    parent_joint = {j.child: j for j in tree.joints}
    T = np.eye(4)
    here = link
    while here in parent_joint:
        j = parent_joint[here]
        if j.type != "fixed" and j.name not in lock:
            raise ModelFileError(p, element, link, f"the link moves with joint {j.name!r} ({j.type}): a rotor link "
                                 "must be fixed to the base")
        T = j.origin @ _motion(j.type, j.axis, lock.get(j.name, 0.0)) @ T
        here = j.parent
    return T


def _rotor_tables(p, rotors, tree: UrdfTree, lock: dict) -> list:
    """``[[rotor]]`` tables with ``link = "..."``: position = that link's origin in B, axis = its z axis
    (unless the table gives one); the other keys as written."""
    if not isinstance(rotors, list):
        return rotors  # the specification refuses it with its own message
    out = []
    for i, r in enumerate(rotors):
        if isinstance(r, dict) and "link" in r:
            element = f"rotor[{i}].link"
            if not isinstance(r["link"], str):
                raise ModelFileError(p, element, r["link"], "expected a link name")
            if "position" in r:
                raise ModelFileError(p, f"rotor[{i}].position", r["position"], "give either link or position")
            T = _frame_in_base(p, tree, r["link"], lock, element)
            r = {k: v for k, v in r.items() if k != "link"}
            r["position"] = [float(x) for x in T[:3, 3]]
            r.setdefault("axis", [float(x) for x in T[:3, 2]])
        out.append(r)
    return out


def expand_document(data: dict, *, source: str | Path) -> tuple[dict, list[UrdfTree]]:
    """A model document with ``urdf = ...`` or ``[arm]`` expanded into base + chain.

    ``urdf = "robot.urdf"``: the whole vehicle from the URDF (root link = base);
    ``[arm] urdf = ..., mount_xyz = ..., mount_rpy = ...``: the TOML ``[base]``
    (``mass``, ``inertia``, ``com``) with the arm's root link fixed to it at the mount.
    ``[base] coordinates`` is kept either way (beside ``urdf = ...`` a ``[base]`` may hold only it).
    Either way ``[end_effector] link = ...`` (+ optional ``origin_xyz``/``origin_rpy``
    from that link) chooses the end effector, ``[lock]`` freezes joints, and the project's
    own sections (``[scenario]``, ``[gains]``, ``[limits]``, ...) are kept; a ``[limits]``
    key written in the file wins over the URDF's.
    """
    p = str(source)
    has_urdf, has_arm = "urdf" in data, "arm" in data
    if has_urdf and has_arm:
        raise ModelFileError(p, "arm", data["arm"], "give either urdf = ... (the whole vehicle) or [arm] (mounted on [base])")
    ee_link, ee_offset = _ee_table(p, data)
    lock = _lock_table(p, data)
    coordinates = None  # [base] coordinates: the plant's base coordinates, kept through the reduction
    if has_urdf:
        base_t = data.get("base")
        if isinstance(base_t, dict) and base_t and set(base_t) == {"coordinates"}:
            coordinates = base_t["coordinates"]
            data = {k: x for k, x in data.items() if k != "base"}
        for key in ("base", "joint", "link"):
            if key in data:
                raise ModelFileError(p, key, "...", "the URDF describes the vehicle: no [base], [[joint]] or [[link]] "
                                     "beside urdf = ... (use [arm] to mount an arm URDF on a [base])")
        tree = read_urdf(_resolve(p, data["urdf"], "urdf"))
    else:
        arm = data["arm"]
        if not isinstance(arm, dict):
            raise ModelFileError(p, "arm", arm, "expected a table with urdf, mount_xyz, mount_rpy")
        bad = sorted(set(arm) - _ARM_KEYS)
        if bad:
            raise ModelFileError(p, f"arm.{bad[0]}", arm[bad[0]], f"unknown key (allowed: {', '.join(sorted(_ARM_KEYS))})")
        for key in ("joint", "link"):
            if key in data:
                raise ModelFileError(p, key, "...", "the arm comes from [arm] urdf: no [[joint]] or [[link]] beside it")
        if "base" not in data:
            raise ModelFileError(p, "base", None, "[arm] mounts an arm URDF on a [base]: the [base] table is missing")
        base_spec = parse_model_spec({"base": data["base"], "end_effector": {"parent": "base"}}, source=p).base
        coordinates = data["base"].get("coordinates")
        arm_tree = read_urdf(_resolve(p, arm["urdf"], "arm.urdf"))
        mount = _transform(_vec3(p, "arm.mount_xyz", arm.get("mount_xyz", [0.0, 0.0, 0.0])),
                           _vec3(p, "arm.mount_rpy", arm.get("mount_rpy", [0.0, 0.0, 0.0])))
        arm_root = _check_tree(arm_tree)
        base_link = "base" if "base" not in arm_tree.links else "amv_base"
        links = {base_link: _Inertial(base_spec.mass, np.asarray(base_spec.com, dtype=float), inertia_matrix(base_spec.inertia))}
        links.update(arm_tree.links)
        joints = [_Joint("mount", "fixed", base_link, arm_root, mount, np.array([1.0, 0.0, 0.0]), None, False)]
        joints += arm_tree.joints
        tree = UrdfTree(arm_tree.path, arm_tree.name, links, joints, arm_tree.sha256)
    element = "end_effector.link"
    doc = reduce_tree(tree, end_effector=ee_link, lock=lock, ee_element=element, lock_element="lock")
    if coordinates is not None:
        doc["base"]["coordinates"] = coordinates
    if ee_offset is not None:
        ee = doc["end_effector"]
        T = _transform(ee["origin_xyz"], ee["origin_rpy"]) @ ee_offset
        ee["origin_xyz"] = [float(x) for x in T[:3, 3]]
        ee["origin_rpy"] = [float(x) for x in matrix_to_rpy(T[:3, :3])]
    for key in _KEPT:
        if key not in data:
            continue
        if key == "limits" and isinstance(data[key], dict):
            doc["limits"] = {**doc.get("limits", {}), **data[key]}
        elif key == "rotor":  # rotors may be placed by URDF links (link = "rotor_0")
            doc["rotor"] = _rotor_tables(p, data["rotor"], tree, lock)
        else:
            doc[key] = data[key]
    return doc, [tree]


def _text(doc: dict, sources: list[UrdfTree], origin: str) -> str:
    import tomli_w

    head = [f"# Model resolved by derive from {origin}; generated, do not edit."]
    head += [f"# URDF {Path(t.path).name} sha256 {t.sha256}" for t in sources]
    return "\n".join(head) + "\n\n" + tomli_w.dumps(doc)


def load_source(path: str | Path, *, name: str | None = None, end_effector: str | None = None,
                lock: dict | None = None) -> tuple[ModelSpec, str | None]:
    """The model of a ``.urdf`` file or a model TOML file (with or without URDF references).

    Parameters
    ----------
    path : str or Path
    name, end_effector, lock
        Only for a ``.urdf`` file (the ``--name``, ``--end-effector`` and ``--lock`` options).

    Returns
    -------
    spec : ModelSpec
        ``spec.source`` is ``path``; for a URDF model ``spec.sha256`` is the sha256 of ``text``.
    text : str or None
        The resolved model as TOML (what derive writes as ``model.toml``), or None for a
        plain model file (derive copies it).

    Raises
    ------
    ModelFileError
    """
    path = Path(path)
    if path.suffix.lower() == ".urdf":
        doc, trees = urdf_document(path, name=name, end_effector=end_effector, lock=lock)
        origin = path.name
    else:
        if name is not None or end_effector is not None or lock:
            raise ModelFileError(path, "--name/--end-effector/--lock", str(path), "these options are for a .urdf file; "
                                 "a model file sets name, [end_effector] link and [lock] itself")
        try:
            data = tomllib.loads(read_input(path, field="<file>").decode("utf-8"))
        except InputFileError as exc:
            raise ModelFileError(path, "<file>", str(path), exc.problem) from None
        except OSError as exc:
            raise ModelFileError(path, "<file>", str(path), f"cannot read: {exc.strerror}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError) as exc:
            raise ModelFileError(path, "<toml>", path.name, f"not valid TOML: {exc}") from None
        if not any(k in data for k in URDF_KEYS):
            return load_model_spec(path), None
        doc, trees = expand_document(data, source=path)
        doc.setdefault("name", default_model_name(path.stem))
        origin = path.name
    text = _text(doc, trees, origin)
    spec = parse_model_spec(tomllib.loads(text), source=path, sha256=hashlib.sha256(text.encode()).hexdigest())
    return spec, text
