"""The firmware's rotor outputs (generated/pelican_2dof_quadx/firmware): per-rotor thrusts within limits, the
fail-safe applied to them, host builds against the Python allocation, the Cortex-M4F build under QEMU against
Python, and its instruction budget with the allocation (8,000 per step)."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from amv_codegen.contract import names
from amv_codegen.laws import HierarchicalController, Target
from amv_codegen.laws.allocation import allocate
from amv_codegen.runtime.firmware import FirmwareController
from amv_codegen.runtime.model import default_model_dir, load_model
from amv_codegen.sim import run
from derive import firmware_check as fc
from test_firmware import CM4, REPLAY_FLOAT_TOL, _rel_err, parse_qemu_commands, run_qemu, write_traj_header

pytestmark = pytest.mark.tools("gcc")
needs_qemu = pytest.mark.tools(fc.ARM_CC, "qemu-system-arm")

#: Rotor instructions budget of one ctrl_step_rotors on the Cortex-M4F (controller + allocation).
ROTOR_STEP_BUDGET = 8000


@pytest.fixture(scope="module")
def quadx():
    return load_model(default_model_dir().parent / "pelican_2dof_quadx")


@pytest.fixture(scope="module")
def trajectory(quadx):
    """2 s of the paper's task flown on rotors; the Python controller's commands and allocation along it."""
    res = run(model=quadx, duration=2.0)
    py = HierarchicalController(quadx, res.gains, dt=res.scenario.control_period, limits=res.limits,
                                options=res.options)
    tgt = Target(res.target[:3], res.target[3:])
    py.reset(res.chi[0])
    cmds = np.array([py.step(res.chi[k], res.dchi[k], target=tgt).commands for k in range(res.t.size)])
    thrust = np.array([allocate(quadx.rotors, c[:4]).thrust for c in cmds])
    return res, tgt, cmds, thrust


@pytest.mark.parametrize("double", [True, False], ids=["double", "float"])
def test_the_firmware_rotor_thrusts_are_the_python_allocation(quadx, trajectory, double):
    res, tgt, cmds, thrust = trajectory
    fw = FirmwareController(quadx, res.gains, dt=res.scenario.control_period, limits=res.limits, options=res.options,
                            double=double)
    fw.reset(res.chi[0])
    got = np.array([fw.step_rotors(res.chi[k], res.dchi[k], target=tgt)[1] for k in range(0, res.t.size)])
    err = _rel_err(got, thrust).max()
    assert err <= (1e-12 if double else REPLAY_FLOAT_TOL), err
    assert np.all(got >= quadx.rotors.thrust_min) and np.all(got <= quadx.rotors.thrust_max)


@pytest.mark.parametrize("double", [True, False], ids=["double", "float"])
def test_the_fail_safe_gives_the_rotors_the_hover_allocation(quadx, double):
    fw = FirmwareController(quadx, dt=0.001, double=double)
    chi = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    tgt = Target(np.array([0.77587, 0.5, 1.3816]), np.zeros(3))
    fw.reset(chi)
    hover = allocate(quadx.rotors, [quadx.total_mass * quadx.gravity_accel, 0.0, 0.0, 0.0]).thrust
    for bad in (np.nan, np.inf, 1e9):
        chi_bad = chi.copy()
        chi_bad[3] = bad
        out, thrust, mask = fw.step_rotors(chi_bad, np.zeros(8), target=tgt)
        assert out.status == 1 and mask == 0
        np.testing.assert_allclose(thrust, hover, rtol=1e-12 if double else 1e-6)
    far = Target(np.array([0.77587, 0.5, 1.3816]), np.zeros(3), rate=np.full(6, 1e9))
    out, thrust, _ = fw.step_rotors(chi, np.zeros(8), target=far)
    assert out.status == 2
    np.testing.assert_allclose(thrust, hover, rtol=1e-12 if double else 1e-6)


def _build_cm4_rotor_program(model, out, x_ed, chi, dchi, known=None):
    """The QEMU test program of tests/firmware/cm4 with H_NR set: it steps ctrl_step_rotors
    (``known``: ctrl_step_rotors_known with these rotor effectivenesses, the fault-aware allocation)."""
    out.mkdir(parents=True, exist_ok=True)
    traj = write_traj_header(model, out, x_ed, chi, dchi)
    p = names.c_prefix(model.name)
    if known is None:
        step = f"#define h_ctrl_step_rotors {p}ctrl_step_rotors\n"
    else:
        step = (f"static const AMV_REAL h_known[{len(known)}] = {{ {', '.join(f'AMV_R({float(e)!r})' for e in known)} }};\n"
                f"#define h_ctrl_step_rotors(p, st, m, t, out, f, sat) {p}ctrl_step_rotors_known(p, st, m, t, h_known, out, f, sat)\n")
    traj.write_text(traj.read_text() + f"#define H_NR {p.upper()}NR\n" + step)
    fw = model.directory / "firmware"
    elf = out / "prog.elf"
    srcs = [*map(str, sorted(fw.glob("*.c"))), str(CM4 / "startup.c"), str(CM4 / "qemu_main.c")]
    cmd = [fc.ARM_CC, *fc.WARN_FLAGS, *fc.ARM_FLAGS, *fc.scalar_flags(False), "-ffunction-sections", "-fdata-sections",
           "-I", str(fw), "-I", str(out), "-nostartfiles", "-T", str(CM4 / "mps2_an386.ld"), "-Wl,--gc-sections",
           "-o", str(elf), *srcs, "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0 and not r.stderr.strip(), r.stderr
    return elf


@needs_qemu
def test_cm4_rotor_thrusts_match_python(quadx, trajectory, tmp_path):
    res, _, cmds, thrust = trajectory
    elf = _build_cm4_rotor_program(quadx, tmp_path, res.target, res.chi, res.dchi)
    status, text, err = run_qemu(elf)
    assert status == 0, (status, err[-2000:], text[-500:])
    rc, got = parse_qemu_commands(text)
    nu = cmds.shape[1]
    assert got.shape == (res.t.size, nu + quadx.rotor_count) and np.all(rc == 0)
    assert _rel_err(got[:, :nu], cmds).max() <= REPLAY_FLOAT_TOL
    err = _rel_err(got[:, nu:], thrust)
    assert err.max() <= REPLAY_FLOAT_TOL, f"max rel. error {err.max():.3g} at step {np.argmax(err.max(axis=1))}"
    assert np.all(got[:, nu:] >= 0.0) and np.all(got[:, nu:] <= 12.0)


@needs_qemu
def test_cm4_instructions_per_rotor_step_within_budget(quadx, trajectory, tmp_path):
    """ctrl_step_rotors (controller + allocation) within ROTOR_STEP_BUDGET instructions (deterministic under QEMU)."""
    from bench.firmware import instructions_per_step

    res = trajectory[0]
    elf = _build_cm4_rotor_program(quadx, tmp_path, res.target, res.chi[:10], res.dchi[:10])
    log = tmp_path / "exec.log"
    status, _, err = run_qemu(elf, "-singlestep", "-d", "exec,nochain", "-D", str(log))
    assert status == 0, err
    by_function: dict = {}
    counts = instructions_per_step(log, by_function)
    alloc = sum(v for k, v in by_function.items() if "rotor" in k) / len(counts)
    assert len(counts) == 10 and max(counts) <= ROTOR_STEP_BUDGET, counts
    assert 50 < alloc < 1000, by_function  # the allocation is there, and small (~640 measured)


@needs_qemu
def test_cm4_instructions_per_fault_aware_rotor_step_within_budget(quadx, trajectory, tmp_path):
    """ctrl_step_rotors_known with a rotor at half effectiveness (the allocation re-solved every step:
    the 3 x 3 inverse, the null-space yaw column, the desaturation) within ROTOR_STEP_BUDGET instructions."""
    from bench.firmware import instructions_per_step

    res = trajectory[0]
    elf = _build_cm4_rotor_program(quadx, tmp_path, res.target, res.chi[:10], res.dchi[:10], known=[1.0, 0.5, 1.0, 1.0])
    log = tmp_path / "exec.log"
    status, _, err = run_qemu(elf, "-singlestep", "-d", "exec,nochain", "-D", str(log))
    assert status == 0, err
    by_function: dict = {}
    counts = instructions_per_step(log, by_function)
    alloc = sum(v for k, v in by_function.items() if "rotor" in k) / len(counts)
    assert len(counts) == 10 and max(counts) <= ROTOR_STEP_BUDGET, counts
    assert 300 < alloc < 3000, by_function  # the re-solved allocation is there
