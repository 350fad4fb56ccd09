"""generated/<model>/firmware/: the embeddable C99 controller and kernels.

* Host: the firmware sources build warning-free with gcc and clang,
  ``-std=c99 -Wall -Wextra -Wpedantic -Wshadow -Werror`` (+ ``-Wdouble-promotion``
  for float), float and double.
* Golden vectors: tests/firmware/harness.c (ASan + UBSan) runs the controller and
  every kernel at states from the Python runtime; the double build agrees with
  the Python controller and the CasADi functions to 1e-12 (relative to
  max(1, |value|)), the float build to FLOAT_TOL.

Float tolerance (documented): single precision has a unit roundoff of 6e-8; one
controller step goes through a mass-matrix LU, the 3x3 kdd-loop solve, the CLIK
pseudo-inverse and, with limits, the active-set iteration, so the outputs of a
single step agree to some 1e-5 of max(1, |value|) (measured: 7.6e-5 over the 60
cases, which include near-singular J_gamma and saturating limits; the kernels
alone 3.8e-6; FLOAT_TOL = 2e-4).  Along a recorded closed-loop trajectory (the
first 10 s of the paper's scenario) the float controller on the Cortex-M4F
integrates its own references from float inputs, and its commands stay within
1.1e-4 of max(1, |value|) of the Python controller's (REPLAY_FLOAT_TOL = 5e-4).
The double build: kernels identical to CasADi's, controller within 1.1e-13.
Also here: the bare-metal run's stack high-water mark and instructions per step,
and the closed loop with the firmware build inside the Python simulator.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

try:
    import amv_codegen  # noqa: F401
except ImportError:  # the package may not be installed (no editable install)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import casadi as ca

from amv_codegen.runtime.model import load_model
from amv_codegen.contract import layouts, names
from cases import LIMIT_SETS, random_case
from amv_codegen.laws import ControllerState, HierarchicalController, Target
from amv_codegen.sim import run
from amv_codegen.spec.config import ControllerOptions
from amv_codegen.runtime.loop import pack_params
from derive import firmware_check as fc

HERE = Path(__file__).resolve().parent / "firmware"
DOUBLE_TOL = 1e-12
FLOAT_TOL = 2e-4
REPLAY_FLOAT_TOL = 5e-4
SAN = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g", "-O1")
# The harness's u (nq) also serves as the commands c and c_rest (its first 4 + n, 1 + n entries).
KERNEL_INPUTS = {"chi": "chi", "dchi": "dchi", "u": "u", "c": "u", "c_rest": "u", "w_ext": "u", "sc": "sc"}

pytestmark = pytest.mark.tools("gcc")


@pytest.fixture(scope="module")
def fw_dir(model):
    d = Path(model.directory) / "firmware"
    assert (d / "amv_real.h").exists(), f"{d} missing: run `make firmware`"
    return d


def _prefix(model) -> str:
    return names.c_prefix(model.name)


def write_harness_model(model, out: Path) -> Path:
    """harness_model.h: the h_* names of tests/firmware/harness.c for this model, and h_kernels()."""
    p = _prefix(model)
    M = p.upper()
    manifest = json.loads((Path(model.directory) / "MANIFEST.json").read_text())
    fns = {f["name"]: f for f in manifest["functions"]}
    lines = [
        f'#include "{p}controller.h"',
        "#include <stdio.h>",
        f"#define H_NQ {M}NQ",
        f"#define H_NG {M}NG",
        f"#define H_NU {M}NU",
        f"#define H_PARAMS_SIZE {M}PARAMS_SIZE",
        f"#define h_params_unpack {p}params_unpack",
    ]
    for t in ("params", "ctrl_state", "measurement", "target", "command"):
        lines.append(f"typedef {p}{t} h_{t};")
    for f in ("params_default", "ctrl_reset", "ctrl_step"):
        lines.append(f"#define h_{f} {p}{f}")
    lines += [
        "void h_print(const AMV_REAL* v, int n);",
        "static int h_kernels(const h_params* p, const AMV_REAL* chi, const AMV_REAL* dchi, const AMV_REAL* u)",
        "{",
        "    int rc = 0;",
        f"    AMV_REAL sc[{M}NSC];",
        f"    {p}angles_sc(chi, sc);",
    ]
    for k in layouts.KERNELS:
        f = fns[k]
        args = [KERNEL_INPUTS[i["name"]] for i in f["inputs"] if i["name"] not in ("payload", "inertial")]
        outs = [(o["name"], int(np.prod(o["shape"]))) for o in f["outputs"]]
        decl = ", ".join(f"o_{n}[{s}]" for n, s in outs)
        call = ", ".join(["p", *args, *(f"o_{n}" for n, _ in outs)])
        prints = " ".join(f"h_print(o_{n}, {s});" for n, s in outs)
        lines.append(f"    {{ AMV_REAL {decl}; rc |= {p}model_{k}({call}); {prints} }}")
    lines += ["    return rc;", "}"]
    path = out / "harness_model.h"
    path.write_text("\n".join(lines) + "\n")
    return path


def build_harness(model, fw_dir: Path, out: Path, *, cc="gcc", double: bool, sanitize=True) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    write_harness_model(model, out)
    exe = out / "harness"
    flags = [*fc.WARN_FLAGS, *fc.scalar_flags(double), *(SAN if sanitize else ("-O2",)), f"-D{_prefix(model).upper()}PACKED_API"]
    srcs = [str(s) for s in sorted(fw_dir.glob("*.c"))] + [str(HERE / "harness.c")]
    r = subprocess.run([cc, *flags, "-I", str(fw_dir), "-I", str(out), "-o", str(exe), *srcs, "-lm"],
                       capture_output=True, text=True)
    assert r.returncode == 0 and not r.stderr.strip(), r.stderr
    return exe


def run_harness(exe: Path, mode: str, numbers) -> np.ndarray:
    text = " ".join(repr(float(x)) for x in numbers)
    r = subprocess.run([str(exe), mode], input=text, capture_output=True, text=True, timeout=120,
                       env={"ASAN_OPTIONS": "detect_leaks=1", "UBSAN_OPTIONS": "print_stacktrace=1"})
    assert r.returncode == 0 and not r.stderr.strip(), r.stderr[-3000:]
    return np.array([[float(x) for x in line.split()] for line in r.stdout.splitlines()])


# --------------------------------------------------------------------------- builds


@pytest.mark.parametrize("double", [False, True], ids=["float", "double"])
@pytest.mark.parametrize("cc", ["gcc", pytest.param("clang", marks=pytest.mark.tools("clang"))])
def test_host_build_warning_free(fw_dir, tmp_path, cc, double):
    objs = fc.compile_objects(fw_dir, tmp_path, cc=cc, flags=(*fc.WARN_FLAGS, "-O2", *fc.scalar_flags(double)))
    undefined = fc.undefined_symbols(objs)
    own = {s for s in undefined if s.startswith("amv_")}
    libm = {"sinf", "cosf", "sincosf", "sqrtf", "fmodf", "atan2f", "asinf", "powf", "fabsf", "copysignf"}
    if double:
        libm = {s[:-1] for s in libm}
    # only math.h (plus the memcpy/memset a compiler may emit for struct copies)
    assert undefined - own <= libm | {"memcpy", "memset", "__stack_chk_fail"}, undefined - own
    if not double:  # the flags do catch a double literal in float code
        bad = tmp_path / "bad.c"
        bad.write_text('#include "amv_real.h"\nAMV_REAL half(AMV_REAL x) { return x * 0.5; }\n')
        with pytest.raises(RuntimeError, match="double-promotion"):
            fc.compile_objects(fw_dir, tmp_path / "bad", cc=cc, flags=(*fc.WARN_FLAGS, "-O2", *fc.scalar_flags(double)),
                               sources=[bad])


def test_firmware_files(fw_dir, model):
    p = _prefix(model)
    names = {f.name for f in fw_dir.iterdir()}
    assert {"README.md", "amv_real.h", f"{p}controller.h", f"{p}controller.c"} <= names
    for k in layouts.KERNELS:
        assert {f"{p}{k}.c", f"{p}{k}.h"} <= names
    for f in fw_dir.glob("*.[ch]"):
        text = f.read_text()
        assert "malloc" not in text and "printf" not in text and "static casadi_real" not in text
        for inc in [ln for ln in text.splitlines() if ln.startswith("#include")]:
            assert inc in ("#include <math.h>", '#include "amv_real.h"') or inc.startswith(f'#include "{p}'), inc
    readme = (fw_dir / "README.md").read_text()
    assert f"{p}ctrl_step(&params, &state, &meas, &target, &cmd)" in readme and "1 kHz" in readme


# --------------------------------------------------------------------------- golden vectors


@pytest.fixture(scope="module")
def golden(model):
    return golden_data(model)


N_CASES = 60


def golden_data(model):
    """Cases (harness input) and the Python runtime's expected harness output.

    Random states (every fifth near a singularity of J_gamma), with and without
    gravity compensation, without limits and with tight and loose ones.
    """
    res = run(model=model, duration=0.01)  # the model file's gains and options
    n = model.n_joints
    dt = res.scenario.control_period
    rng = np.random.default_rng(2026)
    kernels = {k: ca.Function.load(str(Path(model.directory) / f"{_prefix(model)}{k}.casadi")) for k in layouts.KERNELS}
    numbers, expected, saturated = [N_CASES], [], 0
    for i in range(N_CASES):
        lim = list(LIMIT_SETS.values())[i % 3]
        opts = replace(res.options, gravity_compensation=bool(i % 2))
        chi, dchi, gamma_r, target = random_case(rng, n, near_singular=(i % 5 == 4))
        u = rng.uniform(-2, 2, 6 + n) + np.r_[0, 0, 20, np.zeros(3 + n)]  # the kernels' input (nq)
        ints = rng.uniform(-0.5, 0.5, 4)
        py = HierarchicalController(model, res.gains, dt=dt, limits=lim, options=opts)
        py.state = ControllerState(gamma_r=gamma_r.copy(), int_xy=ints[:2].copy(), int_z=float(ints[2]),
                                   int_yaw=float(ints[3]), steps=0)
        o = py.step(chi, dchi, target=target)
        saturated += o.saturated
        st = py.state
        rate = target.rate if target.rate is not None else np.zeros(6)
        params = pack_params(model, res.gains, dt=dt, limits=lim, options=opts)
        numbers += [*params, *chi, *dchi, *gamma_r, *ints, *target.x_ed, *rate, float(target.rate is not None), *u]
        row = [0.0, *o.commands, *o.gamma_r, *o.demand, *o.base_accel, *o.ddchi, float(o.dls_active), o.sigma_min,
               float(sum(1 << b for nm, b in layouts.saturation_bits(n) if nm in o.saturation)),
               *st.gamma_r, *st.int_xy, st.int_z, st.int_yaw]
        for k, f in kernels.items():
            args = {"chi": chi, "dchi": dchi, "u": u, "c": u[: 4 + n], "c_rest": u[: 1 + n], "w_ext": u[:6],
                    "sc": model.angles_sc(chi), "payload": np.zeros(4)}
            outs = f.call({nm: args[nm] for nm in f.name_in()})
            for nm in f.name_out():
                row += list(np.asarray(outs[nm]).ravel(order="F"))
        row.append(0.0)
        expected.append(row)
    assert saturated > 10  # the limit sets do clip
    return numbers, np.array(expected)


def _rel_err(got, want):
    return np.abs(got - want) / np.maximum(1.0, np.abs(want))


@pytest.mark.parametrize("double", [True, False], ids=["double", "float"])
def test_golden_vectors_under_sanitizers(model, fw_dir, golden, tmp_path, double):
    numbers, want = golden
    exe = build_harness(model, fw_dir, tmp_path, double=double)
    got = run_harness(exe, "cases", numbers)
    assert got.shape == want.shape
    err = _rel_err(got, want)
    tol = DOUBLE_TOL if double else FLOAT_TOL
    worst = np.unravel_index(np.argmax(err), err.shape)
    assert err.max() <= tol, f"max rel. error {err.max():.3g} at case {worst[0]}, column {worst[1]}"


# --------------------------------------------------------------------------- Cortex-M4F under QEMU

CM4 = HERE / "cm4"
QEMU = "qemu-system-arm"
REPLAY_STEPS = 10001  # the first 10 s of the paper's scenario (the arm's transient and most of the climb)
needs_arm = pytest.mark.tools(fc.ARM_CC)
needs_qemu = pytest.mark.tools(fc.ARM_CC, QEMU)


def _flit(x: float) -> str:
    if not math.isfinite(x):  # the failsafe tests inject NaN and inf samples
        return "((AMV_REAL)NAN)" if math.isnan(x) else f"({'-' if x < 0 else ''}(AMV_REAL)INFINITY)"
    return f"AMV_R({float(np.float32(x))!r})"


def recorded_trajectory(model, steps: int, options=None):
    """A closed-loop trajectory of the paper's scenario (measurements per period) and the Python controller's commands on it."""
    res = run(model=model, duration=(steps - 1) * 1e-3, options=options)
    chi, dchi = res.chi[:steps], res.dchi[:steps]
    py = HierarchicalController(model, res.gains, dt=res.scenario.control_period, limits=res.limits, options=res.options)
    tgt = Target(res.target[:3], res.target[3:])
    py.reset(chi[0])
    cmds = np.array([py.step(chi[k], dchi[k], target=tgt).commands for k in range(steps)])
    return res.target, chi, dchi, cmds


def write_traj_header(model, out: Path, x_ed, chi, dchi, attitude: int | None = None) -> Path:
    p = _prefix(model)
    M = p.upper()
    nq = chi.shape[1]
    lines = [f'#include "{p}controller.h"', f"#define H_NQ {M}NQ", f"#define H_NU {M}NU", f"#define TRAJ_N {len(chi)}"]
    if attitude is not None:  # the params' [controller] attitude index, over the defaults
        lines.append(f"#define H_ATTITUDE {attitude}")
    for t in ("params", "ctrl_state", "measurement", "target", "command"):
        lines.append(f"typedef {p}{t} h_{t};")
    for f in ("params_default", "ctrl_reset", "ctrl_step"):
        lines.append(f"#define h_{f} {p}{f}")
    lines.append(f"static const AMV_REAL traj_x_ed[6] = {{{', '.join(map(_flit, x_ed))}}};")
    lines.append(f"static const AMV_REAL traj_chi0[{nq}] = {{{', '.join(map(_flit, chi[0]))}}};")
    lines.append(f"static const AMV_REAL traj_meas[TRAJ_N][{2 * nq}] = {{")
    for a, b in zip(chi, dchi):
        lines.append("    {" + ", ".join(map(_flit, np.concatenate((a, b)))) + "},")
    lines.append("};")
    path = out / "traj.h"
    path.write_text("\n".join(lines) + "\n")
    return path


def build_cm4_program(model, fw_dir: Path, out: Path, x_ed, chi, dchi, attitude: int | None = None) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    write_traj_header(model, out, x_ed, chi, dchi, attitude)
    elf = out / "prog.elf"
    srcs = [*map(str, sorted(fw_dir.glob("*.c"))), str(CM4 / "startup.c"), str(CM4 / "qemu_main.c")]
    cmd = [fc.ARM_CC, *fc.WARN_FLAGS, *fc.ARM_FLAGS, *fc.scalar_flags(False), "-ffunction-sections", "-fdata-sections",
           "-I", str(fw_dir), "-I", str(out), "-nostartfiles", "-T", str(CM4 / "mps2_an386.ld"),
           "-Wl,--gc-sections", "-o", str(elf), *srcs, "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0 and not r.stderr.strip(), r.stderr
    return elf


def run_qemu(elf: Path, *extra, timeout=120) -> tuple[int, str, str]:
    """Run ``elf`` on the emulated Cortex-M4 board; returns (exit status, semihosting output, QEMU's stderr)."""
    out = elf.with_suffix(".out")
    cmd = ["timeout", str(timeout), QEMU, "-M", "mps2-an386", "-nographic", "-monitor", "none", "-serial", "none",
           "-chardev", f"file,id=semihost,path={out}", "-semihosting-config", "enable=on,target=native,chardev=semihost",
           *extra, "-kernel", str(elf)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout + 10, stdin=subprocess.DEVNULL)
    return r.returncode, out.read_text() if out.exists() else "", r.stderr


def parse_qemu_commands(stdout: str) -> tuple[np.ndarray, np.ndarray]:
    lines = stdout.splitlines()
    assert len(lines) >= 2 and lines[-1] == "END" and lines[-2].startswith("S "), stdout[-500:]
    rows = [ln.split() for ln in lines[:-2]]
    rc = np.array([-1 if r[0] == "-" else int(r[0]) for r in rows])
    bits = np.array([[int(x, 16) for x in r[1:]] for r in rows], dtype=np.uint32)
    return rc, bits.view(np.float32).astype(float)


@needs_arm
def test_cm4_float_objects_have_no_double_arithmetic(fw_dir, tmp_path):
    objs = fc.compile_objects(fw_dir, tmp_path, cc=fc.ARM_CC, flags=(*fc.WARN_FLAGS, *fc.ARM_FLAGS, *fc.scalar_flags(False)))
    assert fc.double_calls(objs) == []
    # and the check itself sees double code when there is some
    dbl = fc.compile_objects(fw_dir, tmp_path / "d", cc=fc.ARM_CC, flags=(*fc.WARN_FLAGS, *fc.ARM_FLAGS, "-DAMV_USE_DOUBLE"),
                             sources=[fw_dir / f"{_prefix(load_model())}controller.c"])
    assert any(s.startswith("__aeabi_d") for s in fc.double_calls(dbl))


@pytest.fixture(scope="module")
def replay(model):
    return recorded_trajectory(model, REPLAY_STEPS)


@needs_qemu
def test_cm4_qemu_replay_matches_python(model, fw_dir, replay, tmp_path):
    x_ed, chi, dchi, want = replay
    elf = build_cm4_program(model, fw_dir, tmp_path, x_ed, chi, dchi)
    syms = subprocess.run(["arm-none-eabi-nm", str(elf)], capture_output=True, text=True, check=True).stdout
    assert "__aeabi_d" not in syms  # not even newlib's sinf/cosf pull in soft-double code
    status, text, err = run_qemu(elf)
    assert status == 0, (status, err[-2000:], text[-500:])
    rc, got = parse_qemu_commands(text)
    assert got.shape == want.shape and np.all(rc == 0)
    err = _rel_err(got, want)
    assert err.max() <= REPLAY_FLOAT_TOL, f"max rel. error {err.max():.3g} at step {np.argmax(err.max(axis=1))}"
    stack = int(text.splitlines()[-2].split()[1], 16)  # painted-stack high-water mark below main
    assert 500 < stack < 4096, stack


@needs_qemu
def test_cm4_instructions_per_step_within_budget(model, fw_dir, replay, tmp_path):
    """The budget: one controller step within 6,000 instructions on Cortex-M4F (counted as bench/firmware.py does).

    Instruction counts under QEMU are deterministic for a given build, so this is a budget,
    not a timing; the measured figures are in BENCHMARKS.md.
    """
    from bench.firmware import instructions_per_step

    x_ed, chi, dchi, _ = replay
    elf = build_cm4_program(model, fw_dir, tmp_path, x_ed, chi[:10], dchi[:10])
    log = tmp_path / "exec.log"
    status, _, err = run_qemu(elf, "-singlestep", "-d", "exec,nochain", "-D", str(log))
    assert status == 0, err
    counts = instructions_per_step(log)
    assert len(counts) == 10 and 5000 < min(counts) and max(counts) <= 6000, counts


@needs_qemu
def test_cm4_geometric_attitude_matches_python_within_the_budget(model, fw_dir, tmp_path):
    """``[controller] attitude = "geometric"`` on the target: the float build against Python, and its instructions.

    Measured (BENCHMARKS.md): min 5,152, mean 5,495, max 5,581 instructions over 50 steps of the paper's
    scenario flown with it, against 5,709 / 5,978 / 6,065 for the paper's law in the same build (no
    kdd loop solve; one command_response for ddchi).
    """
    from bench.firmware import instructions_per_step

    steps = 1001
    x_ed, chi, dchi, want = recorded_trajectory(model, steps, ControllerOptions(attitude="geometric"))
    elf = build_cm4_program(model, fw_dir, tmp_path / "replay", x_ed, chi, dchi, attitude=1)
    status, text, err = run_qemu(elf)
    assert status == 0, (status, err[-2000:], text[-500:])
    rc, got = parse_qemu_commands(text)
    assert got.shape == want.shape and np.all(rc == 0)
    assert _rel_err(got, want).max() <= REPLAY_FLOAT_TOL
    elf = build_cm4_program(model, fw_dir, tmp_path / "count", x_ed, chi[:10], dchi[:10], attitude=1)
    log = tmp_path / "exec.log"
    status, _, err = run_qemu(elf, "-singlestep", "-d", "exec,nochain", "-D", str(log))
    assert status == 0, err
    counts = instructions_per_step(log)
    assert len(counts) == 10 and 3000 < min(counts) and max(counts) <= 6000, counts


@pytest.mark.parametrize("double", [False, True], ids=["float", "double"])
def test_packed_api_builds_warning_free(model, fw_dir, tmp_path, double):
    macro = f"-D{_prefix(model).upper()}PACKED_API"
    fc.compile_objects(fw_dir, tmp_path, cc="gcc", flags=(*fc.WARN_FLAGS, "-O2", macro, *fc.scalar_flags(double)),
                       sources=[fw_dir / f"{_prefix(model)}controller.c"])


# --------------------------------------------------------------------------- closed loop across the boundary


def test_double_build_in_the_python_loop_reproduces_python(model, fw_dir):
    from amv_codegen.sim.firmware import run_with_firmware

    rp = run(model=model, duration=1.0, backend="python")
    rf = run_with_firmware(model=model, duration=1.0, double=True)
    assert rf.status == rp.status == "ok" and rf.t.shape == rp.t.shape
    for name in ("chi", "dchi", "gamma_r", "thrust", "body_moment", "joint_torque"):
        err = float(np.abs(getattr(rf, name) - getattr(rp, name)).max())
        assert err <= 1e-9, f"{name}: {err:.3g}"
    assert rf.final_state.steps == rp.final_state.steps


def test_float_build_in_the_python_loop_stays_close(model, fw_dir):
    """The float firmware flying the (double) simulated vehicle: 5 s here (bench/firmware.py runs the 120 s)."""
    from amv_codegen.sim.firmware import run_with_firmware

    rc = run(model=model, duration=5.0)
    rf = run_with_firmware(model=model, duration=5.0)
    assert rf.status == "ok"
    dev = np.linalg.norm(rf.ee_pos - rc.ee_pos, axis=1).max()
    assert dev < 1e-5, f"EE deviation {dev:.3g} m"  # 4e-7 m measured; 1 mm is the requirement over 120 s
    assert np.abs(rf.chi - rc.chi).max() < 1e-5


def test_firmware_of_an_arm_without_joints_builds(tmp_path):
    """Another shape: no arm joints (NJ = 0, J_gamma 6 x 4: the SVD path without the square-LU shortcut)."""
    toml = Path(__file__).resolve().parent / "models" / "arm0.toml"
    subprocess.run([sys.executable, "-m", "derive", str(toml), "--out", str(tmp_path), "--quiet"], check=True,
                   cwd=Path(__file__).resolve().parents[1])
    (fw,) = tmp_path.glob("*/firmware")
    fc.compile_objects(fw, tmp_path / "host", cc="gcc", flags=(*fc.WARN_FLAGS, "-O2", *fc.scalar_flags(False)))
    if shutil.which(fc.ARM_CC):
        objs = fc.compile_objects(fw, tmp_path / "arm", cc=fc.ARM_CC, flags=(*fc.WARN_FLAGS, *fc.ARM_FLAGS, *fc.scalar_flags(False)))
        assert fc.double_calls(objs) == []
