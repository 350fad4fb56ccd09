"""Processor-in-the-loop (amv_codegen.pil): the float firmware on the emulated Cortex-M4F flies the simulator's plant.

* The frames: CRC-16/CCITT-FALSE, encode/decode, resynchronisation, the C header's sizes.
* Lockstep runs (short: each period is a round trip through QEMU's UART, some 10-50 ms here):
  the PIL trajectory equals the host run of the same float firmware build (``run_with_firmware``)
  to 1e-6 m on both plants (bit for bit, measured), the timing and stack reported from the target.
  The 20 s proof of both plants is ``python -m bench.pil`` (BENCHMARKS.md).
* Link faults: lost, corrupted and corrupted-reply frames are flagged and fly the firmware's safe
  command; a target that stops answering stops the run with one clear error.
* ``amv-pil``: a run directory marked as processor-in-the-loop; bad input is one line, exit 2.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from amv_codegen.pil import LinkFaults, PILLinkError, run_pil
from amv_codegen.pil import frame
from amv_codegen.pil.frame import LINK_FLAGS
from amv_codegen.sim import run
from amv_codegen.sim.firmware import run_with_firmware

ROOT = Path(__file__).resolve().parents[1]
needs_target = pytest.mark.tools("gcc", "arm-none-eabi-gcc", "qemu-system-arm")


# --------------------------------------------------------------------------- frames


def test_crc16_is_ccitt_false():
    assert frame.crc16(b"123456789") == 0x29B1


def test_frames_round_trip_and_the_decoder_resynchronises_after_garbage(model):
    lay = frame.layouts(model)
    rng = np.random.default_rng(7)
    vals = {"chi": rng.normal(size=lay.nq), "dchi": rng.normal(size=lay.nq), "target": rng.normal(size=13)}
    a = frame.encode("MEAS", 41, lay.meas.pack(vals))
    b = frame.encode("MEAS", 42, lay.meas.pack(vals))
    bad = bytearray(b)
    bad[frame.HEADER_BYTES + 5] ^= 0x01
    dec = frame.FrameDecoder(max_payload=4 * lay.meas.words)
    # garbage, a sync pair with an impossible length, a frame split across two reads, a corrupted frame
    got = dec.feed(b"\x00\xa5\x5a\x02\x00\x01\x00\xff\xff" + a[:11]) + dec.feed(a[11:] + bytes(bad))
    assert [(f.type, f.seq, f.crc_ok) for f in got] == [("MEAS", 41, True), ("MEAS", 42, False)]
    back = lay.meas.unpack(got[0].payload)
    np.testing.assert_array_equal(back["chi"], vals["chi"].astype(np.float32))


def test_the_c_header_carries_the_python_layouts(quadx):
    lay = frame.layouts(quadx)
    text = frame.config_header(quadx)
    assert f"#define PIL_CMD_WORDS {lay.cmd.words}u" in text
    assert f"#define PIL_CMD_THRUST {lay.cmd.offset('thrust')}u" in text
    assert f"#define PIL_HELLO_CHI0 {lay.params_size}u" in text
    assert "#define PIL_NR 4" in text and "pil_ctrl_step_rotors" in text


# --------------------------------------------------------------------------- lockstep runs


@pytest.fixture(scope="module")
def ideal_pil(model):
    return run_pil(model=model, duration=0.25)


@needs_target
def test_pil_run_equals_the_host_float_firmware_run(model, ideal_pil):
    rp = ideal_pil
    rf = run_with_firmware(model=model, duration=0.25)
    rc = run(model=model, duration=0.25)
    assert rp.status == rf.status == "ok" and rp.t.shape == rf.t.shape
    assert np.linalg.norm(rp.ee_pos - rf.ee_pos, axis=1).max() <= 1e-6  # 0.0 measured
    assert np.linalg.norm(rp.ee_pos - rc.ee_pos, axis=1).max() <= 1e-3
    assert np.abs(rp.thrust - rf.thrust).max() <= 1e-6
    assert rp.final_state.steps == rf.final_state.steps


@needs_target
def test_pil_reports_the_targets_step_timing_and_stack(ideal_pil):
    s = ideal_pil.summary()
    pil = s["processor_in_the_loop"]
    assert "processor-in-the-loop" in " ".join(s["notes"])
    instr = ideal_pil.pil["instructions"]
    assert instr.shape == ideal_pil.t.shape and np.all(instr > 0)
    # the exec-trace count of tests/test_firmware.py is 5000..6000 per step; SysTick resolves 40 instructions
    assert 5000 <= pil["timing"]["instructions_per_step_min"] and pil["timing"]["instructions_per_step_max"] <= 6500
    assert 0.0 < pil["budget"]["load_max"] < 0.1 and pil["budget"]["clock_hz"] == 168_000_000
    assert 500 < pil["stack_high_water_bytes"] < 4096
    assert pil["safe_command_periods"] == 0 and not np.any(ideal_pil.pil["link_flags"])


@needs_target
def test_the_firmware_rotor_thrusts_fly_the_rotor_plant(quadx):
    rp = run_pil(model=quadx, duration=0.2)
    rf = run_with_firmware(model=quadx, duration=0.2, rotor_outputs=True)
    assert rp.status == "ok" and rp.actuation == "rotors"
    np.testing.assert_array_equal(rp.rotor_thrust_cmd, rp.pil["thrust"])  # the plant's thrust commands are the target's
    assert np.linalg.norm(rp.ee_pos - rf.ee_pos, axis=1).max() <= 1e-6
    pil = rp.summary()["processor_in_the_loop"]
    assert pil["step"] == "ctrl_step_rotors" and pil["timing"]["instructions_per_step_max"] <= 8000


@needs_target
def test_pil_flies_the_runs_conditions(model):
    """Wind, drag and seeded sensor noise act on the PIL run's plant as on the host firmware run's (the one plant loop)."""
    cond = {"wind": {"kind": "constant", "velocity": [3.0, 0.0, 0.0]}, "drag": {"coefficients": [0.3, 0.3, 0.3]},
            "sensing": {"position": 0.002, "attitude": 0.001, "velocity": 0.005, "angular_rate": 0.003, "seed": 4}}
    rp = run_pil(model=model, duration=0.1, conditions=cond)
    rf = run_with_firmware(model=model, duration=0.1, conditions=cond)
    ideal = run_with_firmware(model=model, duration=0.1)
    assert rp.status == "ok" and np.abs(rp.chi_measured - rp.chi).max() > 1e-4  # the noise is there
    assert np.linalg.norm(rp.ee_pos - rf.ee_pos, axis=1).max() <= 1e-6
    assert np.abs(rp.chi - ideal.chi).max() > 1e-6  # and the wind


def test_host_rotor_outputs_are_the_firmware_allocation(quadx):
    """run_with_firmware(rotor_outputs=True): the plant's thrust commands are ctrl_step_rotors' (float), not Python's."""
    rf = run_with_firmware(model=quadx, duration=0.05, rotor_outputs=True)
    rp = run_with_firmware(model=quadx, duration=0.05)
    assert rf.rotor_thrust_cmd.dtype == float
    dev = np.abs(rf.rotor_thrust_cmd - rp.rotor_thrust_cmd).max()
    assert 0.0 < dev < 1e-4  # float allocation against the double one of the same commands


# --------------------------------------------------------------------------- link faults


@needs_target
def test_lost_and_corrupted_frames_are_flagged_and_fly_the_safe_command(model):
    faults = LinkFaults(drop_periods=(5,), corrupt_periods=(12,), corrupt_reply_periods=(20,))
    r = run_pil(model=model, duration=0.04, faults=faults, timeout=0.3)
    assert r.status == "ok" and r.t.size == 41  # the run completes
    flags = r.pil["link_flags"]
    assert flags[5] & LINK_FLAGS["LOST"] and flags[6] & LINK_FLAGS["SEQ_GAP"]
    assert flags[12] & LINK_FLAGS["CRC"] and flags[20] & LINK_FLAGS["REPLY_CRC"]
    assert set(np.nonzero(flags & frame.SAFE_FLAGS)[0]) == {5, 12, 20}
    hover = model.total_mass * model.gravity_accel
    for k in (5, 12, 20):  # the firmware's safe command: hover thrust, no torques
        assert r.thrust[k] == pytest.approx(hover, rel=1e-6)
        assert np.all(r.body_moment[k] == 0.0) and np.all(r.joint_torque[k] == 0.0)
    assert r.thrust[4] != pytest.approx(hover, rel=1e-6)
    s = r.summary()["processor_in_the_loop"]
    assert s["safe_command_periods"] == 3 and s["link_flag_periods"]["LOST"] == 1
    assert s["target_frames_bad"] == 1  # the corrupted measurement; the lost one never reached it


@needs_target
def test_a_late_reply_is_discarded_as_stale_and_its_period_flies_the_safe_command(model):
    r = run_pil(model=model, duration=0.02, faults=LinkFaults(late_periods=(7,)), timeout=1.0)
    flags = r.pil["link_flags"]
    assert r.status == "ok" and flags[7] == LINK_FLAGS["LOST"] and flags[8] == LINK_FLAGS["STALE"]
    assert np.count_nonzero(flags) == 2
    assert r.thrust[7] == pytest.approx(model.total_mass * model.gravity_accel, rel=1e-6)
    assert r.thrust[8] != pytest.approx(model.total_mass * model.gravity_accel, rel=1e-6)  # its own reply flew


@needs_target
def test_a_target_that_stops_answering_stops_the_run(model):
    with pytest.raises(PILLinkError, match="no reply from the target for 2 control periods"):
        run_pil(model=model, duration=0.05, faults=LinkFaults(drop_periods=(3, 4)), timeout=0.2, max_lost=2)


def test_link_faults_are_validated():
    with pytest.raises(ValueError, match="LinkFaults.drop"):
        LinkFaults(drop=1.5)
    with pytest.raises(ValueError, match="LinkFaults.corrupt_periods"):
        LinkFaults(corrupt_periods=(-1,))


# --------------------------------------------------------------------------- the command line


@needs_target
def test_amv_pil_writes_a_run_directory_marked_pil(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "amv_codegen.pil", "--duration", "0.05", "--out", str(out),
                        "--no-plots", "--quiet"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["processor_in_the_loop"]["periods"] == 51
    assert {"log.npz", "pil.npz", "replay.html", "summary.json"} <= {p.name for p in out.iterdir()}
    with np.load(out / "pil.npz") as z:
        assert z["instructions"].shape == (51,) and z["link_flags"].sum() == 0
    assert "pil.npz" in json.loads((out / "RUN.json").read_text())["files"]


def test_amv_pil_bad_input_is_one_line_and_exit_2(tmp_path):
    r = subprocess.run([sys.executable, "-m", "amv_codegen.pil", "--drop", "1.5", "--out", str(tmp_path / "x")],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "error:" in r.stderr
    assert "--drop" in r.stderr and "1.5" in r.stderr
    assert not (tmp_path / "x").exists()
