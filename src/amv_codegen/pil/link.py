"""The host end of the processor-in-the-loop link: QEMU started on the PIL program, its UART0 on a Unix socket.

``qemu-system-arm -M mps2-an386 -icount shift=0,sleep=off`` runs the ELF; ``-serial chardev:link``
puts UART0 on a ``socket`` chardev that connects to the socket this process listens on.  With
``-icount shift=0`` every guest instruction advances the virtual clock by 1 ns and the SysTick the
program times its step with counts the board's 25 MHz system clock on that virtual clock, so a
step's ticks are a deterministic count of its instructions (40 per tick).  Every wait of the host
has a deadline: a target that does not answer is reported, never waited for forever.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import amv_codegen.pil.frame as frame

__all__ = ["QEMU", "SYSCLK_HZ", "ICOUNT_SHIFT", "INSTRUCTIONS_PER_TICK", "PILLinkError", "TargetLink"]

QEMU = "qemu-system-arm"
#: the mps2-an386 system clock (SysTick's processor clock), Hz
SYSCLK_HZ = 25_000_000
#: -icount shift: 2**shift ns of virtual time per instruction
ICOUNT_SHIFT = 0
#: instructions per SysTick tick under -icount shift=ICOUNT_SHIFT (1e9 / 2**shift / SYSCLK_HZ)
INSTRUCTIONS_PER_TICK = 1e9 / (1 << ICOUNT_SHIFT) / SYSCLK_HZ


class PILLinkError(RuntimeError):
    """The link to the target failed (QEMU missing or exited, no answer before the deadline, a refused handshake)."""


class TargetLink:
    """QEMU running ``elf`` with its UART0 connected to this process; a context manager.

    Parameters
    ----------
    elf : Path
        The PIL program (:func:`amv_codegen.pil.build.build_program`).
    startup_timeout : float
        Seconds QEMU may take to connect, s.
    qemu : str
        The emulator's program name or path.
    """

    def __init__(self, elf, *, startup_timeout: float = 20.0, qemu: str = QEMU):
        self.elf = Path(elf)
        self.startup_timeout = float(startup_timeout)
        self.qemu = qemu
        self.proc: subprocess.Popen | None = None
        self.sock: socket.socket | None = None
        self._tmp: str | None = None
        self.decoder: frame.FrameDecoder | None = None
        self.pending: list = []

    def __enter__(self) -> "TargetLink":
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False

    def command(self, path: str) -> list:
        return [self.qemu, "-M", "mps2-an386", "-nographic", "-monitor", "none", "-icount",
                f"shift={ICOUNT_SHIFT}", "-chardev", f"socket,id=link,path={path}", "-serial", "chardev:link",
                "-kernel", str(self.elf)]

    def start(self) -> None:
        if shutil.which(self.qemu) is None and not Path(self.qemu).is_file():
            raise PILLinkError(f"{self.qemu} not found: run `bash scripts/install-system-tools.sh` (Debian: qemu-system-arm)")
        self._tmp = tempfile.mkdtemp(prefix="amv-pil-")
        path = os.path.join(self._tmp, "uart0.sock")
        server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            server.bind(path)
            server.listen(1)
            server.settimeout(0.1)
            self._log = open(os.path.join(self._tmp, "qemu.log"), "w+b")
            self.proc = subprocess.Popen(self.command(path), stdin=subprocess.DEVNULL, stdout=self._log,
                                         stderr=subprocess.STDOUT)
            deadline = time.monotonic() + self.startup_timeout
            while self.sock is None:
                try:
                    self.sock, _ = server.accept()
                except socket.timeout:
                    if self.proc.poll() is not None:
                        raise PILLinkError(f"QEMU exited with status {self.proc.returncode} before connecting: "
                                           f"{self.qemu_output()}") from None
                    if time.monotonic() > deadline:
                        raise PILLinkError(f"QEMU did not connect within {self.startup_timeout:g} s") from None
        finally:
            server.close()
        self.sock.setblocking(True)

    def qemu_output(self, limit: int = 300) -> str:
        """The tail of QEMU's own output (one line), for error messages."""
        try:
            self._log.flush()
            self._log.seek(0)
            text = self._log.read().decode(errors="replace")
        except (AttributeError, OSError, ValueError):
            return ""
        return " ".join(text.split())[-limit:]

    def send(self, data: bytes) -> None:
        try:
            self.sock.sendall(data)
        except OSError as exc:
            raise PILLinkError(f"the target's UART link closed ({exc})") from None

    def receive(self, deadline: float, *, max_payload: int):
        """The next frame, or None when ``deadline`` (time.monotonic) passes first."""
        if self.decoder is None or self.decoder.max_payload != max_payload:
            self.decoder = frame.FrameDecoder(max_payload=max_payload)
        while not self.pending:
            left = deadline - time.monotonic()
            if left <= 0.0:
                return None
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(65536)
            except socket.timeout:
                return None
            except OSError as exc:
                raise PILLinkError(f"the target's UART link failed ({exc})") from None
            if not data:
                raise PILLinkError(f"the target closed its UART link (QEMU status {self.proc.poll()}): "
                                   f"{self.qemu_output()}")
            self.pending.extend(self.decoder.feed(data))
        return self.pending.pop(0)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def close(self) -> None:
        if self.sock is not None:
            try:
                self.sock.close()
            finally:
                self.sock = None
        if self.proc is not None:
            if self.proc.poll() is None:  # our own child, by its handle
                self.proc.terminate()
                try:
                    self.proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()
        if getattr(self, "_log", None) is not None:
            self._log.close()
            self._log = None
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None
