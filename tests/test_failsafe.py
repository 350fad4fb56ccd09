"""The controller fails safe (issue 11, item 1): a refused input never touches the state.

Every period validates the measurement and the target before anything else
(:func:`amv_codegen.laws.hierarchy.input_status`, the C's ``input_status``; bounds in
:mod:`amv_codegen.contract.constants`).  A refused input returns
``AMV_<MODEL>_STATUS_BAD_MEASUREMENT`` (1) or ``_BAD_TARGET`` (2) with the safe command
(hover thrust ``m_total g``, zero moments and joint torques, clipped with limits on)
and leaves the controller state as it was, so the valid samples after it give
exactly what a controller that never saw it gives.  Checked here for the Python
reference, the host C (``CompiledController`` and the packed API), the firmware
build on the host (float and double, ctypes and the ASan/UBSan harness) and the
float firmware on the emulated Cortex-M4F.  Also: the packed API and
``damped_pinv`` refuse NULL pointers, a wrong ``n_params`` and a packed ``steps``
that is not a finite non-negative integer below ``LONG_MAX``.
"""

from __future__ import annotations

import ctypes
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cases import LIMIT_SETS  # noqa: E402
from test_firmware import (SAN, build_cm4_program, build_harness, needs_qemu, parse_qemu_commands,  # noqa: E402
                           run_harness, run_qemu)

from amv_codegen.contract import layouts, names  # noqa: E402
from amv_codegen.laws import HierarchicalController, Target  # noqa: E402
from amv_codegen.laws.hierarchy import STATUS, input_status  # noqa: E402
from amv_codegen.runtime.firmware import FirmwareController  # noqa: E402
from amv_codegen.runtime.loop import CompiledController, load_loop, pack_params, pack_target  # noqa: E402
from amv_codegen.sim import run  # noqa: E402
from amv_codegen.spec.config import Gains  # noqa: E402

pytestmark = pytest.mark.tools("gcc")

NAN, INF = math.nan, math.inf
BAD_MEASUREMENT, BAD_TARGET = STATUS["bad_measurement"], STATUS["bad_target"]

#: name -> (array, index, value) of one corrupted measurement entry (chi: x y z psi theta phi q1 q2).
BAD_SAMPLES = {
    "nan_x": ("chi", 0, NAN), "inf_x": ("chi", 0, INF),
    "nan_z": ("chi", 2, NAN), "inf_z": ("chi", 2, -INF),
    "nan_psi": ("chi", 3, NAN), "inf_psi": ("chi", 3, INF),
    "nan_theta": ("chi", 4, NAN), "inf_theta": ("chi", 4, -INF),
    "nan_q1": ("chi", 6, NAN), "inf_q2": ("chi", 7, INF),
    "nan_dx": ("dchi", 0, NAN), "inf_dq2": ("dchi", 7, -INF), "nan_dphi": ("dchi", 5, NAN),
    "z_1e6": ("chi", 2, 1e6), "roll_172deg": ("chi", 5, math.radians(172.0)),
    "y_1e20": ("chi", 1, 1e20), "psi_1e20": ("chi", 3, -1e20), "q1_1e20": ("chi", 6, 1e20),
    "dpsi_1e20": ("dchi", 3, 1e20),
}
#: name -> the target of that sample (the measurement stays valid).
BAD_TARGETS = {
    "nan_target": lambda t: Target((NAN, t.position[1], t.position[2]), t.euler),
    "inf_target_yaw": lambda t: Target(t.position, (INF, 0.0, 0.0)),
    "target_1e20": lambda t: Target((t.position[0], 1e20, t.position[2]), t.euler),
    "target_pitch_90deg": lambda t: Target(t.position, (0.0, math.pi / 2, 0.0)),
    "inf_dx_ed_with_rate": lambda t: Target(t.position, t.euler, rate=(0.0, 0.0, INF, 0.0, 0.0, 0.0)),
    "nan_dx_ed_with_rate": lambda t: Target(t.position, t.euler, rate=(0.0, 0.0, 0.0, 0.0, NAN, 0.0)),
}
CASES = {**{k: BAD_MEASUREMENT for k in BAD_SAMPLES}, **{k: BAD_TARGET for k in BAD_TARGETS}}
CONTROLLERS = ("python", "c", "firmware_double", "firmware_float")
BAD_AT = 5  # the refused sample comes after this many valid periods
AFTER = 6  # valid periods compared after it


@pytest.fixture(scope="module")
def traj(model):
    """The first periods of the paper's scenario (the true state per period), its target and settings."""
    res = run(model=model, duration=0.02)
    return res, res.chi, res.dchi, Target(res.target[:3], res.target[3:])


def corrupt(name, chi, dchi, target):
    chi, dchi = chi.copy(), dchi.copy()
    if name in BAD_SAMPLES:
        arr, i, v = BAD_SAMPLES[name]
        (chi if arr == "chi" else dchi)[i] = v
        return chi, dchi, target
    return chi, dchi, BAD_TARGETS[name](target)


def make(kind, model, res, limits):
    kw = dict(dt=res.scenario.control_period, limits=limits, options=res.options)
    if kind == "python":
        return HierarchicalController(model, res.gains, **kw)
    if kind == "c":
        return CompiledController(model, res.gains, **kw)
    return FirmwareController(model, res.gains, double=kind == "firmware_double", **kw)


def snapshot(ctrl):
    """Everything of the controller's memory: its ControllerState and, for the C ones, the packed state bytes."""
    st = ctrl.state
    packed = ctrl._cstate.tobytes() if hasattr(ctrl, "_cstate") else b""
    return st.gamma_r.copy(), st.int_xy.copy(), st.int_z, st.int_yaw, st.steps, packed


def safe_command(model, limits, real=float):
    n = model.n_joints
    lo, hi = model.actuator.command_bounds(limits, n)
    c = np.zeros(4 + n)
    c[0] = float(real(model.total_mass) * real(model.gravity_accel))
    return np.clip(c, lo, hi) if limits.any else c, lo, hi


def test_valid_input_passes_the_checks(traj):
    """The paper's scenario is far inside the bounds (so its trajectory is the one of before, bit for bit)."""
    _, chi, dchi, tgt = traj
    assert all(input_status(chi[k], dchi[k], tgt) == 0 for k in range(len(chi)))


@pytest.mark.parametrize("limits", ["none", "tight"])
@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("kind", CONTROLLERS)
def test_refused_input_gives_status_and_safe_command_and_leaves_state_unchanged(model, traj, kind, case, limits):
    """Status as documented, the safe command (finite, within the command bounds), the state (and packed state
    bytes) unchanged, and the next valid periods bit-identical to a controller that never saw the sample."""
    res, chi, dchi, tgt = traj
    lim = LIMIT_SETS[limits]
    a, b = make(kind, model, res, lim), make(kind, model, res, lim)
    a.reset(chi[0])
    b.reset(chi[0])
    for k in range(BAD_AT):
        a.step(chi[k], dchi[k], target=tgt)
        b.step(chi[k], dchi[k], target=tgt)
    before = snapshot(a)
    bchi, bdchi, btgt = corrupt(case, chi[BAD_AT], dchi[BAD_AT], tgt)
    o = a.step(bchi, bdchi, target=btgt)
    assert o.status == CASES[case]
    want, lo, hi = safe_command(model, lim, np.float32 if kind == "firmware_float" else float)
    assert np.all(np.isfinite(o.commands)) and np.all(o.commands >= lo) and np.all(o.commands <= hi)
    if kind == "firmware_float":
        np.testing.assert_allclose(o.commands, want, rtol=1e-6)
    else:
        assert np.array_equal(o.commands, want), (o.commands, want)
    assert np.array_equal(o.gamma_r, before[0]) and not o.saturated and not o.dls_active
    assert not np.any(o.base_accel) and not np.any(o.ddchi) and o.demand == (0.0, 0.0)
    after = snapshot(a)
    for x, y in zip(before, after):
        assert np.array_equal(x, y), (x, y)
    for k in range(BAD_AT, BAD_AT + AFTER):
        oa, ob = a.step(chi[k], dchi[k], target=tgt), b.step(chi[k], dchi[k], target=tgt)
        assert oa.status == ob.status == 0
        for name in ("commands", "gamma_r", "base_accel", "ddchi"):
            assert np.array_equal(getattr(oa, name), getattr(ob, name)), (k, name)
    for x, y in zip(snapshot(a), snapshot(b)):
        assert np.array_equal(x, y)


@pytest.mark.parametrize("kind", CONTROLLERS)
def test_bounds_are_per_entry_and_inclusive(model, traj, kind):
    """Entries at the bound are accepted, just beyond refused; many large entries whose sum exceeds the bound are
    accepted (the C's fast path on the sum falls back to the exact entry-by-entry test)."""
    res, chi, dchi, tgt = traj
    bound = 1000.0
    cases = []
    c = chi[1].copy()
    c[0] = c[1] = 900.0
    d = dchi[1].copy()
    d[:] = 600.0
    cases.append((c, d, tgt, 0))
    c = chi[1].copy()
    c[2] = bound
    cases.append((c, dchi[1], tgt, 0))
    c = chi[1].copy()
    c[2] = np.nextafter(bound, 2 * bound) if kind != "firmware_float" else 1000.0001
    cases.append((c, dchi[1], tgt, BAD_MEASUREMENT))
    d = dchi[1].copy()
    d[6] = -bound
    cases.append((chi[1], d, tgt, 0))
    cases.append((chi[1], dchi[1], Target((bound, -900.0, 900.0), tgt.euler), 0))
    cases.append((chi[1], dchi[1], Target((bound * 1.0001, 0.0, 0.0), tgt.euler), BAD_TARGET))
    for i, (cc, dd, tt, want) in enumerate(cases):
        a = make(kind, model, res, LIMIT_SETS["none"])
        a.reset(chi[0])
        assert a.step(cc, dd, target=tt).status == want, i
        assert input_status(cc, dd, tt) == want, i


@pytest.mark.parametrize("kind", CONTROLLERS)
def test_refused_first_step_does_not_start_the_run(model, traj, kind):
    """Without a reset, a refused first sample leaves the controller unstarted (no reset at a NaN state)."""
    res, chi, dchi, tgt = traj
    a = make(kind, model, res, LIMIT_SETS["none"])
    bad = chi[0].copy()
    bad[2] = NAN
    o = a.step(bad, dchi[0], target=tgt)
    assert o.status == BAD_MEASUREMENT and a.state is None and np.all(np.isfinite(o.commands))
    b = make(kind, model, res, LIMIT_SETS["none"])
    assert np.array_equal(a.step(chi[0], dchi[0], target=tgt).commands, b.step(chi[0], dchi[0], target=tgt).commands)


def test_python_and_c_agree_on_every_refusal(model, traj):
    """The Python reference and the host C refuse the same inputs with the same status and command."""
    res, chi, dchi, tgt = traj
    for case, status in CASES.items():
        py, c = make("python", model, res, LIMIT_SETS["loose"]), make("c", model, res, LIMIT_SETS["loose"])
        py.reset(chi[0])
        c.reset(chi[0])
        bchi, bdchi, btgt = corrupt(case, chi[1], dchi[1], tgt)
        op, oc = py.step(bchi, bdchi, target=btgt), c.step(bchi, bdchi, target=btgt)
        assert op.status == oc.status == status and np.array_equal(op.commands, oc.commands), case


def test_negative_status_still_raises(model, traj):
    """The bindings return the refusals (status > 0) but still raise for an error (status < 0)."""
    res, chi, dchi, tgt = traj
    c = make("c", model, res, LIMIT_SETS["none"])
    c.reset(chi[0])

    class FailingLoop:  # the compiled loop, its step answering STATUS_NUMERICAL_ERROR
        def __getattr__(self, name):
            return getattr(c_loop, name)

        def ctrl_step(self, *args):
            return STATUS["numerical_error"]

    c_loop = c.loop
    c.loop = FailingLoop()
    with pytest.raises(RuntimeError, match="status -1"):
        c.step(chi[0], dchi[0], target=tgt)


# --------------------------------------------------------------------------- the packed API (host C)


@pytest.fixture(scope="module")
def packed(model, traj):
    res, chi, dchi, tgt = traj
    loop = load_loop(model)
    params = pack_params(model, res.gains, dt=res.scenario.control_period, limits=None, options=res.options)
    state = loop.ctrl_reset(params, chi[0])
    return loop, params, state, np.ascontiguousarray(chi[1]), np.ascontiguousarray(dchi[1]), pack_target(tgt)


def test_packed_step_refusal_writes_safe_command_and_keeps_state_bytes(model, packed):
    loop, params, state, chi, dchi, target = packed
    st = state.copy()
    out = np.full(loop.output_layout.size, 7.0)
    bad = chi.copy()
    bad[5] = math.radians(172.0)
    rc = loop.ctrl_step(params, st, bad, dchi, target, out)
    assert rc == BAD_MEASUREMENT and st.tobytes() == state.tobytes()
    o = loop.output_layout.unpack(out)
    assert o["commands"][0] == model.total_mass * model.gravity_accel and not np.any(o["commands"][1:])
    assert np.array_equal(o["gamma_r"], loop.ctrl_layout.unpack(state)["gamma_r"]) and o["saturation"] == 0
    tgt = target.copy()
    tgt[layouts.target_layout().slice("x_ed")][0] = NAN
    assert loop.ctrl_step(params, st, chi, dchi, tgt, out) == BAD_TARGET and st.tobytes() == state.tobytes()


@pytest.mark.parametrize("field, index, value", [
    ("z_kp", 0, NAN), ("xy_kd", 1, math.inf), ("dt", 0, 0.0), ("dt", 0, -1e-3), ("dt", 0, math.inf),
    ("dls_damping", 0, 0.0), ("m_total", 0, -1.0), ("gravity", 0, -9.81), ("tilt", 0, 0.0), ("tilt", 0, NAN),
    ("cmd_lo", 0, 50.0), ("cmd_hi", 3, NAN), ("cmd_hi", 0, -math.inf), ("q_lo", 1, math.inf),
    ("payload", 0, math.inf),
])
def test_packed_params_out_of_their_domain_are_a_bad_argument_with_nothing_written(model, packed, field, index, value):
    loop, params, state, chi, dchi, target = packed
    bad = params.copy()
    bad[loop.params_layout.slice(field)][index] = value
    out = np.full(loop.output_layout.size, 7.0)
    st = state.copy()
    assert loop.ctrl_step(bad, st, chi, dchi, target, out) == STATUS["bad_argument"]
    assert st.tobytes() == state.tobytes() and np.all(out == 7.0)
    assert loop.ctrl_step(params, st, chi, dchi, target, out) == 0  # the valid parameters still run


def test_packed_params_accept_infinite_bounds(model, packed):
    """Limits off are +-inf bounds: allowed, unlike any other non-finite parameter."""
    loop, params, state, chi, dchi, target = packed
    free = params.copy()
    for name, v in (("cmd_lo", -math.inf), ("cmd_hi", math.inf), ("tilt", math.inf), ("q_lo", -math.inf), ("q_hi", math.inf)):
        free[loop.params_layout.slice(name)] = v
    out = np.zeros(loop.output_layout.size)
    assert loop.ctrl_step(free, state.copy(), chi, dchi, target, out) == 0 and np.all(np.isfinite(out))


def test_packed_api_rejects_null_pointers_and_wrong_n_params(model, packed):
    loop, params, state, chi, dchi, target = packed
    bad_arg = STATUS["bad_argument"]
    out = np.zeros(loop.output_layout.size)
    st = state.copy()
    ptrs = [params.ctypes.data, st.ctypes.data, chi.ctypes.data, dchi.ctypes.data, target.ctypes.data, out.ctypes.data]
    for i in range(len(ptrs)):
        args = list(ptrs)
        args[i] = None
        assert loop._step(args[0], params.size, *args[1:]) == bad_arg, i
    assert loop._step(ptrs[0], params.size - 1, *ptrs[1:]) == bad_arg
    assert loop._step(ptrs[0], params.size + 1, *ptrs[1:]) == bad_arg
    assert st.tobytes() == state.tobytes() and not np.any(out)
    assert loop._reset(None, params.size, st.ctypes.data, chi.ctypes.data) == bad_arg
    assert loop._reset(params.ctypes.data, params.size, None, chi.ctypes.data) == bad_arg
    assert loop._reset(params.ctypes.data, params.size, st.ctypes.data, None) == bad_arg
    assert loop._reset(params.ctypes.data, 0, st.ctypes.data, chi.ctypes.data) == bad_arg
    assert st.tobytes() == state.tobytes()


@pytest.mark.parametrize("steps", [NAN, INF, -INF, -1.0, 0.5, 2.0**63, 1e300, -0.5])
def test_packed_step_rejects_steps_not_a_finite_nonnegative_integer_below_long_max(model, packed, steps):
    loop, params, state, chi, dchi, target = packed
    st = state.copy()
    st[loop.ctrl_layout.slice("steps")] = steps
    before = st.tobytes()
    out = np.zeros(loop.output_layout.size)
    assert loop.ctrl_step(params, st, chi, dchi, target, out) == STATUS["bad_argument"]
    assert st.tobytes() == before and not np.any(out)


@pytest.mark.parametrize("steps", [0.0, 12345.0, 2.0**62])
def test_packed_step_accepts_integer_steps(model, packed, steps):
    loop, params, state, chi, dchi, target = packed
    st = state.copy()
    st[loop.ctrl_layout.slice("steps")] = steps
    out = np.zeros(loop.output_layout.size)
    assert loop.ctrl_step(params, st, chi, dchi, target, out) == 0
    assert st[loop.ctrl_layout.slice("steps")][0] == steps + 1


def test_damped_pinv_rejects_null_pointers(model, packed):
    loop = packed[0]
    f = getattr(loop._lib, names.c_prefix(model.name) + "damped_pinv")
    vp = ctypes.c_void_p
    f.restype, f.argtypes = ctypes.c_int, [vp, ctypes.c_double, ctypes.c_double, vp, vp, vp]
    ng = 4 + model.n_joints
    J = np.zeros((ng, 6)).ravel()
    J[:] = np.eye(6, ng).ravel(order="F")
    Jinv = np.zeros(6 * ng)
    act, smin = ctypes.c_int(7), ctypes.c_double(7.0)
    ptrs = [J.ctypes.data, Jinv.ctypes.data, ctypes.addressof(act), ctypes.addressof(smin)]
    for i in range(4):
        a = list(ptrs)
        a[i] = None
        assert f(a[0], 0.01, 0.1, *a[1:]) == STATUS["bad_argument"], i
    assert not np.any(Jinv) and act.value == 7
    assert f(ptrs[0], 0.01, 0.1, *ptrs[1:]) == 0 and smin.value > 0.0


# --------------------------------------------------------------------------- firmware: host harness and Cortex-M4F


@pytest.fixture(scope="module")
def fw_dir(model):
    return Path(model.directory) / "firmware"


def harness_cases(model, traj):
    """Harness 'cases' input: every bad sample at a mid-flight state (limits tight and off), and its expectation."""
    res, chi, dchi, tgt = traj
    n = model.n_joints
    rng = np.random.default_rng(11)
    numbers, expect = [0], []
    for lim_name in ("none", "tight"):
        lim = LIMIT_SETS[lim_name]
        params = pack_params(model, res.gains, dt=res.scenario.control_period, limits=lim, options=res.options)
        for case, status in CASES.items():
            gamma_r = np.r_[chi[3][:4], chi[3][6:]] + rng.uniform(-0.05, 0.05, 4 + n)
            ints = rng.uniform(-0.5, 0.5, 4)
            bchi, bdchi, btgt = corrupt(case, chi[3], dchi[3], tgt)
            rate = btgt.rate if btgt.rate is not None else np.zeros(6)
            numbers += [*params, *bchi, *bdchi, *gamma_r, *ints, *btgt.x_ed, *rate, float(btgt.rate is not None),
                        *np.zeros(6 + n)]
            expect.append((case, status, lim, gamma_r, ints))
    numbers[0] = len(expect)
    return numbers, expect


@pytest.mark.parametrize("double", [True, False], ids=["double", "float"])
def test_firmware_harness_refuses_bad_input_under_sanitizers(model, fw_dir, traj, tmp_path, double):
    """ASan + UBSan: the struct API refuses each bad sample with its status, writes the safe command and does not
    touch the state (gamma_r and the integrals come back bit for bit)."""
    numbers, expect = harness_cases(model, traj)
    exe = build_harness(model, fw_dir, tmp_path, double=double)
    got = run_harness(exe, "cases", numbers)
    n = model.n_joints
    nu, ng, nq = 4 + n, 4 + n, 6 + n
    real = np.float64 if double else np.float32
    o_state = 1 + nu + ng + 2 + 3 + nq + 3
    for row, (case, status, lim, gamma_r, ints) in zip(got, expect):
        assert row[0] == status, case
        cmd = row[1:1 + nu]
        want, lo, hi = safe_command(model, lim, real)
        assert np.all(np.isfinite(cmd)) and np.all(cmd >= lo) and np.all(cmd <= hi), case
        np.testing.assert_allclose(cmd, want, rtol=1e-6 if not double else 0.0, err_msg=case)
        assert np.array_equal(row[1 + nu:1 + nu + ng], gamma_r.astype(real)), case  # out.gamma_r: the state's
        assert np.array_equal(row[o_state:o_state + ng + 4], np.r_[gamma_r, ints].astype(real)), case


@pytest.mark.parametrize("double", [False, True], ids=["float", "double"])
def test_firmware_packed_steps_check_is_ub_free_under_sanitizers(model, fw_dir, tmp_path, double):
    """The firmware's ctrl_step_packed with a hostile packed steps (NaN, inf, negative, 1e30, fractional) under
    UBSan: refused with STATUS_BAD_ARGUMENT, no undefined float-to-long conversion."""
    p = names.c_prefix(model.name)
    M = p.upper()
    src = tmp_path / "steps_main.c"
    src.write_text(f"""#include <stdio.h>
#include "{p}controller.h"
int main(void)
{{
    static const AMV_REAL bad[] = {{NAN, INFINITY, -INFINITY, AMV_R(-1.0), AMV_R(0.5), AMV_R(1e30), AMV_R(-0.5)}};
    {p}params p;
    AMV_REAL pv[{M}PARAMS_SIZE], st[{M}CTRL_STATE_SIZE], chi[{M}NQ] = {{0}}, dchi[{M}NQ] = {{0}};
    AMV_REAL tgt[{M}TARGET_SIZE] = {{0}}, out[{M}COMMAND_SIZE];
    unsigned k;
    int fails = 0;
    chi[2] = AMV_R(0.5);
    {p}params_pack({p}params_default(&p), pv);
    if ({p}ctrl_reset_packed(pv, {M}PARAMS_SIZE, st, chi)) return 3;
    for (k = 0; k < sizeof bad / sizeof bad[0]; ++k) {{
        st[{M}CTRL_STATE_STEPS] = bad[k];
        fails += {p}ctrl_step_packed(pv, {M}PARAMS_SIZE, st, chi, dchi, tgt, out) != {M}STATUS_BAD_ARGUMENT;
    }}
    st[{M}CTRL_STATE_STEPS] = AMV_R(3.0);
    fails += {p}ctrl_step_packed(pv, {M}PARAMS_SIZE, st, chi, dchi, tgt, out) != {M}STATUS_OK;
    fails += st[{M}CTRL_STATE_STEPS] != AMV_R(4.0);
    printf("%d\\n", fails);
    return fails != 0;
}}
""")
    exe = tmp_path / "steps"
    flags = ["-std=c99", "-Wall", "-Wextra", *SAN, "-fsanitize=float-cast-overflow", f"-D{M}PACKED_API", *(["-DAMV_USE_DOUBLE"] if double else [])]
    r = subprocess.run(["gcc", *flags, "-I", str(fw_dir), "-o", str(exe), *map(str, sorted(fw_dir.glob("*.c"))),
                        str(src), "-lm"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "0" and not r.stderr.strip(), (r.stdout, r.stderr[-2000:])


@needs_qemu
def test_cm4_refused_samples_leave_the_trajectory_bit_identical(model, fw_dir, traj, tmp_path):
    """On the emulated Cortex-M4F (float): bad samples inserted into a recorded trajectory get their status and the
    safe command, and every valid period's commands are bit for bit those of the run without them."""
    res, chi, dchi, tgt = traj
    x_ed = res.target
    inserted = {3: "nan_z", 6: "roll_172deg", 7: "inf_dq2", 10: "y_1e20", 14: "nan_theta"}
    rows_chi, rows_dchi, where = [], [], {}
    for k in range(len(chi)):
        if k in inserted:
            bchi, bdchi, _ = corrupt(inserted[k], chi[k], dchi[k], tgt)
            where[len(rows_chi)] = inserted[k]
            rows_chi.append(bchi)
            rows_dchi.append(bdchi)
        rows_chi.append(chi[k])
        rows_dchi.append(dchi[k])
    elf = build_cm4_program(model, fw_dir, tmp_path / "clean", x_ed, chi, dchi)
    status, text, err = run_qemu(elf)
    assert status == 0, err[-2000:]
    rc0, clean = parse_qemu_commands(text)
    elf = build_cm4_program(model, fw_dir, tmp_path / "bad", x_ed, np.array(rows_chi), np.array(rows_dchi))
    status, text, err = run_qemu(elf)
    assert status == 0, err[-2000:]
    rc, got = parse_qemu_commands(text)
    valid = [i for i in range(len(rows_chi)) if i not in where]
    assert np.all(rc0 == 0) and np.all(rc[valid] == 0) and np.array_equal(got[valid], clean)
    want, _, _ = safe_command(model, LIMIT_SETS["none"], np.float32)
    for i, case in where.items():
        assert rc[i] == BAD_MEASUREMENT, case
        assert np.array_equal(got[i], want.astype(np.float32).astype(float)), (case, got[i])


def test_rollout_stops_input_refused_on_a_target_the_controller_refuses(model):
    """A packed target past the controller's bounds (sim.run checks its own targets first) stops the
    rollout with input_refused after one row holding the safe command; nothing diverges silently."""
    from amv_codegen.sim import compiled_loop
    from amv_codegen.spec.config import Scenario

    loop = load_loop(model)
    scn = Scenario(duration=0.01)
    chi0 = np.zeros(model.nq)
    chi0[2] = 2.0
    params, config, sim, n = compiled_loop.prepare_run(loop, model, Gains(), scn, chi0, np.zeros(model.nq))
    tgt = pack_target(Target([0.5, 0.0, 1.5], [0.0, 0.5 * math.pi, 0.0]))  # pitch +-pi/2: refused
    log = loop.new_log(n)
    assert loop.rollout(params, config, tgt, sim, log, n) == "input_refused"
    rows = int(sim[loop.sim_layout.offsets["k"]])
    assert rows == 1 and log["thrust"][0] == model.total_mass * model.gravity_accel
    assert np.all(log["body_moment"][0] == 0.0) and np.all(log["joint_torque"][0] == 0.0)
