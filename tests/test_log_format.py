"""log.npz: the lossless codec (sim/logcodec.py) and the two formats of sim/logfile.py.

* The codec gives every array back bit for bit (NaN, -0.0, inf, integers, bools, empty shapes), picks
  a high delta order for smooth data and order 0 for white noise, and refuses damaged or edited data.
* A run's encoded log reads back (read_log) as the Result's arrays, with the redundant ones stored once
  or recomputed only when that is exact; the plain format is what np.load reads alone.
* A damaged, truncated, edited or newer file gives one LogFormatError naming the file.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import zipfile

import numpy as np
import pytest

from amv_codegen.sim import logfile, rundir
from amv_codegen.sim import logcodec
from amv_codegen.sim import run
from amv_codegen.spec.trajectory import CircleTrajectory


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a).tobytes()


@pytest.fixture(scope="module")
def short_run():
    """The paper's scenario for 0.3 s (301 rows), the true state measured."""
    return run(duration=0.3)


# --------------------------------------------------------------------------- codec


@pytest.mark.parametrize("array", [
    np.array([np.nan, -0.0, 0.0, np.inf, -np.inf, 1e308, -5e-324, 1.0]),
    np.zeros((0, 0)), np.zeros(0), np.zeros((4, 0)), np.zeros((0, 3)),
    np.array([np.iinfo(np.int64).min, np.iinfo(np.int64).max, 0, -1, 7], dtype=np.int64),
    np.array([True, False, True, True]),
    np.random.default_rng(1).normal(size=(20_000, 3)),
    np.cumsum(np.random.default_rng(2).normal(size=(30_000, 2)), axis=0),
    np.arange(12, dtype=np.int32).reshape(6, 2),
])
def test_codec_returns_every_bit(array):
    data, info = logcodec.encode(array)
    back = logcodec.decode(data, json.loads(json.dumps(info)))  # the description survives JSON
    assert back.dtype == array.dtype and back.shape == array.shape
    assert _bits(back) == _bits(array)


def test_codec_picks_a_high_order_for_smooth_columns_and_none_for_noise():
    t = np.linspace(0.0, 120.0, 120_001)
    smooth = np.column_stack([np.sin(0.3 * t), 1.0 + 0.01 * t ** 2])
    noise = np.random.default_rng(3).normal(size=(120_001, 1))
    _, info = logcodec.encode(smooth)
    assert min(info["orders"]) >= 2
    _, info = logcodec.encode(noise)
    assert info["orders"] == [0]
    data, _ = logcodec.encode(smooth)
    assert len(data) < 0.4 * smooth.nbytes


def test_codec_refuses_damaged_and_edited_streams():
    a = np.cumsum(np.random.default_rng(4).normal(size=(5000, 2)), axis=0)
    data, info = logcodec.encode(a)
    flipped = bytearray(data)
    flipped[len(data) // 3] ^= 0x40
    with pytest.raises(logcodec.CodecError):
        logcodec.decode(bytes(flipped), info)
    with pytest.raises(logcodec.CodecError, match="bytes of streams"):
        logcodec.decode(data[:-1], info)
    edits = [{"orders": [(info["orders"][0] + 1) % 4, info["orders"][1]]},  # decodes, to other numbers
             {"crc32": info["crc32"] ^ 1}, {"shape": [4999, 2]}, {"codec": "other"}, {"dtype": "<f4"}]
    for edit in edits:
        with pytest.raises(logcodec.CodecError):
            logcodec.decode(data, {**info, **edit})
    with pytest.raises(logcodec.CodecError, match="incomplete"):
        logcodec.decode(data, {k: v for k, v in info.items() if k != "sizes"})


# --------------------------------------------------------------------------- run logs


def test_encoded_log_reads_back_as_the_result_and_stores_the_redundant_arrays_once(short_run, tmp_path):
    rundir.write_run(short_run, tmp_path / "enc")
    rundir.write_run(short_run, tmp_path / "plain", log_format="plain")
    enc, meta = logfile.read_log(tmp_path / "enc")
    plain, meta_plain = logfile.read_log(tmp_path / "plain")
    assert list(enc) == list(plain) == list(logfile.LOG_ARRAYS)
    for name in logfile.LOG_ARRAYS:
        want = np.asarray(getattr(short_run, name))
        assert enc[name].dtype == want.dtype and _bits(enc[name]) == _bits(want), name
        assert _bits(plain[name]) == _bits(want), name
    assert meta["version"] == 2 and meta_plain["version"] == 1 and "storage" not in meta_plain
    stored = {k: v["stored"] for k, v in meta["storage"].items()}
    assert stored["chi_measured"] == stored["dchi_measured"] == "same"
    assert stored["ee_pos_err"] == stored["ee_euler_err"] == "derived"
    assert stored["chi"] == stored["ee_pos_ref"] == "encoded"
    # the metadata describes the arrays as the plain file's does
    assert meta["arrays"] == meta_plain["arrays"] and meta["target"] == meta_plain["target"]
    # the plain file is np.load's alone; the encoded one holds no array under a log array's name
    with np.load(tmp_path / "plain" / "log.npz") as z:
        assert set(z.files) == {*logfile.LOG_ARRAYS, logfile.LOG_METADATA_KEY}
        assert _bits(z["chi"]) == _bits(short_run.chi)
    with np.load(tmp_path / "enc" / "log.npz") as z:
        assert not set(z.files) & set(logfile.LOG_ARRAYS)
        assert {f for f in z.files if f != logfile.LOG_METADATA_KEY} == {
            n + logfile.ENCODED_SUFFIX for n, s in stored.items() if s == "encoded"}
    # (0.3 s only: the 120 s log shrinks 8-fold, BENCHMARKS.md)
    assert (tmp_path / "enc" / "log.npz").stat().st_size < 0.6 * (tmp_path / "plain" / "log.npz").stat().st_size


def test_arrays_that_are_not_redundant_are_encoded_not_recomputed(short_run, tmp_path):
    res = copy.deepcopy(short_run)
    res.chi_measured = res.chi_measured.copy()
    res.chi_measured[7, 2] += 1e-12  # what [sensing] noise does: no longer the true state
    res.ee_pos_err = res.ee_pos_err.copy()
    res.ee_pos_err[5, 0] = np.nan  # not what the reference and the EE pose give
    res.ee_euler_err = -0.0 * res.ee_euler_err  # signed zeros must survive too
    rundir.write_run(res, tmp_path)
    arrays, meta = logfile.read_log(tmp_path)
    for name in ("chi_measured", "ee_pos_err", "ee_euler_err"):
        assert meta["storage"][name]["stored"] == "encoded", name
        assert _bits(arrays[name]) == _bits(getattr(res, name)), name
    assert meta["storage"]["dchi_measured"]["stored"] == "same"


def test_a_trajectory_run_logs_its_reference_and_the_errors_against_it(model, tmp_path):
    circle = CircleTrajectory(center=(0.77587, 0.5, 1.3816), radius=0.1, period=4.0)
    res = run(model=model, trajectory=circle, duration=0.5)
    np.testing.assert_array_equal(res.ee_pos_ref, res.reference[:, :3])
    np.testing.assert_array_equal(res.ee_euler_ref, res.reference[:, 3:])
    assert np.ptp(res.ee_pos_ref[:, 1]) > 0.01  # the reference moves
    rundir.write_run(res, tmp_path)
    arrays, meta = logfile.read_log(tmp_path)
    for name in ("ee_pos_ref", "ee_euler_ref", "ee_pos_err", "ee_euler_err"):
        assert _bits(arrays[name]) == _bits(getattr(res, name)), name
    assert meta["storage"]["ee_pos_err"]["stored"] == "derived"
    np.testing.assert_array_equal(arrays["ee_pos_ref"] - arrays["ee_pos"], arrays["ee_pos_err"])


def test_a_set_point_run_logs_its_target_as_the_reference(short_run):
    n = short_run.t.size
    np.testing.assert_array_equal(short_run.ee_pos_ref, np.tile(short_run.target[:3], (n, 1)))
    np.testing.assert_array_equal(short_run.ee_euler_ref, np.tile(short_run.target[3:], (n, 1)))


def _corrupt(tmp_path, short_run, how) -> str:
    out = tmp_path / how
    rundir.write_run(short_run, out)
    path = out / "log.npz"
    raw = bytearray(path.read_bytes())
    if how == "flipped":  # a bit inside chi's member: the zip CRC (or zlib, or the values' CRC) notices
        with zipfile.ZipFile(path) as zf:
            info = zf.getinfo("chi" + logfile.ENCODED_SUFFIX + ".npy")
        raw[info.header_offset + 30 + len(info.filename) + 200] ^= 0x10
        path.write_bytes(bytes(raw))
    elif how == "truncated":
        path.write_bytes(bytes(raw[: len(raw) // 2]))
    elif how == "not_a_zip":
        path.write_text("hello")
    else:  # the metadata rewritten: a consistent zip whose description no longer fits its data
        arrays, meta = logfile.read_log(path)
        with np.load(path) as z:
            members = {k: z[k] for k in z.files if k != logfile.LOG_METADATA_KEY}
        if how == "edited_order":
            meta["storage"]["chi"]["orders"][0] = (meta["storage"]["chi"]["orders"][0] + 1) % 4
        elif how == "edited_derived":
            meta["storage"]["ee_pos_err"]["crc32"] ^= 1
        elif how == "missing_member":
            members.pop("dchi" + logfile.ENCODED_SUFFIX)
        elif how == "newer":
            meta["version"] = 3
        members[logfile.LOG_METADATA_KEY] = np.array(json.dumps(meta))
        with open(path, "wb") as fh:
            np.savez(fh, **members)
    return str(path)


@pytest.mark.parametrize("how", ["flipped", "truncated", "not_a_zip", "edited_order", "edited_derived",
                                 "missing_member", "newer"])
def test_a_damaged_or_edited_log_is_refused_in_one_line(short_run, tmp_path, how):
    path = _corrupt(tmp_path, short_run, how)
    with pytest.raises(logfile.LogFormatError) as info:
        logfile.read_log(path)
    message = str(info.value)
    assert "\n" not in message and repr(path) in message
    if how == "newer":
        assert "version 3" in message
    elif how in ("edited_order", "edited_derived", "missing_member"):
        assert ("'chi'" in message or "'ee_pos_err'" in message or "'dchi'" in message)


def test_write_run_refuses_an_unknown_log_format_before_writing(short_run, tmp_path):
    with pytest.raises(ValueError, match="log_format"):
        rundir.write_run(short_run, tmp_path / "never", log_format="parquet")
    assert not (tmp_path / "never").exists()


def test_encoded_log_of_a_run_with_no_rows(tmp_path, short_run):
    res = copy.deepcopy(short_run)
    for f in dataclasses.fields(res):
        value = getattr(res, f.name)
        if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == short_run.t.size:
            setattr(res, f.name, value[:0])
    rundir.write_run(res, tmp_path)
    arrays, _ = logfile.read_log(tmp_path)
    assert arrays["t"].shape == (0,) and arrays["chi"].shape == (0, 8) and arrays["ee_pos_ref"].shape == (0, 3)
