"""The processor-in-the-loop link's frames, written once: the Python side here, the C side generated from it.

A frame (all integers little endian)::

    offset  size  field
    0       2     sync  0xA5 0x5A
    2       1     type  (FRAME_TYPES)
    3       1     flags (0; reserved)
    4       2     seq   u16, the control period modulo 2**16 (HELLO/BYE: the next one)
    6       2     len   u16, payload bytes = 4 x the type's word count
    8       len   payload: 4-byte words (float32, or u32 / i32 where the layout says so)
    8+len   2     crc   CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over bytes 2 .. 8+len-1

The payload layouts (:func:`layouts`) take their sizes from :mod:`amv_codegen.contract.layouts`
(``PARAMS_SIZE``, the packed target, output and controller state) and the model (``NQ``, ``NR``);
:func:`config_header` writes them, with the frame constants, as the C macros of
``pil_config.h``, which the target program (``target/pil_main.c``) is compiled with.  The two sides
therefore cannot disagree on a size or an offset.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from amv_codegen.contract import layouts as contract_layouts
from amv_codegen.contract import names

__all__ = ["SYNC", "HEADER_BYTES", "CRC_BYTES", "FRAME_TYPES", "LINK_FLAGS", "FrameLayouts", "layouts", "crc16",
           "encode", "FrameDecoder", "config_header"]

SYNC = b"\xa5\x5a"
HEADER_BYTES = 8
CRC_BYTES = 2
#: frame types: host -> target below 0x80, target -> host above
FRAME_TYPES = {"HELLO": 0x01, "MEAS": 0x02, "BYE": 0x03, "READY": 0x81, "CMD": 0x82, "STATS": 0x83}
#: link flags of a period, bit values.  Set by the target in a CMD (CRC, FRAMING, SEQ_GAP) or by the
#: host (LOST: no reply in time; REPLY_CRC: the reply failed its CRC; STALE: a reply of an earlier
#: period arrived late and was discarded).  Any of CRC, FRAMING, LOST, REPLY_CRC means the period
#: flew the firmware's safe command.
LINK_FLAGS = {"CRC": 1 << 0, "FRAMING": 1 << 1, "SEQ_GAP": 1 << 2, "LOST": 1 << 3, "REPLY_CRC": 1 << 4,
              "STALE": 1 << 5}
SAFE_FLAGS = LINK_FLAGS["CRC"] | LINK_FLAGS["FRAMING"] | LINK_FLAGS["LOST"] | LINK_FLAGS["REPLY_CRC"]


@dataclass(frozen=True)
class Payload:
    """One payload layout: ``fields`` = ((name, kind, words), ...), kind ``"f32"``, ``"u32"`` or ``"i32"``."""

    name: str
    fields: tuple

    @property
    def words(self) -> int:
        return sum(w for _, _, w in self.fields)

    def offset(self, field: str) -> int:
        k = 0
        for name, _, w in self.fields:
            if name == field:
                return k
            k += w
        raise KeyError(field)

    def pack(self, values: dict) -> bytes:
        """The payload bytes of ``{field: value}`` (every field; scalars or arrays of the field's length)."""
        parts = []
        for name, kind, w in self.fields:
            v = np.atleast_1d(np.asarray(values[name]))
            if v.size != w:
                raise ValueError(f"{self.name}.{name}: {v.size} values, expected {w}")
            parts.append(v.astype({"f32": "<f4", "u32": "<u4", "i32": "<i4"}[kind]).tobytes())
        return b"".join(parts)

    def unpack(self, data: bytes) -> dict:
        """``{field: array}`` (float64 for f32 fields, int64 for the integer ones) of payload bytes."""
        if len(data) != 4 * self.words:
            raise ValueError(f"{self.name}: {len(data)} payload bytes, expected {4 * self.words}")
        out, k = {}, 0
        for name, kind, w in self.fields:
            a = np.frombuffer(data, dtype={"f32": "<f4", "u32": "<u4", "i32": "<i4"}[kind], count=w, offset=4 * k)
            out[name] = a.astype(float) if kind == "f32" else a.astype(np.int64)
            k += w
        return out


@dataclass(frozen=True)
class FrameLayouts:
    """The payloads of one model's link (sizes from the contract)."""

    nq: int
    nr: int
    params_size: int
    hello: Payload
    meas: Payload
    cmd: Payload
    bye: Payload
    stats: Payload

    def of(self, type_name: str) -> Payload:
        return {"HELLO": self.hello, "MEAS": self.meas, "BYE": self.bye, "READY": self.cmd, "CMD": self.cmd,
                "STATS": self.stats}[type_name]


def layouts(model) -> FrameLayouts:
    """The payload layouts of ``model``'s link.

    ``HELLO``: params (the packed parameters, ``PARAMS_SIZE``), chi0 (NQ).  ``MEAS``: chi, dchi (NQ
    each), target (the packed target: x_ed, dx_ed, has_rate).  ``CMD`` (and ``READY``, which carries
    the safe command): status (i32, the firmware's ``ctrl_step`` status), link_flags (u32),
    ticks (u32, SysTick ticks of the step), output (the packed command), state (the packed
    controller state after the step), and with rotors thrust (NR, N) and rotor_saturated (u32).
    ``STATS``: stack_bytes, max_ticks, min_ticks, frames_ok, frames_bad (u32).
    """
    n = int(model.n_joints)
    nq = 6 + n
    nr = int(getattr(model, "rotor_count", 0))
    n_inertial = 0 if getattr(model, "inertial", None) is None else len(model.inertial)
    params_size = int(contract_layouts.params_layout(n, n_inertial).size)
    target = contract_layouts.target_layout().size
    cmd = [("status", "i32", 1), ("link_flags", "u32", 1), ("ticks", "u32", 1),
           ("output", "f32", contract_layouts.output_layout(n).size),
           ("state", "f32", contract_layouts.ctrl_state_layout(n).size)]
    if nr:
        cmd += [("thrust", "f32", nr), ("rotor_saturated", "u32", 1)]
    return FrameLayouts(
        nq=nq, nr=nr, params_size=params_size,
        hello=Payload("hello", (("params", "f32", params_size), ("chi0", "f32", nq))),
        meas=Payload("meas", (("chi", "f32", nq), ("dchi", "f32", nq), ("target", "f32", target))),
        cmd=Payload("cmd", tuple(cmd)),
        bye=Payload("bye", (("reserved", "u32", 1),)),
        stats=Payload("stats", tuple((f, "u32", 1) for f in
                                     ("stack_bytes", "max_ticks", "min_ticks", "frames_ok", "frames_bad"))),
    )


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor); ``b"123456789"`` -> 0x29B1."""
    c = 0xFFFF
    for b in data:
        c ^= b << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) & 0xFFFF if c & 0x8000 else (c << 1) & 0xFFFF
    return c


def encode(type_name: str, seq: int, payload: bytes) -> bytes:
    """One frame: sync, header, ``payload``, CRC."""
    body = struct.pack("<BBHH", FRAME_TYPES[type_name], 0, seq & 0xFFFF, len(payload)) + payload
    return SYNC + body + struct.pack("<H", crc16(body))


@dataclass(frozen=True)
class Frame:
    """A received frame: ``type`` (name, or None if unknown), ``seq``, ``payload`` bytes, ``crc_ok``."""

    type: str | None
    seq: int
    payload: bytes
    crc_ok: bool


class FrameDecoder:
    """Frames out of a byte stream (resynchronising on the sync pair after garbage).

    ``max_payload`` bounds the length field, so a corrupted length never makes the decoder
    wait for bytes that are not coming.
    """

    def __init__(self, *, max_payload: int):
        self.max_payload = int(max_payload)
        self.buf = bytearray()
        self._names = {v: k for k, v in FRAME_TYPES.items()}

    def feed(self, data: bytes) -> list:
        self.buf += data
        frames = []
        while True:
            i = self.buf.find(SYNC)
            if i < 0:
                del self.buf[:max(0, len(self.buf) - 1)]  # keep a trailing 0xA5
                return frames
            del self.buf[:i]
            if len(self.buf) < HEADER_BYTES:
                return frames
            typ, _flags, seq, length = struct.unpack_from("<BBHH", self.buf, 2)
            if length > self.max_payload or length % 4:
                del self.buf[:2]  # not a frame: hunt for the next sync
                continue
            end = HEADER_BYTES + length + CRC_BYTES
            if len(self.buf) < end:
                return frames
            body = bytes(self.buf[2:HEADER_BYTES + length])
            (crc,) = struct.unpack_from("<H", self.buf, HEADER_BYTES + length)
            frames.append(Frame(self._names.get(typ), seq, bytes(self.buf[HEADER_BYTES:HEADER_BYTES + length]),
                                crc16(body) == crc))
            del self.buf[:end]


def config_header(model) -> str:
    """``pil_config.h`` of ``model``: its controller header, the frame constants and payload offsets, the h_* names."""
    lay = layouts(model)
    p = names.c_prefix(model.name)
    M = p.upper()
    lines = ["/* pil_config.h: generated by amv_codegen.pil.frame.config_header from the contract; do not edit. */",
             "#ifndef PIL_CONFIG_H", "#define PIL_CONFIG_H", f'#include "{p}controller.h"',
             f"#define PIL_NQ {M}NQ", f"#define PIL_NU {M}NU", f"#define PIL_NR {lay.nr}",
             f"#define PIL_PARAMS_SIZE {lay.params_size}",
             f"#define PIL_TARGET_SIZE {contract_layouts.target_layout().size}",
             f"#define PIL_OUTPUT_SIZE {lay.cmd.fields[3][2]}", f"#define PIL_STATE_SIZE {lay.cmd.fields[4][2]}",
             f"#define PIL_SYNC0 0x{SYNC[0]:02X}u", f"#define PIL_SYNC1 0x{SYNC[1]:02X}u",
             f"#define PIL_HEADER_BYTES {HEADER_BYTES}u", f"#define PIL_CRC_BYTES {CRC_BYTES}u"]
    lines += [f"#define PIL_T_{k} 0x{v:02X}u" for k, v in FRAME_TYPES.items()]
    lines += [f"#define PIL_FLAG_{k} 0x{v:02X}u" for k, v in LINK_FLAGS.items() if k in ("CRC", "FRAMING", "SEQ_GAP")]
    for tag, pay in (("HELLO", lay.hello), ("MEAS", lay.meas), ("CMD", lay.cmd), ("BYE", lay.bye),
                     ("STATS", lay.stats)):
        lines.append(f"#define PIL_{tag}_WORDS {pay.words}u")
        lines += [f"#define PIL_{tag}_{name.upper()} {pay.offset(name)}u" for name, _, _ in pay.fields]
    lines.append(f"#define PIL_MAX_WORDS {max(x.words for x in (lay.hello, lay.meas, lay.cmd, lay.stats))}u")
    # the controller's C names as the program's generic ones
    for t in ("params", "ctrl_state", "measurement", "target", "command"):
        lines.append(f"typedef {p}{t} pil_{t};")
    for f in ("params_unpack", "ctrl_reset", "ctrl_step", "target_unpack", "command_pack", "ctrl_state_pack"):
        lines.append(f"#define pil_{f} {p}{f}")
    if lay.nr:
        lines.append(f"#define pil_ctrl_step_rotors {p}ctrl_step_rotors")
    lines += ["#endif", ""]
    return "\n".join(lines)
