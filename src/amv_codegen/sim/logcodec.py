"""The lossless codec of ``log.npz`` (format version 2): integer deltas, byte planes, zlib.

A run's log is smooth in time: consecutive rows of ``chi``, ``ee_pos``, the
commands ... differ in their last bits only.  Each column of an array is
encoded on its own, as follows (numpy and the standard library's ``zlib``
only, so any numpy can read it back):

1. **Bit patterns.**  The column's values are reinterpreted as little-endian
   signed integers of their own width (float64 -> int64 bit patterns; an
   integer column as it is; a bool column as int8), so nothing is rounded:
   every bit, NaNs and signed zeros included, comes back.
2. **Integer delta of order d** (``d`` in 0..3, chosen per column): ``d``
   times, every entry but the first is replaced by its difference to the
   previous one, in wrap-around integer arithmetic (``r[1:] = diff(r)``).
   The first ``d`` entries keep the lower-order differences, so ``d``
   cumulative sums (again wrapping) invert it exactly.  A smooth signal's
   second or third difference is a small integer: its high bytes are 0 or
   0xFF.
3. **Byte planes.**  The ``n`` residuals of ``w`` bytes are written plane
   by plane: all the least significant bytes, then all the second bytes,
   ..., the most significant ones last (the ``(n, w) -> (w, n)``
   transpose).  The planes of the high bytes are long runs.
4. **zlib** (level :data:`ZLIB_LEVEL`) of those ``w n`` bytes: one zlib
   stream per column.

The order ``d`` of a column is the one whose zlib stream is shortest on a
sample of the column (:func:`choose_order`: :data:`SAMPLE_CHUNKS` chunks of
:data:`SAMPLE_ROWS` rows spread over the run); the decoder needs only the
order, stored with the stream.  On the paper's 120 s run (120 001 rows,
39 columns of non-redundant float64 data, 37.4 MB) this gives 7.2 MB; a
fixed order 2 gives 9.9 MB, order 1 14.8 MB, plain byte planes 21.4 MB.

:func:`encode` returns the concatenated streams of an array's columns and
their description (``dtype``, ``shape``, per-column ``orders`` and
``sizes``, the ``crc32`` of the array's raw little-endian bytes);
:func:`decode` inverts it and checks the sizes and the CRC, so a damaged or
edited file is refused with :class:`CodecError` instead of giving other
numbers.  :mod:`amv_codegen.sim.logfile` stores these streams in ``log.npz``.
"""

from __future__ import annotations

import zlib
from typing import Any

import numpy as np

__all__ = ["CODEC", "ZLIB_LEVEL", "MAX_ORDER", "SAMPLE_CHUNKS", "SAMPLE_ROWS", "CodecError", "choose_order",
           "encode", "decode", "raw_crc32"]

#: The codec's name in the log's metadata.
CODEC = "delta-planes-zlib"
#: zlib level of the streams (1: fastest; higher levels gain little on these bytes for several times the time).
ZLIB_LEVEL = 1
#: Largest ratio of inflated to deflated size zlib can reach (1032:1, with a margin): what bounds a
#: column's rows before its stream is inflated.
DEFLATE_MAX_RATIO = 1040
#: Highest delta order tried.
MAX_ORDER = 3
#: The order of a column is chosen on this many chunks ...
SAMPLE_CHUNKS = 4
#: ... of this many consecutive rows (a column of at most ``SAMPLE_CHUNKS * SAMPLE_ROWS`` rows is tried whole).
SAMPLE_ROWS = 512


class CodecError(ValueError):
    """Encoded data that does not decode to what was stored (damaged, truncated or edited)."""


def _int_view(a: np.ndarray) -> np.ndarray:
    """``a`` (C-contiguous) as little-endian signed integers of its item size, same shape."""
    a = np.ascontiguousarray(a)
    width = a.dtype.itemsize
    if width not in (1, 2, 4, 8):
        raise ValueError(f"cannot encode items of {width} bytes ({a.dtype})")
    if a.dtype.byteorder == ">" or (a.dtype.byteorder == "=" and np.little_endian is False):
        a = a.byteswap().view(a.dtype.newbyteorder("<"))
    return a.view(np.dtype(f"<i{width}"))


def _delta(r: np.ndarray, order: int) -> np.ndarray:
    """``order`` times ``r[..., 1:] = diff(r)`` along the last axis, in place (wrap-around)."""
    for _ in range(order):
        r[..., 1:] = np.diff(r, axis=-1)
    return r


def _planes(r: np.ndarray) -> bytes:
    """Residuals ``r`` (..., n) of width w as bytes, plane-major: (w, ..., n)."""
    b = r.view(np.uint8).reshape(r.shape + (r.dtype.itemsize,))
    return np.ascontiguousarray(np.moveaxis(b, -1, 0)).tobytes()


def choose_order(col: np.ndarray) -> int:
    """The delta order (0 .. :data:`MAX_ORDER`) whose stream is shortest on a sample of a column.

    Parameters
    ----------
    col : numpy.ndarray, shape (n,)
        Integer bit patterns (:func:`_int_view` of the column).

    Returns
    -------
    int
    """
    n = col.shape[0]
    if n <= SAMPLE_CHUNKS * SAMPLE_ROWS:
        sample = col[None, :]
    else:
        starts = np.linspace(0, n - SAMPLE_ROWS, SAMPLE_CHUNKS).astype(np.int64)
        sample = np.stack([col[s:s + SAMPLE_ROWS] for s in starts])
    best, best_size = 0, None
    r = sample.copy()
    for order in range(MAX_ORDER + 1):
        if order:
            _delta(r, 1)  # one more order on top of the last
        size = len(zlib.compress(_planes(r), ZLIB_LEVEL))
        if best_size is None or size < best_size:
            best, best_size = order, size
    return best


def raw_crc32(a: np.ndarray) -> int:
    """CRC-32 of an array's values as little-endian bytes, row-major (what :func:`decode` checks)."""
    return zlib.crc32(_int_view(a).reshape(-1).view(np.uint8))


def encode(a: np.ndarray) -> tuple[bytes, dict[str, Any]]:
    """Encode one array, column by column.

    Parameters
    ----------
    a : numpy.ndarray, shape (n,) or (n, k)
        float64, an integer type or bool.

    Returns
    -------
    data : bytes
        The columns' zlib streams, one after the other.
    info : dict
        ``codec`` (:data:`CODEC`), ``dtype`` (numpy's little-endian name,
        e.g. ``"<f8"``, ``"|b1"``), ``shape``, ``orders`` and ``sizes`` (bytes of
        each column's stream), ``crc32`` (:func:`raw_crc32`).
    """
    a = np.asarray(a)
    if a.ndim not in (1, 2):
        raise ValueError(f"cannot encode an array of shape {a.shape} (1-D or 2-D only)")
    bits = _int_view(a)
    cols = bits if bits.ndim == 2 else bits[:, None]
    streams, orders, sizes = [], [], []
    for j in range(cols.shape[1]):
        col = np.ascontiguousarray(cols[:, j])
        order = choose_order(col) if col.size else 0
        stream = zlib.compress(_planes(_delta(col.copy(), order)), ZLIB_LEVEL)
        streams.append(stream)
        orders.append(order)
        sizes.append(len(stream))
    dtype = a.dtype.newbyteorder("<") if a.dtype.itemsize > 1 else a.dtype
    info = {"codec": CODEC, "dtype": dtype.str, "shape": list(a.shape), "orders": orders, "sizes": sizes,
            "crc32": zlib.crc32(bits.reshape(-1).view(np.uint8))}
    return b"".join(streams), info


def decode(data: bytes | np.ndarray, info: dict[str, Any], *, limit: int | None = None) -> np.ndarray:
    """Invert :func:`encode`.

    Parameters
    ----------
    data : bytes or numpy.ndarray of uint8
    info : dict
        As :func:`encode` returned it.
    limit : int, optional
        Largest decoded size accepted (bytes); none by default.  Checked, with the streams'
        own bound (no zlib stream inflates more than :data:`DEFLATE_MAX_RATIO` times its
        size), before anything is allocated: a description that claims more is refused.

    Returns
    -------
    numpy.ndarray
        The array, bit for bit, in native byte order.

    Raises
    ------
    CodecError
        ``info`` is incomplete or inconsistent, a stream does not inflate to
        its column, or the result's CRC-32 differs from ``info["crc32"]``; a shape larger
        than ``limit`` or than its streams can hold.
    """
    try:
        if info.get("codec") != CODEC:
            raise CodecError(f"unknown codec {info.get('codec')!r} (this version reads {CODEC!r})")
        dtype = np.dtype(str(info["dtype"]))
        shape = tuple(int(s) for s in info["shape"])
        orders = [int(o) for o in info["orders"]]
        sizes = [int(s) for s in info["sizes"]]
        crc = int(info["crc32"])
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, CodecError):
            raise
        raise CodecError(f"incomplete encoding description ({exc!s})") from None
    if len(shape) not in (1, 2) or min(shape, default=0) < 0 or dtype.itemsize not in (1, 2, 4, 8):
        raise CodecError(f"bad shape {list(shape)} or dtype {dtype.str}")
    n = shape[0]
    k = 1 if len(shape) == 1 else shape[1]
    if len(orders) != k or len(sizes) != k or any(not 0 <= o <= MAX_ORDER for o in orders) or any(s < 0 for s in sizes):
        raise CodecError(f"{k} columns but {len(orders)} orders and {len(sizes)} sizes")
    buf = memoryview(data if isinstance(data, bytes) else np.ascontiguousarray(data, dtype=np.uint8)).cast("B")
    if sum(sizes) != len(buf):
        raise CodecError(f"{len(buf)} bytes of streams, the description says {sum(sizes)}")
    width = dtype.itemsize
    # the description is the file's own claim: bound it by the streams and the caller's limit first
    if k and n * width > DEFLATE_MAX_RATIO * min(sizes) + 64:
        raise CodecError(f"shape {list(shape)} claims {n * width} bytes per column, more than a "
                         f"{min(sizes)}-byte zlib stream can hold")
    if limit is not None and n * k * width > limit:
        raise CodecError(f"shape {list(shape)} is {n * k * width} bytes decoded, more than the {limit} allowed")
    itype = np.dtype(f"<i{width}")
    out = np.empty((n, k), dtype=itype)
    pos = 0
    for j, (order, size) in enumerate(zip(orders, sizes)):
        try:  # bounded: a stream that inflates beyond its column is refused, never inflated whole
            inflater = zlib.decompressobj()
            raw = inflater.decompress(buf[pos:pos + size], n * width + 1)
        except zlib.error as exc:
            raise CodecError(f"column {j}: damaged stream ({exc})") from None
        if not inflater.eof and len(raw) <= n * width:
            raise CodecError(f"column {j}: truncated stream")
        pos += size
        if len(raw) != n * width:
            raise CodecError(f"column {j}: {len(raw)} bytes, expected {n * width}")
        r = np.frombuffer(raw, dtype=np.uint8).reshape(width, n).T.copy().view(itype).reshape(n)
        for _ in range(order):
            np.cumsum(r, out=r)
        out[:, j] = r
    if zlib.crc32(out.reshape(-1).view(np.uint8)) != crc:
        raise CodecError("the decoded values do not match their CRC-32")
    arr = out.reshape(shape).view(dtype.newbyteorder("<") if width > 1 else dtype)
    return arr.astype(arr.dtype.newbyteorder("="), copy=False)
