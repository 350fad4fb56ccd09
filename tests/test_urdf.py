"""Models derived from URDF (derive/urdf.py) against Pinocchio's own URDF parser.

For Borinot, hextilt and the iris quadrotor (``python -m derive ROBOT.urdf``) and two arms mounted
under a TOML base (``[arm] urdf = ...``: Kinova Jaco2 with continuous joints and
fixed finger branches; Panda with its wrist and fingers locked), the derived model
is compared at seeded random states with ``pinocchio.buildModelFromXML`` (root
joint PX PY PZ RZ RY RX, so Pinocchio's configuration is ``chi``; continuous joints
as ``cos, sin``; locks by ``buildReducedModel``): inertia matrix, bias
``B dchi + g``, gravity, forward dynamics, end-effector pose and the generalized
force of eq. (9). Tolerance: norm-relative 1e-9.

Then the reader's semantics (fixed frames as end effectors, merged branches, limits)
and its refusals: exit 2, one line naming the file and the element, nothing written.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import pinocchio_ref as ref
from amv_codegen.spec.model import ModelSpec, load_model_spec

REPO_ROOT = ref.REPO_ROOT
RTOL = 1e-9
N_STATES = 30
ERD = ref.example_robot_data_dir()
BORINOT = ERD / "borinot_description" / "urdf" / "borinot_flying_arm_2.urdf"
HEXTILT = ERD / "hextilt_description" / "urdf" / "hextilt_flying_arm_5.urdf"
JACO = ERD / "kinova_description" / "robots" / "kinova.urdf"
PANDA = ERD / "panda_description" / "urdf" / "panda.urdf"
IRIS = ERD / "iris_description" / "robots" / "iris_simple.urdf"

#: A multirotor base for the mounted arms, its CoM off frame B (m, kg, kg m^2).
BASE = {"mass": 2.3, "com": [0.004, -0.003, 0.02], "inertia": [0.03, 0.032, 0.05, 0.001, -0.0005, 0.0002]}
#: The mounted arms: TOML [arm] (the URDF copied beside the TOML), [end_effector] link, [lock].
MOUNTED = {
    "jaco": dict(urdf=JACO, mount_xyz=[0.01, 0.0, -0.08], mount_rpy=[np.pi, 0.0, 0.3], ee="j2s6s200_end_effector", lock={}),
    "panda": dict(urdf=PANDA, mount_xyz=[0.0, 0.02, -0.06], mount_rpy=[np.pi, 0.1, 0.0], ee="panda_hand_tcp",
                  lock={"panda_joint7": 0.4, "panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02}),
}


@dataclass
class UrdfCase:
    """A derived model (CasADi backend) and Pinocchio's model of the same URDF."""

    name: str
    spec: ModelSpec
    model: object
    pin_model: pin.Model
    fid: int

    def states(self, seed: int, n: int = N_STATES):
        rng = np.random.default_rng(seed)
        return [ref.random_state(rng, self.spec) for _ in range(n)]

    def q(self, chi):
        return ref.q_of_chi(self.pin_model, chi)


def _derive(args, out: Path) -> Path:
    subprocess.run([sys.executable, "-m", "derive", *map(str, args), "--out", str(out), "--quiet"], check=True, cwd=REPO_ROOT)
    (target,) = [p for p in out.iterdir() if not p.name.startswith(".")]
    return target


def _toml_value(v) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, dict):
        return "{ " + ", ".join(f'{k} = {_toml_value(x)}' for k, x in v.items()) + " }"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v))


def mounted_toml(directory: Path, name: str) -> Path:
    """Write ``directory/<name>.toml`` mounting ``MOUNTED[name]`` under :data:`BASE` (the URDF copied beside it)."""
    m = MOUNTED[name]
    shutil.copyfile(m["urdf"], directory / m["urdf"].name)
    lines = [f'name = "{name}_mounted"', "[base]"] + [f"{k} = {_toml_value(v)}" for k, v in BASE.items()]
    lines += ["[arm]", f'urdf = "{m["urdf"].name}"', f"mount_xyz = {_toml_value(m['mount_xyz'])}",
              f"mount_rpy = {_toml_value(m['mount_rpy'])}", "[end_effector]", f'link = "{m["ee"]}"']
    if m["lock"]:
        lines += ["[lock]"] + [f'{k} = {v!r}' for k, v in m["lock"].items()]
    path = directory / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module", params=["borinot", "hextilt", "jaco", "panda", "iris"])
def urdf_case(request, tmp_path_factory) -> UrdfCase:
    from amv_codegen.runtime.model import load_model

    name = request.param
    tmp = tmp_path_factory.mktemp(f"urdf_{name}")
    if name in MOUNTED:
        m = MOUNTED[name]
        target = _derive([mounted_toml(tmp, name)], tmp / "out")
        xml = ref.mounted_urdf(m["urdf"], mass=BASE["mass"], com=BASE["com"], inertia=BASE["inertia"],
                               mount_xyz=m["mount_xyz"], mount_rpy=m["mount_rpy"])
        pin_model, fid = ref.build_pinocchio_model_from_urdf(xml, ee_link=m["ee"], lock=m["lock"])
    else:
        urdf, ee = {"borinot": (BORINOT, "flying_arm_2__ee"), "hextilt": (HEXTILT, "flying_arm_5__gripper"),
                    "iris": (IRIS, "iris__base_link")}[name]  # iris: a quadrotor, rotors and IMU as fixed links
        target = _derive([urdf], tmp / "out")
        pin_model, fid = ref.build_pinocchio_model_from_urdf(urdf, ee_link=ee)
    model = load_model(target, backend="casadi")
    spec = load_model_spec(target / "model.toml")
    assert pin_model.nv == spec.nq
    return UrdfCase(name, spec, model, pin_model, fid)


def _close(actual, desired, what):
    ref.assert_close(actual, desired, RTOL, what)


def _nonsymmetric_mass_matrix(case, q):
    data = case.pin_model.createData()
    M = pin.crba(case.pin_model, data, q)
    return np.triu(M) + np.triu(M, 1).T


def test_urdf_mass_matrix_matches_pinocchio(urdf_case):
    c = urdf_case
    for chi, _ in c.states(seed=201):
        _close(c.model.mass_matrix(chi), _nonsymmetric_mass_matrix(c, c.q(chi)), f"{c.name}: A(chi) vs crba")


def test_urdf_bias_and_gravity_match_pinocchio(urdf_case):
    c = urdf_case
    data = c.pin_model.createData()
    for chi, dchi in c.states(seed=202):
        q = c.q(chi)
        _close(c.model.bias(chi, dchi), pin.rnea(c.pin_model, data, q, dchi, np.zeros_like(dchi)), f"{c.name}: B dchi + g vs rnea")
        _close(c.model.gravity(chi), pin.computeGeneralizedGravity(c.pin_model, data, q), f"{c.name}: g vs computeGeneralizedGravity")


def _generalized_force(c, q, thrust, nu, tau):
    """``J_B^T [f_b; nu_b] + [0; tau]``, ``J_B`` the body (LOCAL) Jacobian of the root joint (frame B)."""
    data = c.pin_model.createData()
    pin.computeJointJacobians(c.pin_model, data, q)
    JB = pin.getJointJacobian(c.pin_model, data, 1, pin.ReferenceFrame.LOCAL)
    u = JB.T @ np.concatenate([[0.0, 0.0, thrust], nu])
    u[6:] += tau
    return u


def test_urdf_generalized_force_and_forward_dynamics_match_pinocchio(urdf_case):
    c = urdf_case
    rng = np.random.default_rng(203)
    n = c.spec.n_joints
    data = c.pin_model.createData()
    for chi, dchi in c.states(seed=203):
        q = c.q(chi)
        thrust, nu, tau = rng.uniform(0.0, 40.0), rng.normal(size=3), rng.normal(size=n)
        u = _generalized_force(c, q, thrust, nu, tau)
        _close(c.model.generalized_force(chi, thrust, nu, tau), u, f"{c.name}: generalized force (eq. 9)")
        _close(c.model.forward_dynamics(chi, dchi, u), pin.aba(c.pin_model, data, q, dchi, u), f"{c.name}: forward dynamics vs aba")


def test_urdf_end_effector_pose_matches_pinocchio(urdf_case):
    c = urdf_case
    data = c.pin_model.createData()
    for chi, _ in c.states(seed=204):
        pin.framesForwardKinematics(c.pin_model, data, c.q(chi))
        p_e, R_e = c.model.ee_pose(chi)
        _close(p_e, data.oMf[c.fid].translation, f"{c.name}: EE position")
        _close(R_e, data.oMf[c.fid].rotation, f"{c.name}: EE rotation")


def test_urdf_totals_and_limits(urdf_case):
    """Total mass is the URDF's (the locked and merged links included); the chain's limits reach [limits]."""
    c = urdf_case
    np.testing.assert_allclose(c.spec.total_mass, sum(i.mass for i in c.pin_model.inertias), rtol=1e-12)
    assert c.spec.n_joints == c.pin_model.nv - 6
    lim = c.spec.extra.get("limits", {})
    if c.name == "borinot":
        assert lim["joint_torque"] == [2.5, 2.5]
        assert lim["joint_position"] == [[-1.6707963267948966, 1.6707963267948966]] * 2
        assert [j.velocity_limit for j in c.spec.joints] == [10000.0, 10000.0]
    if c.name == "jaco":  # continuous joints have no position range, so no joint_position limit at all
        assert "joint_position" not in lim and len(lim["joint_torque"]) == 6


# --------------------------------------------------------------------------- reader semantics


def test_borinot_base_com_is_the_urdf_one():
    from derive.urdf import load_source

    spec, text = load_source(BORINOT)
    assert spec.base.com == (0.0, 0.00244, 0.0202)
    assert spec.base.mass == 2.647
    assert spec.end_effector.parent == "flying_arm_2__link2"
    assert "sha256" in text.splitlines()[1]


def test_hextilt_fixed_arm_base_is_merged_into_the_base():
    from derive.urdf import load_source

    spec, _ = load_source(HEXTILT)
    assert spec.n_joints == 5
    assert spec.base.mass == pytest.approx(1.0194 + 0.27973, rel=1e-15)


def test_any_fixed_frame_can_be_the_end_effector(tmp_path):
    """A finger tip of Jaco (a fixed branch) as end effector: its pose is Pinocchio's frame pose."""
    from derive.urdf import load_source

    from amv_codegen.spec.model import rpy_to_matrix

    spec, _ = load_source(JACO, end_effector="j2s6s200_link_finger_tip_1")
    assert spec.end_effector.parent == "j2s6s200_link_6"
    pm, fid = ref.build_pinocchio_model_from_urdf(JACO, ee_link="j2s6s200_link_finger_tip_1")
    data = pm.createData()
    pin.framesForwardKinematics(pm, data, pin.neutral(pm))
    # at q = 0 the tip's placement in link 6 is the composition the reader baked
    j6 = pm.getJointId("j2s6s200_joint_6")
    M = data.oMi[j6].inverse() * data.oMf[fid]
    np.testing.assert_allclose(spec.end_effector.origin_xyz, M.translation, atol=1e-15)
    np.testing.assert_allclose(rpy_to_matrix(spec.end_effector.origin_rpy), M.rotation, atol=1e-14)


def test_default_end_effector_with_several_leaves_names_the_candidates():
    from derive.urdf import load_source

    from amv_codegen.spec.model import ModelFileError

    with pytest.raises(ModelFileError, match="several leaves") as err:
        load_source(JACO)
    assert "j2s6s200_link_finger_tip_1" in str(err.value) and "j2s6s200_end_effector" in str(err.value)


# --------------------------------------------------------------------------- refusals

GOOD_LINK = '<link name="{0}"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>'


def _robot(body: str) -> str:
    return f'<?xml version="1.0"?>\n<robot name="r">{body}</robot>\n'


def _joint(name, jtype, parent, child, extra=""):
    return f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/><child link="{child}"/><axis xyz="0 1 0"/>' \
           f'<limit lower="-1" upper="1" effort="1" velocity="1"/>{extra}</joint>'


CHAIN = GOOD_LINK.format("b") + GOOD_LINK.format("l1") + _joint("j1", "revolute", "b", "l1")

BAD_URDF = {
    "malformed_xml": ('<robot name="r"><link name="b"', [], "<xml>", "malformed XML"),
    "missing_link": (_robot(CHAIN + _joint("j2", "revolute", "l1", "ghost")), [], "joint[j2].child", "missing link"),
    "cycle": (_robot(CHAIN + GOOD_LINK.format("l2") + _joint("j2", "revolute", "l1", "l2") + _joint("j3", "revolute", "l2", "l1")),
              [], "joint[j3].child", "cycle"),
    "non_physical_inertia": (_robot(CHAIN + '<link name="l2"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.05" '
                                    'ixy="0" ixz="0" iyz="0"/></inertial></link>' + _joint("j2", "revolute", "l1", "l2")),
                             [], "link[l2].inertial.inertia", "triangle inequality"),
    "unknown_end_effector": (_robot(CHAIN), ["--end-effector", "nowhere"], "--end-effector", "unknown end-effector link"),
    "too_many_joints": (_robot(GOOD_LINK.format("b") + "".join(GOOD_LINK.format(f"l{i}") + _joint(f"j{i}", "revolute", "b" if i == 1 else f"l{i - 1}", f"l{i}")
                                                             for i in range(1, 9))), [], "robot", "8 movable joints"),
    "planar": (_robot(CHAIN + GOOD_LINK.format("l2") + _joint("j2", "planar", "l1", "l2")), [], "joint[j2].type", "planar"),
    "mimic": (_robot(CHAIN + GOOD_LINK.format("l2") + _joint("j2", "revolute", "l1", "l2", '<mimic joint="j1"/>')), [],
              "joint[j2].mimic", "mimic"),
    "movable_branch": (_robot(CHAIN + GOOD_LINK.format("l2") + GOOD_LINK.format("f") + _joint("j2", "revolute", "l1", "l2")
                              + _joint("jf", "prismatic", "l1", "f")), ["--end-effector", "l2"], "joint[jf]", "branch off the chain"),
    "unknown_lock": (_robot(CHAIN), ["--lock", "nope=0.1"], "--lock nope", "no joint with this name"),
}


@pytest.mark.parametrize("case", list(BAD_URDF), ids=list(BAD_URDF))
def test_bad_urdf_exits_2_with_one_line_naming_file_and_element(case, tmp_path):
    text, args, element, why = BAD_URDF[case]
    urdf = tmp_path / "robot.urdf"
    urdf.write_text(text)
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "derive", str(urdf), "--out", str(out), *args], capture_output=True, text=True, cwd=REPO_ROOT)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert str(urdf) in lines[0] and f"'{element}'" in lines[0] and why in lines[0], lines[0]
    assert not out.exists()


def test_locked_branch_and_mimic_joints_are_merged(tmp_path):
    """The refusals of a movable branch and of a mimic joint are lifted by locking them."""
    from derive.urdf import load_source

    urdf = tmp_path / "robot.urdf"
    urdf.write_text(BAD_URDF["movable_branch"][0])
    spec, _ = load_source(urdf, end_effector="l2", lock={"jf": 0.05})
    assert [j.name for j in spec.joints] == ["j1", "j2"]
    assert spec.links[0].mass == 2.0  # l1 with the locked finger f
    urdf.write_text(BAD_URDF["mimic"][0])
    spec, _ = load_source(urdf, lock={"j2": 0.3})
    assert [j.name for j in spec.joints] == ["j1"] and spec.links[0].mass == 2.0


def test_runtime_refuses_a_model_file_that_refers_to_a_urdf(tmp_path):
    """Only derive reads URDF: the specification layer names the key and says to derive first."""
    from amv_codegen.spec.model import ModelFileError

    toml = tmp_path / "m.toml"
    toml.write_text('urdf = "robot.urdf"\n')
    with pytest.raises(ModelFileError, match="only derive reads"):
        load_model_spec(toml)


# --------------------------------------------------------------------------- the bundled Borinot


BORINOT_TOML = REPO_ROOT / "src" / "amv_codegen" / "models" / "borinot.toml"


def test_bundled_borinot_is_the_copied_urdf_with_its_base_com():
    """generated/borinot/model.toml is the resolved URDF (its sha256 recorded), base CoM off B as in the URDF."""
    import hashlib

    bundled = REPO_ROOT / "src" / "amv_codegen" / "models" / "borinot" / "borinot_flying_arm_2.urdf"
    assert bundled.read_bytes() == BORINOT.read_bytes()
    spec = load_model_spec(REPO_ROOT / "generated" / "borinot" / "model.toml")
    assert spec.base.com == (0.0, 0.00244, 0.0202)
    assert hashlib.sha256(bundled.read_bytes()).hexdigest() in (REPO_ROOT / "generated" / "borinot" / "model.toml").read_text()
    assert (bundled.parent / "LICENSE").read_text().startswith("BSD 3-Clause License")


def test_bundled_borinot_flies_its_scenario_to_the_target():
    """The 60 s reach of 0.5 m with its own gains, in C on its rotors: converged, under 1 cm after 40 s, attitude within 1 mrad."""
    from amv_codegen import sim
    from amv_codegen.runtime.model import load_model

    model = load_model(REPO_ROOT / "generated" / "borinot")
    res = sim.run(model=model)  # on its six rotors (the default for a model with [[rotor]] tables)
    assert res.status == "ok" and model.rotor_count == 6 and res.rotor_thrust.shape == (len(res.t), 6)
    assert res.rotor_thrust.min() >= 0.0 and res.rotor_thrust.max() <= 10.0
    assert np.linalg.norm(res.ee_pos_err[0]) == pytest.approx(0.5, abs=1e-3)
    s = res.summary()
    assert s["converged"] and s["time_below_1cm_s"] < 40.0
    assert s["final_ee_pos_err_norm_m"] < 2e-3 and max(abs(x) for x in s["final_ee_euler_err_rad"]) < 1e-3


def test_model_file_end_effector_offset_composes_after_the_urdf_link():
    """[end_effector] link + origin_rpy: E = (the link's frame) * offset, the same link frame the plain URDF gives."""
    from derive.urdf import load_source

    from amv_codegen.spec.model import rpy_to_matrix

    plain, _ = load_source(BORINOT)
    bundled, _ = load_source(BORINOT_TOML)
    assert bundled.end_effector.parent == plain.end_effector.parent
    np.testing.assert_allclose(bundled.end_effector.origin_xyz, plain.end_effector.origin_xyz, atol=1e-16)
    offset = rpy_to_matrix([np.pi / 2, 0.0, -np.pi / 2])
    np.testing.assert_allclose(rpy_to_matrix(bundled.end_effector.origin_rpy),
                               rpy_to_matrix(plain.end_effector.origin_rpy) @ offset, atol=1e-15)


BAD_TOML = {
    "missing_urdf": ('urdf = "nowhere.urdf"\n', "'urdf'", "no such file"),
    "urdf_and_base": ('urdf = "robot.urdf"\n[base]\nmass = 1.0\ninertia = [0.1, 0.1, 0.1]\n', "'base'", "the URDF describes the vehicle"),
    "arm_without_base": ('[arm]\nurdf = "robot.urdf"\n', "'base'", "the [base] table is missing"),
    "arm_unknown_key": ('[base]\nmass = 1.0\ninertia = [0.1, 0.1, 0.1]\n[arm]\nurdf = "robot.urdf"\nmount = 1\n', "'arm.mount'", "unknown key"),
    "bad_base_com": ('[base]\nmass = 1.0\ninertia = [0.1, 0.1, 0.1]\ncom = [0.0, 0.0]\n[arm]\nurdf = "robot.urdf"\n', "'base.com'", "3"),
    "unknown_ee_link": ('urdf = "robot.urdf"\n[end_effector]\nlink = "nowhere"\n', "'end_effector.link'", "unknown end-effector link"),
    "unknown_lock": ('urdf = "robot.urdf"\n[lock]\nghost = 0.1\n', "'lock.ghost'", "no joint with this name"),
}


@pytest.mark.parametrize("case", list(BAD_TOML), ids=list(BAD_TOML))
def test_bad_urdf_reference_in_a_model_file_exits_2_naming_the_field(case, tmp_path):
    text, field, why = BAD_TOML[case]
    (tmp_path / "robot.urdf").write_text(_robot(CHAIN))
    toml = tmp_path / "m.toml"
    toml.write_text(text)
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "derive", str(toml), "--out", str(out)], capture_output=True, text=True, cwd=REPO_ROOT)
    assert r.returncode == 2, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert field in line and why in line, line
    assert not out.exists()


def test_massless_links_inside_the_chain_are_kept_and_a_massless_tip_is_refused(tmp_path):
    """A link without <inertial> between two joints is a massless link; a joint that moves only massless links is refused."""
    from derive.urdf import load_source

    from amv_codegen.spec.model import ModelFileError

    urdf = tmp_path / "robot.urdf"
    urdf.write_text(_robot(GOOD_LINK.format("b") + '<link name="l1"/>' + GOOD_LINK.format("l2")
                           + _joint("j1", "revolute", "b", "l1") + _joint("j2", "revolute", "l1", "l2")))
    spec, _ = load_source(urdf)
    assert [l.mass for l in spec.links] == [0.0, 1.0] and spec.links[0].inertia == (0.0,) * 6
    urdf.write_text(_robot(CHAIN + '<link name="tip"/>' + _joint("j2", "revolute", "l1", "tip")))
    with pytest.raises(ModelFileError, match="all massless"):
        load_source(urdf)


def test_rotor_tables_placed_by_urdf_links_take_the_link_frames(tmp_path):
    """iris: [[rotor]] link = "iris__rotor_i" gives position = that fixed link's origin in B and axis = its z axis."""
    from derive.urdf import load_source

    spins = ["ccw", "ccw", "cw", "cw"]
    text = f'urdf = "{IRIS.as_posix()}"\n' + "".join(
        f'\n[[rotor]]\nlink = "iris__rotor_{i}"\nspin = "{spins[i]}"\ntorque_to_thrust = 0.016\nthrust_max = 8.0\n'
        for i in range(4))
    f = tmp_path / "iris_rotors.toml"
    f.write_text(text)
    spec = load_source(f)[0]
    got = np.array([r.position for r in spec.rotors])
    want = np.array([[0.13, -0.22, 0.023], [-0.13, 0.2, 0.023], [0.13, 0.22, 0.023], [-0.13, -0.2, 0.023]])
    assert np.allclose(got, want, rtol=0.0, atol=1e-15)
    assert all(np.allclose(r.axis, (0.0, 0.0, 1.0)) for r in spec.rotors)
    from amv_codegen.spec.model import rotor_wrench_matrix

    W = rotor_wrench_matrix(spec.rotors)  # rotor 0 ccw: reaction moment -kappa f axis
    assert np.allclose(W[3:, 0], np.cross(want[0], [0.0, 0.0, 1.0]) - 0.016 * np.array([0.0, 0.0, 1.0]))


@pytest.mark.parametrize("table, match", [
    ('link = "no_such_link"', r"rotor\[0\]\.link.*unknown link"),
    ('link = "iris__rotor_0"\nposition = [0.0, 0.0, 0.0]', r"rotor\[0\]\.position.*either link or position"),
])
def test_rotor_link_errors_are_one_line(tmp_path, table, match):
    from derive.urdf import load_source
    from amv_codegen.spec.model import ModelFileError

    f = tmp_path / "bad_rotor.toml"
    f.write_text(f'urdf = "{IRIS.as_posix()}"\n\n[[rotor]]\n{table}\nspin = "ccw"\ntorque_to_thrust = 0.016\nthrust_max = 8.0\n')
    with pytest.raises(ModelFileError, match=match):
        load_source(f)


def test_a_rotor_on_a_moving_link_is_refused(tmp_path):
    from derive.urdf import load_source
    from amv_codegen.spec.model import ModelFileError

    f = tmp_path / "borinot_rotor_on_arm.toml"
    f.write_text(f'urdf = "{BORINOT.as_posix()}"\n\n[[rotor]]\nlink = "flying_arm_2__ee"\nspin = "ccw"\n'
                 'torque_to_thrust = 0.016\nthrust_max = 8.0\n')
    with pytest.raises(ModelFileError, match=r"rotor\[0\]\.link.*moves with joint"):
        load_source(f)
