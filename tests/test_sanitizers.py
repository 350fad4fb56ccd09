"""The host C (generated kernels, controller, rollout and the hand-written csrc/batch.c) under ASan and UBSan.

A small driver runs three closed-loop scenarios (2,000 control periods each, every log buffer on)
through ``amv_batch_rollout`` on two threads, with the packed inputs the Python runtime builds,
compiled by gcc and by clang with ``-fsanitize=address,undefined -fno-sanitize-recover=all``: any
out-of-bounds access, use of uninitialised heap memory reported by ASan, leak, or undefined
behaviour ends the program with a non-zero status.  Its final states must equal the runtime's
(the same C, built the usual way).  The firmware build has its own sanitizer runs (test_firmware.py).
"""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from amv_codegen.contract import layouts, names
from amv_codegen.laws.hierarchy import Target
from amv_codegen.runtime.compiled import CSRC
from amv_codegen.runtime.loop import load_loop, loop_sources, pack_target
from amv_codegen.sim import run_batch
from amv_codegen.sim.compiled_loop import prepare_run
from amv_codegen.sim.core import _initial_state
from amv_codegen.spec.config import config_from_spec

SAN = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g", "-O1",
       "-ffp-contract=off")
TARGETS = ([0.77587, 0.5, 1.3816], [0.70, 0.45, 1.30, 0.2, 0.0, 0.0], [0.80, 0.55, 1.42])
PERIODS = 2000


def _c_array(name: str, values) -> str:
    body = ", ".join(repr(float(v)) if np.isfinite(v) else ("HUGE_VAL" if v > 0 else "-HUGE_VAL") for v in values)
    return f"static const double {name}[{max(1, len(values))}] = {{{body}}};\n"


def _driver(model) -> tuple[str, np.ndarray]:
    """The driver's C source and the initial sim rows (3, n_sim) it starts from."""
    cfg = config_from_spec(model.spec)
    scn = cfg.scenario.__class__(**{**cfg.scenario.as_dict(), "duration": (PERIODS - 1) * cfg.scenario.control_period})
    loop = load_loop(model)
    chi0, dchi0 = _initial_state(scn, model.n_joints, None)
    params, config, sim0, n_periods = prepare_run(loop, model, cfg.gains, scn, chi0, dchi0)
    targets = np.array([pack_target(Target(t[:3], t[3:] if len(t) == 6 else scn.ee_euler_desired)) for t in TARGETS])
    sizes = layouts.symbolic_sizes(model.n_joints)
    cols = [f.cols if isinstance(f.cols, int) else sizes[f.cols] for f in layouts.LOG_FIELDS]
    elem = {"double": "sizeof(double)", "int": "sizeof(int)", "unsigned long": "sizeof(unsigned long)"}
    src = ["#include <math.h>\n#include <stdio.h>\n#include <stdlib.h>\n",
           f'#include "{names.c_prefix(model.name)}rollout.h"\n',
           "int amv_batch_rollout(void*, long, int, const double*, long, long, const double*, long, "
           "const double*, long, const double* const*, const long*, const double* const*, const double* const*, "
           "long, double*, long, long, void* const*, long, long, int*);\n",
           _c_array("params", params), _c_array("config", config), _c_array("targets", targets.ravel()),
           _c_array("sim0", sim0)]
    n_log = len(layouts.LOG_FIELDS)
    src.append(f"""
int main(void)
{{
    enum {{ N = {len(TARGETS)}, NSIM = {sim0.size}, NT = {targets.shape[1]}, NLOG = {n_log}, ROWS = {n_periods} }};
    static const long cols[NLOG] = {{{", ".join(map(str, cols))}}};
    static const size_t elem[NLOG] = {{{", ".join(elem[f.ctype] for f in layouts.LOG_FIELDS)}}};
    double sim[N * NSIM];
    void* logs[N * NLOG];
    int status[N], i, j, rc;
    for (i = 0; i < N; ++i) {{
        for (j = 0; j < NSIM; ++j) sim[i * NSIM + j] = sim0[j];
        for (j = 0; j < NLOG; ++j) logs[i * NLOG + j] = calloc((size_t)ROWS * (size_t)(cols[j] ? cols[j] : 1), elem[j]);
    }}
    rc = amv_batch_rollout((void*){names.c_prefix(model.name)}rollout_packed, N, 2, params, (long)(sizeof params / sizeof *params), 0,
                           config, 0, targets, NT, 0, 0, 0, 0, 0, sim, NSIM, ROWS, logs, NLOG, ROWS, status);
    if (rc < 1) return 10;
    for (i = 0; i < N; ++i) {{
        if (status[i] != 0) return 20 + i;
        for (j = 0; j < NSIM; ++j) printf("%.17g%c", sim[i * NSIM + j], j + 1 < NSIM ? ' ' : '\\n');
        for (j = 0; j < NLOG; ++j) free(logs[i * NLOG + j]);
    }}
    return 0;
}}
""")
    return "".join(src), sim0


@pytest.mark.tools("nm")
@pytest.mark.parametrize("cc", [pytest.param("gcc", marks=pytest.mark.tools("gcc")),
                                pytest.param("clang", marks=pytest.mark.tools("clang"))])
def test_host_closed_loop_and_batch_runner_are_clean_under_asan_and_ubsan(model, tmp_path, cc):
    text, _ = _driver(model)
    driver = tmp_path / "driver.c"
    driver.write_text(text)
    exe = tmp_path / "driver"
    subprocess.run([cc, "-std=c99", *SAN, f"-I{model.directory}", str(driver), str(CSRC / "batch.c"),
                    *map(str, loop_sources(model)), "-lm", "-lpthread", "-o", str(exe)], check=True,
                   capture_output=True, text=True)
    symbols = subprocess.run(["nm", str(exe)], capture_output=True, text=True, check=True).stdout
    assert "__asan" in symbols and "__ubsan" in symbols  # the sanitizers are really in
    proc = subprocess.run([str(exe)], capture_output=True, text=True, timeout=600,
                          env={"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0", "UBSAN_OPTIONS": "print_stacktrace=1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "runtime error" not in proc.stderr and "ERROR: AddressSanitizer" not in proc.stderr
    states = np.array([[float(x) for x in line.split()] for line in proc.stdout.splitlines()])
    # the same runs through the runtime (the usual -O3 build): the same final states
    cfg = config_from_spec(model.spec)
    ref = run_batch(model=model, targets=[list(t) for t in TARGETS],
                    duration=(PERIODS - 1) * cfg.scenario.control_period, threads=2)
    nq = model.nq
    np.testing.assert_allclose(states[:, :nq], ref.chi, rtol=0, atol=1e-12)
    np.testing.assert_allclose(states[:, nq:2 * nq], ref.dchi, rtol=0, atol=1e-12)


GENERAL_PERIODS = 500
CIRCLE = {"kind": "circle", "center": [0.77587, 0.5, 1.3816], "radius": 0.1, "period": 0.5}
WINDY = {"wind": {"kind": "dryden", "velocity": [3.0, 0.0, 0.0], "intensity": [1.0, 0.8, 0.5], "seed": 1},
         "drag": {"coefficients": [0.1, 0.1, 0.2]},
         "sensing": {"position": 0.001, "velocity": 0.01, "seed": 2, "quantum": {"position": 1e-4}},
         "fault": [{"kind": "force", "t": 0.1, "duration": 0.2, "force": [0.0, 1.0, 0.0]}]}


def _general_driver(model) -> tuple[str, list, list]:
    """A driver of ``amv_batch_rollout`` with per-run references and conditions: run 0 on a trajectory, run 1 under conditions, run 2 both.

    Every per-run array is a static array of exactly its size (ASan instruments globals).
    """
    from amv_codegen.runtime.loop import pack_reference
    from amv_codegen.sim.conditions import prepare
    from amv_codegen.spec.conditions import conditions_from_dict
    from amv_codegen.spec.trajectory import trajectory_from_dict

    cfg = config_from_spec(model.spec)
    scn = cfg.scenario.__class__(**{**cfg.scenario.as_dict(),
                                    "duration": (GENERAL_PERIODS - 1) * cfg.scenario.control_period})
    loop = load_loop(model)
    chi0, dchi0 = _initial_state(scn, model.n_joints, None)
    params, config, sim0, n_periods = prepare_run(loop, model, cfg.gains, scn, chi0, dchi0)
    target = pack_target(Target(scn.ee_position_desired, scn.ee_euler_desired))
    x, dx = trajectory_from_dict(CIRCLE).sample(np.arange(n_periods) * scn.control_period)
    ref = pack_reference(x, dx)
    scalars, arrays, _ = prepare(conditions_from_dict(WINDY), n_periods=n_periods, control_period=scn.control_period,
                                 n_joints=model.n_joints).c_arguments(model.nq)
    sizes = layouts.symbolic_sizes(model.n_joints)
    cols = [f.cols if isinstance(f.cols, int) else sizes[f.cols] for f in layouts.LOG_FIELDS]
    elem = {"double": "sizeof(double)", "int": "sizeof(int)", "unsigned long": "sizeof(unsigned long)"}
    src = ["#include <math.h>\n#include <stdio.h>\n#include <stdlib.h>\n",
           f'#include "{names.c_prefix(model.name)}rollout.h"\n',
           "int amv_batch_rollout(void*, long, int, const double*, long, long, const double*, long, "
           "const double*, long, const double* const*, const long*, const double* const*, const double* const*, "
           "long, double*, long, long, void* const*, long, long, int*);\n",
           _c_array("params", params), _c_array("config", config), _c_array("target", target),
           _c_array("sim0", sim0), _c_array("ref", ref.ravel()), _c_array("scalars", scalars)]
    names_c = []
    for j, a in enumerate(arrays):
        if a is None:
            names_c.append("0")
        else:
            src.append(_c_array(f"cond{j}", a.ravel()))
            names_c.append(f"cond{j}")
    n_log = len(layouts.LOG_FIELDS)
    src.append(f"""
int main(void)
{{
    enum {{ N = 3, NSIM = {sim0.size}, NLOG = {n_log}, ROWS = {n_periods}, NARR = {len(arrays)} }};
    static const long cols[NLOG] = {{{", ".join(map(str, cols))}}};
    static const size_t elem[NLOG] = {{{", ".join(elem[f.ctype] for f in layouts.LOG_FIELDS)}}};
    const double* refs[N] = {{ ref, 0, ref }};
    const long ref_rows[N] = {{ ROWS, 0, ROWS }};
    const double* sc[N] = {{ 0, scalars, scalars }};
    const double* arr[NARR * N] = {{ {", ".join(["0"] * len(arrays))}, {", ".join(names_c)}, {", ".join(names_c)} }};
    double sim[N * NSIM];
    void* logs[N * NLOG];
    int status[N], i, j, rc;
    for (i = 0; i < N; ++i) {{
        for (j = 0; j < NSIM; ++j) sim[i * NSIM + j] = sim0[j];
        for (j = 0; j < NLOG; ++j) logs[i * NLOG + j] = calloc((size_t)ROWS * (size_t)(cols[j] ? cols[j] : 1), elem[j]);
    }}
    rc = amv_batch_rollout((void*){names.c_prefix(model.name)}rollout_packed, N, 2, params,
                           (long)(sizeof params / sizeof *params), 0, config, 0, target, 0, refs, ref_rows,
                           sc, arr, NARR, sim, NSIM, ROWS, logs, NLOG, ROWS, status);
    if (rc < 1) return 10;
    for (i = 0; i < N; ++i) {{
        if (status[i] != 0) return 20 + i;
        for (j = 0; j < NSIM; ++j) printf("%.17g%c", sim[i * NSIM + j], j + 1 < NSIM ? ' ' : '\\n');
        for (j = 0; j < NLOG; ++j) free(logs[i * NLOG + j]);
    }}
    return 0;
}}
""")
    return "".join(src), [CIRCLE, None, CIRCLE], [None, WINDY, WINDY]


@pytest.mark.parametrize("cc", [pytest.param("gcc", marks=pytest.mark.tools("gcc")),
                                pytest.param("clang", marks=pytest.mark.tools("clang"))])
def test_batch_runner_with_references_and_conditions_is_clean_under_asan_and_ubsan(model, tmp_path, cc):
    text, trajectories, conditions = _general_driver(model)
    driver = tmp_path / "driver.c"
    driver.write_text(text)
    exe = tmp_path / "driver"
    subprocess.run([cc, "-std=c99", *SAN, f"-I{model.directory}", str(driver), str(CSRC / "batch.c"),
                    *map(str, loop_sources(model)), "-lm", "-lpthread", "-o", str(exe)], check=True,
                   capture_output=True, text=True)
    proc = subprocess.run([str(exe)], capture_output=True, text=True, timeout=600,
                          env={"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0", "UBSAN_OPTIONS": "print_stacktrace=1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "runtime error" not in proc.stderr and "ERROR: AddressSanitizer" not in proc.stderr
    states = np.array([[float(x) for x in line.split()] for line in proc.stdout.splitlines()])
    cfg = config_from_spec(model.spec)
    ref = run_batch(model=model, targets=[None] * 3, trajectories=trajectories, conditions=conditions,
                    duration=(GENERAL_PERIODS - 1) * cfg.scenario.control_period, threads=2)
    nq = model.nq
    assert len({tuple(r) for r in ref.chi}) == 3  # three different flights
    np.testing.assert_allclose(states[:, :nq], ref.chi, rtol=0, atol=1e-12)
    np.testing.assert_allclose(states[:, nq:2 * nq], ref.dchi, rtol=0, atol=1e-12)
