"""Safe file creation and bounded input reading: the one primitive every writer and reader of the package uses.

Writing
-------
No file of this package is written through a name an attacker (or an accident) may have
planted.  Every file is written under a temporary name that is *created exclusively*
(``O_CREAT | O_EXCL | O_NOFOLLOW``): a symbolic link or any other entry already at that name
is never followed, and the destination is then replaced by :func:`os.replace`, which swaps the
directory entry itself (a link at the destination is replaced, not written through).

* :func:`write_atomic` / :func:`write_bytes` / :func:`write_text`: a file complete under its
  own name or not at all (a fresh random temporary in the same directory, fsync, rename).
* :func:`claim`: for the callers whose protocol names the temporary itself (a run directory's
  ``.partial-<name>``, which its marker lists): whatever entry holds that name is unlinked
  (never followed) and an empty regular file is created there exclusively.

The directories themselves are trusted: another user racing us inside a directory we write is
out of scope (the checks below are against entries planted *before* the write).

Reading
-------
:func:`read_input` reads a user's input file (model, configuration, conditions, trajectory
CSV, URDF, sweep specification, gains): a regular file only (``/dev/zero``, a FIFO, a
directory or a link to one of them is refused before a byte is read), at most ``limit``
bytes (the caps below), as one ``bytes``.  It raises :class:`InputFileError`, one line
naming the file, the field that named it and what is wrong.

Default caps (bytes), documented in README.md (Command line):

:data:`TEXT_FILE_LIMIT` (16 MiB)
    TOML files (model, configuration, scenario, gains, sweep specification), URDF.
:data:`TABLE_FILE_LIMIT` (512 MiB)
    The numeric CSV tables: ``[wind] file``, ``[trajectory] file``, a run's ``log.csv``.
    They are parsed in C, :data:`CHUNK_BYTES` at a time (:func:`line_chunks`,
    :func:`numeric_rows`): a valid table costs about its size again in memory.
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path
from itertools import repeat
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from amv_codegen.spec.validate import SpecError

__all__ = [
    "TEXT_FILE_LIMIT",
    "TABLE_FILE_LIMIT",
    "InputFileError",
    "claim",
    "commit",
    "write_atomic",
    "write_bytes",
    "write_text",
    "read_input",
    "line_chunks",
    "numeric_rows",
    "CHUNK_BYTES",
    "format_size",
    "physical_memory",
    "MEMORY_FRACTION",
    "memory_budget",
    "DEFLATE_MAX_RATIO",
]

#: Fraction of the machine's physical memory one in-memory allocation driven by a file may take
#: (a log read whole, a sweep's design and result arrays).
MEMORY_FRACTION = 0.5
#: Largest ratio of inflated to deflated size deflate can reach (1032:1; a little margin): a member
#: that claims more is a decompression bomb, refused before it is inflated.
DEFLATE_MAX_RATIO = 1040

#: Largest TOML or URDF input accepted (bytes).
TEXT_FILE_LIMIT = 16 * 2**20
#: Largest numeric CSV table accepted (bytes): wind and trajectory files, ``log.csv``.
TABLE_FILE_LIMIT = 512 * 2**20
#: Bytes of a table parsed at a time by :func:`line_chunks` (whole lines).
CHUNK_BYTES = 1 << 24

_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
#: the process's umask, read once at import (os.umask can only be read by setting it, which is not thread-safe)
_UMASK = os.umask(0o022)
os.umask(_UMASK)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)


class InputFileError(SpecError):
    """An input file that is not read: not a regular file, too large, or not readable.

    A :class:`~amv_codegen.spec.validate.SpecError`: one line naming the file that named it
    (or the file itself), the field (or option) and the file's path, and the problem.  The
    command lines report it with exit status 2.
    """

    placeholder = "<input>"


def physical_memory() -> int:
    """The machine's physical memory in bytes (``sysconf``; 8 GiB where it cannot be read)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):  # pragma: no cover - not POSIX
        return 8 * 2**30


def memory_budget() -> int:
    """Bytes one file-driven allocation may take: :data:`MEMORY_FRACTION` of the memory this process may use.

    That is the physical memory, or the address-space limit (``ulimit -v``, ``RLIMIT_AS``) when lower.
    """
    usable = physical_memory()
    try:
        import resource

        soft = resource.getrlimit(resource.RLIMIT_AS)[0]
        if soft != resource.RLIM_INFINITY and soft > 0:
            usable = min(usable, int(soft))
    except (ImportError, ValueError, OSError):  # pragma: no cover - not POSIX
        pass
    return int(MEMORY_FRACTION * usable)


def format_size(n: float) -> str:
    """``n`` bytes as a short text (``"256 MiB"``, ``"7.4 GiB"``)."""
    n = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024.0 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" or n == int(n) else f"{n:.1f} {unit}"
        n /= 1024.0
    return f"{n:g} EiB"  # pragma: no cover - unreachable


def _create_exclusive(path: Path) -> int:
    return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW | _CLOEXEC, 0o644)


def claim(path: str | Path) -> Path:
    """Make ``path`` a new, empty regular file of ours, never following what was there.

    Whatever entry holds the name (a planted symbolic link, a stale temporary of an earlier
    write) is unlinked, not followed, then the file is created with
    ``O_CREAT | O_EXCL | O_NOFOLLOW``.  A directory at the name is refused.

    Parameters
    ----------
    path : str or Path
        A temporary name the caller owns (e.g. a run directory's ``.partial-<name>``).

    Returns
    -------
    Path
        ``path``, now an empty regular file (mode 0644 less the umask).

    Raises
    ------
    IsADirectoryError
        A directory holds the name.
    OSError
        It cannot be created.
    """
    path = Path(path)
    for _ in range(3):
        try:
            os.close(_create_exclusive(path))
            return path
        except FileExistsError:
            st = os.lstat(path)
            if stat.S_ISDIR(st.st_mode):
                raise IsADirectoryError(f"{str(path)!r} is a directory; nothing was written") from None
            os.unlink(path)  # a link is removed, its target untouched
    raise FileExistsError(f"{str(path)!r} keeps being recreated while it is written")


def _fsync(path: Path) -> tuple[int, int]:
    """fsync the regular file at ``path`` (not following a link); its (device, inode)."""
    fd = os.open(path, os.O_RDONLY | _NOFOLLOW | _CLOEXEC)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise OSError(f"{str(path)!r} is not a regular file after it was written")
        os.fsync(fd)
        return st.st_dev, st.st_ino
    finally:
        os.close(fd)


def commit(tmp: str | Path, path: str | Path) -> Path:
    """Rename the written temporary ``tmp`` (of :func:`claim`) onto ``path``, after an fsync.

    ``tmp`` must be a regular file (a link planted there since is refused, never followed);
    :func:`os.replace` swaps ``path``'s directory entry (a link there is replaced, not
    written through).

    Returns
    -------
    Path
        ``path``.
    """
    _fsync(Path(tmp))
    os.replace(tmp, path)
    return Path(path)


def write_atomic(path: str | Path, writer: Callable[[Path], Any]) -> Path:
    """Write ``path`` complete or not at all: ``writer(temporary)``, fsync, rename onto ``path``.

    The temporary is a fresh name in ``path``'s directory (``.partial-<random>-<name>``, so that
    it keeps the suffix a writer may read the format from), created exclusively by
    :func:`tempfile.mkstemp` (``O_EXCL``, never a planted link).  After ``writer`` returns, the
    temporary must still be the regular file created (same inode), else nothing is renamed.
    :func:`os.replace` swaps the destination's directory entry: a link at ``path`` is
    replaced, never written through.

    Parameters
    ----------
    path : str or Path
        The destination.
    writer : callable
        ``writer(temporary_path)`` writes the file's content at the path it is given (it may
        truncate and rewrite the empty file there).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OSError
        The file cannot be written (the temporary is removed, ``path`` unchanged); an error
        of ``writer`` propagates the same way.
    """
    path = Path(path)
    fd, name = tempfile.mkstemp(prefix=".partial-", suffix=f"-{path.name}", dir=path.parent)
    tmp = Path(name)
    try:
        created = os.fstat(fd)
        os.close(fd)
        fd = -1
        os.chmod(tmp, 0o644 & ~_UMASK)  # mkstemp makes 0600; the files are as open() would make them
        writer(tmp)
        if _fsync(tmp) != (created.st_dev, created.st_ino):
            raise OSError(f"{str(tmp)!r} was replaced while it was written; {str(path)!r} is unchanged")
        os.replace(tmp, path)
    except BaseException:
        if fd >= 0:
            os.close(fd)
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` as :func:`write_atomic` does (exclusive temporary, fsync, rename)."""
    def put(tmp: Path) -> None:
        fd = os.open(tmp, os.O_WRONLY | os.O_TRUNC | _NOFOLLOW | _CLOEXEC)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)

    return write_atomic(path, put)


def write_text(path: str | Path, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` as :func:`write_bytes` (newlines as written, no translation)."""
    return write_bytes(path, text.encode(encoding))


def read_input(path: str | Path, *, field: str, source: str | Path | None = None,
               limit: int = TEXT_FILE_LIMIT) -> bytes:
    """The bytes of a user's input file: a regular file of at most ``limit`` bytes.

    The file is opened non-blocking (a FIFO does not hang the call), then checked with
    ``fstat`` on the open descriptor: a character device (``/dev/zero``), a FIFO, a socket,
    a directory, or a link to any of them is refused before anything is read; so is a file
    larger than ``limit``.  At most ``limit + 1`` bytes are ever read (a file growing while
    read is refused too).

    Parameters
    ----------
    path : str or Path
        The file (a link to a regular file is followed: the check is on what it names).
    field : str
        The field or option that named the file (``"wind.file"``, ``"--conditions"``), for
        the message.
    source : str or Path, optional
        The file whose field named ``path`` (the configuration holding ``[wind] file``);
        ``path`` itself by default.
    limit : int, optional
        Largest size accepted in bytes; :data:`TEXT_FILE_LIMIT` by default,
        :data:`TABLE_FILE_LIMIT` for the CSV tables.

    Returns
    -------
    bytes

    Raises
    ------
    FileNotFoundError
        No such file (the caller words its own message).
    InputFileError
        Not a regular file, larger than ``limit``, or unreadable; one line.
    """
    def refuse(problem: str) -> InputFileError:
        return InputFileError(path if source is None else source, field, str(path), problem)

    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | _CLOEXEC)
    except FileNotFoundError:
        raise
    except IsADirectoryError:
        raise refuse("is a directory, expected a regular file") from None
    except OSError as exc:
        raise refuse(f"cannot be opened ({exc.strerror or exc})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = ("a directory" if stat.S_ISDIR(st.st_mode) else "a device" if stat.S_ISCHR(st.st_mode)
                    or stat.S_ISBLK(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode) else "not a regular file")
            raise refuse(f"is {kind}, expected a regular file" if kind != "not a regular file"
                         else "is not a regular file")
        if st.st_size > limit:
            raise refuse(f"the file holds {format_size(st.st_size)}, more than the {format_size(limit)} "
                         "an input file of this kind may hold")
        chunks, total = [], 0
        while True:
            try:
                chunk = os.read(fd, min(1 << 24, limit + 1 - total))
            except BlockingIOError:  # pragma: no cover - regular files do not block
                continue
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > limit:
                raise refuse(f"more than the {format_size(limit)} an input file of this kind may hold "
                             "(it grew while read)")
        return b"".join(chunks)
    except OSError as exc:
        raise refuse(f"cannot be read ({exc.strerror or exc})") from None
    finally:
        os.close(fd)


def line_chunks(raw: bytes, *, chunk_bytes: int = CHUNK_BYTES) -> Iterator[tuple[int, list[bytes]]]:
    """The lines of ``raw`` in chunks of about ``chunk_bytes``: ``(number of the chunk's first line, lines)``.

    Lines are split at ``\\n`` (a ``\\r`` before it stays, as whitespace); numbered from 1.  Only one
    chunk's line objects exist at a time.
    """
    pos, lineno, n = 0, 1, len(raw)
    while pos < n:
        end = raw.find(b"\n", min(pos + chunk_bytes, n))
        end = n if end < 0 else end + 1
        lines = raw[pos:end].split(b"\n")
        if raw[end - 1:end] == b"\n":
            lines.pop()  # the empty remainder after the chunk's last newline
        yield lineno, lines
        lineno += len(lines)
        pos = end


def numeric_rows(lines: Sequence[bytes], columns: int) -> np.ndarray | None:
    """Lines of exactly ``columns`` comma-separated numbers as an array (M, columns), parsed in C.

    Returns None when any line is not such a line (the caller's per-line check then finds it
    and words the error); blank and comment lines must be removed first.
    """
    if not lines:
        return np.empty((0, columns))
    commas = np.fromiter(map(bytes.count, lines, repeat(b",")), dtype=np.int64, count=len(lines))
    if np.any(commas != columns - 1):
        return None
    try:
        values = np.fromstring(b",".join(lines), sep=",")
    except ValueError:  # a cell that is not a number
        return None
    if values.size != len(lines) * columns:
        return None
    return values.reshape(len(lines), columns)
