"""The controller seen through the link: one frame exchange with the target per control period.

:class:`PILController` has the interface of :class:`~amv_codegen.laws.HierarchicalController`
(``reset``, ``step``, ``state``, ``model``), so the simulator's one plant loop
(:func:`amv_codegen.sim.run` with a ``controller_factory``, as :func:`amv_codegen.sim.firmware.run_with_firmware`)
flies it: the controller call is replaced by a measurement frame out and a command frame back.
:class:`LinkFaults` injects lost and corrupted frames on the host side of the link.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from amv_codegen.contract import layouts
from amv_codegen.laws.allocation import Allocation
from amv_codegen.laws.hierarchy import ControllerState, ControlOutput, Target
import amv_codegen.pil.frame as frame
from amv_codegen.pil.link import PILLinkError, TargetLink
from amv_codegen.runtime.loop import control_output, controller_state, pack_params, pack_target

__all__ = ["LinkFaults", "PILController"]

LOST = frame.LINK_FLAGS["LOST"]
REPLY_CRC = frame.LINK_FLAGS["REPLY_CRC"]
STALE = frame.LINK_FLAGS["STALE"]


@dataclass(frozen=True)
class LinkFaults:
    """Faults injected on the host side of the link (seeded, so a run is repeatable).

    Attributes
    ----------
    drop, corrupt, corrupt_reply, late : float
        Probability per control period that the measurement frame is not sent (lost on the
        wire), that one of its payload bytes is flipped (the target's CRC check fails), that
        a byte of the reply is flipped (the host's CRC check fails), or that the reply misses
        its deadline (the host stops waiting at once: the period is lost, and the reply, when
        it comes, is discarded as stale); each in [0, 1).
    drop_periods, corrupt_periods, corrupt_reply_periods, late_periods : tuple of int
        Control periods that get the fault whatever the rates.
    seed : int
        Seed of the draws.
    """

    drop: float = 0.0
    corrupt: float = 0.0
    corrupt_reply: float = 0.0
    late: float = 0.0
    drop_periods: tuple = ()
    corrupt_periods: tuple = ()
    corrupt_reply_periods: tuple = ()
    late_periods: tuple = ()
    seed: int = 0

    def __post_init__(self):
        for name in ("drop", "corrupt", "corrupt_reply", "late"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 <= v < 1.0):
                raise ValueError(f"LinkFaults.{name} must be a probability in [0, 1), got {v!r}")
        for name in ("drop_periods", "corrupt_periods", "corrupt_reply_periods", "late_periods"):
            v = tuple(getattr(self, name))
            if any(isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0 for k in v):
                raise ValueError(f"LinkFaults.{name} must hold control periods (integers >= 0), got {v!r}")
            object.__setattr__(self, name, tuple(int(k) for k in v))
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ValueError(f"LinkFaults.seed must be an integer, got {self.seed!r}")

    def as_dict(self) -> dict:
        return {"drop": self.drop, "corrupt": self.corrupt, "corrupt_reply": self.corrupt_reply, "late": self.late,
                "drop_periods": list(self.drop_periods), "corrupt_periods": list(self.corrupt_periods),
                "corrupt_reply_periods": list(self.corrupt_reply_periods), "late_periods": list(self.late_periods),
                "seed": int(self.seed)}


@dataclass
class _Faults:
    """The per-period draws of a :class:`LinkFaults` (four uniforms per period, in order)."""

    spec: LinkFaults
    rng: np.random.Generator = field(init=False)

    def __post_init__(self):
        self.rng = np.random.default_rng(self.spec.seed)

    def draw(self, k: int) -> tuple:
        u = self.rng.random(4)
        s = self.spec
        return (u[0] < s.drop or k in s.drop_periods, u[1] < s.corrupt or k in s.corrupt_periods,
                u[2] < s.corrupt_reply or k in s.corrupt_reply_periods, u[3] < s.late or k in s.late_periods)


class PILController:
    """The firmware controller on the emulated target, with the interface of ``HierarchicalController``.

    Parameters
    ----------
    model : Model
    gains, limits, options
        As :class:`~amv_codegen.laws.HierarchicalController`; packed (``pack_params``) and sent in
        the ``HELLO`` frame as float32, as the firmware's float build holds them.
    dt : float
        Control period, s (keyword).
    link : TargetLink
        The started link (keyword).
    faults : LinkFaults, optional
        Injected link faults; default none.
    timeout : float
        Seconds to wait for the reply of one period before the period is ``LOST``, s.
    max_lost : int
        Consecutive lost periods after which :class:`PILLinkError` stops the run.
    rotor_outputs : bool
        The target steps ``ctrl_step_rotors`` (models with rotors): the output's ``allocation``
        carries the firmware's thrusts, which the simulator's rotor plant flies.

    Attributes
    ----------
    records : dict of lists
        Per control period: ``ticks`` (SysTick ticks of the step; 0 for a safe command),
        ``link_flags`` (:data:`amv_codegen.pil.frame.LINK_FLAGS` bits), ``status`` (the target's
        ``ctrl_step`` status, -100 for a lost period) and ``wall_s`` (round trip, s).
    safe : ControlOutput
        The firmware's safe command, computed by the target at the handshake.

    Notes
    -----
    ``step`` returns ``ddchi`` recomputed by the (double) model at the measured state under the
    returned commands, as :class:`~amv_codegen.runtime.firmware.FirmwareController` does, for the
    integrator's first stage.  A period with a link fault returns the safe command with status 0
    (the link failed, not the measurement): the run goes on, the flag is in ``records``.
    """

    def __init__(self, model, gains=None, *, dt: float, link: TargetLink, limits=None, options=None,
                 faults: LinkFaults | None = None, timeout: float = 2.0, max_lost: int = 10,
                 rotor_outputs: bool | None = None):
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be > 0, got {dt!r}")
        if not (timeout > 0.0 and math.isfinite(timeout)):
            raise ValueError(f"timeout must be > 0 s, got {timeout!r}")
        self.model = model
        self.dt = float(dt)
        self.link = link
        self.lay = frame.layouts(model)
        self.nr = self.lay.nr
        self.rotor_outputs = bool(self.nr) if rotor_outputs is None else bool(rotor_outputs)
        if self.rotor_outputs and not self.nr:
            raise ValueError(f"model {model.name!r} has no rotors")
        self.n = int(model.n_joints)
        self.nq = 6 + self.n
        self.params = pack_params(model, gains, dt=dt, limits=limits, options=options)
        self.output_layout = layouts.output_layout(self.n)
        self.ctrl_layout = layouts.ctrl_state_layout(self.n)
        self._sat_names = [name for name, _ in layouts.saturation_bits(self.n, model.actuator)]
        self.faults = _Faults(faults or LinkFaults())
        self.timeout = float(timeout)
        self.max_lost = int(max_lost)
        self._max_payload = 4 * max(self.lay.cmd.words, self.lay.stats.words)
        self._target_key = None
        self._target = None
        self.k = 0
        self._lost_run = 0
        self.state: ControllerState | None = None
        self.safe: ControlOutput | None = None
        self.safe_thrust = None
        self.records = {"ticks": [], "link_flags": [], "status": [], "wall_s": []}
        if self.nr:
            self.records["thrust"] = []

    # ----------------------------------------------------------------- frames

    def _exchange(self, type_name: str, payload: bytes, *, seq: int, drop=False, corrupt=False,
                  corrupt_reply=False, timeout: float):
        """Send one frame, wait for the reply of ``seq``: ``(reply dict or None, host flags)``."""
        data = bytearray(frame.encode(type_name, seq, payload))
        if corrupt:  # one payload byte flipped after the CRC was computed
            data[frame.HEADER_BYTES + len(payload) // 2] ^= 0x5A
        if not drop:
            self.link.send(bytes(data))
        flags = 0
        deadline = time.monotonic() + timeout
        while True:
            f = self.link.receive(deadline, max_payload=self._max_payload)
            if f is None:
                return None, flags | LOST
            if f.seq != (seq & 0xFFFF):
                flags |= STALE  # a reply that came after its period's deadline: not this period's
                continue
            crc_ok = f.crc_ok and not corrupt_reply
            if not crc_ok or f.type is None:
                return None, flags | REPLY_CRC
            want = self.lay.of(f.type)
            if len(f.payload) != 4 * want.words:
                return None, flags | REPLY_CRC
            return (f.type, want.unpack(f.payload)), flags

    def _output(self, reply: dict, *, status: int) -> ControlOutput:
        o = self.output_layout.unpack(reply["output"])
        return control_output(o, self._sat_names, status=status)

    # ----------------------------------------------------------------- the controller interface

    def reset(self, chi0) -> ControllerState:
        chi0 = np.asarray(chi0, dtype=float)
        if chi0.shape != (self.nq,):
            raise ValueError(f"chi0 must have shape ({self.nq},), got {chi0.shape}")
        payload = self.lay.hello.pack({"params": self.params, "chi0": chi0})
        # the first frame waits for QEMU's start as well
        got, flags = self._exchange("HELLO", payload, seq=self.k, timeout=max(self.timeout, 10.0))
        if got is None or got[0] != "READY":
            what = "no answer" if got is None else f"a {got[0]} frame"
            raise PILLinkError(f"the target's handshake failed ({what}, link flags {flags:#x}): {self.link.qemu_output()}")
        rep = got[1]
        if int(rep["status"][0]) != 0:
            raise PILLinkError(f"the target refused the parameters (status {int(rep['status'][0])})")
        self.safe = self._output(rep, status=0)
        if self.nr:
            self.safe_thrust = rep["thrust"].copy()
            self.safe_saturated = int(rep["rotor_saturated"][0])
        self.state = controller_state(self.ctrl_layout.unpack(rep["state"]))
        return self.state

    def step(self, chi, dchi, *, target: Target) -> ControlOutput:
        """One control period on the target; the safe command (and a flag in ``records``) on a link fault."""
        if self.safe is None:
            self.reset(chi)
        if self._target_key is not target:
            self._target = pack_target(target)
            self._target_key = target
        k = self.k
        self.k += 1
        drop, corrupt, corrupt_reply, late = self.faults.draw(k)
        payload = self.lay.meas.pack({"chi": chi, "dchi": dchi, "target": self._target})
        t0 = time.perf_counter()
        got, flags = self._exchange("MEAS", payload, seq=k + 1, drop=drop, corrupt=corrupt,
                                    corrupt_reply=corrupt_reply, timeout=0.0 if late else self.timeout)
        wall = time.perf_counter() - t0
        if got is not None and got[0] != "CMD":
            got, flags = None, flags | REPLY_CRC
        if got is None:
            if flags & LOST:
                self._lost_run += 1
                if self._lost_run >= self.max_lost:
                    state = "running" if self.link.alive() else f"exited with status {self.link.proc.poll()}"
                    raise PILLinkError(f"no reply from the target for {self._lost_run} control periods in a row "
                                       f"(period {k}, {self.timeout:g} s each; QEMU {state})")
            rep, status, ticks = None, -100, 0
        else:
            self._lost_run = 0
            rep = got[1]
            status, ticks = int(rep["status"][0]), int(rep["ticks"][0])
            flags |= int(rep["link_flags"][0])
        safe = rep is None or flags & frame.SAFE_FLAGS
        if safe:  # the firmware's safe command: the target's (a frame it refused) or the handshake's
            out = self._output(rep, status=0) if rep is not None else self._output_copy(self.safe, self.state)
            thrust = (rep["thrust"] if rep is not None else self.safe_thrust) if self.nr else None
            saturated = (int(rep["rotor_saturated"][0]) if rep is not None else self.safe_saturated) if self.nr else 0
            if rep is not None:
                self.state = controller_state(self.ctrl_layout.unpack(rep["state"]))
        else:
            out = self._output(rep, status=status)
            thrust = rep["thrust"] if self.nr else None
            saturated = int(rep["rotor_saturated"][0]) if self.nr else 0
            self.state = controller_state(self.ctrl_layout.unpack(rep["state"]))
        rec = self.records
        rec["ticks"].append(ticks)
        rec["link_flags"].append(flags)
        rec["status"].append(status)
        rec["wall_s"].append(wall)
        if self.nr:
            rec["thrust"].append(np.asarray(thrust, dtype=float).copy())
        if out.status:  # a refused input: the safe command as the firmware wrote it (no plant model there)
            return out
        chi = np.asarray(chi, dtype=float)
        dchi = np.asarray(dchi, dtype=float)
        out.ddchi = self.model.forward_dynamics(chi, dchi, self.model.input_matrix(chi) @ out.commands)
        if self.rotor_outputs:
            f = np.asarray(thrust, dtype=float).copy()
            out.allocation = Allocation(f, saturated, self.model.rotors.wrench_matrix @ f)
        return out

    @staticmethod
    def _output_copy(o: ControlOutput, state: ControllerState) -> ControlOutput:
        """The handshake's safe command with this period's references (as the firmware's safe command holds them)."""
        from dataclasses import replace

        return replace(o, commands=o.commands.copy(), gamma_r=np.asarray(state.gamma_r, dtype=float).copy())

    def close(self) -> dict | None:
        """Send ``BYE``; the target's statistics (stack high-water mark, tick extremes, frame counts) or None."""
        try:
            got, _ = self._exchange("BYE", self.lay.bye.pack({"reserved": 0}), seq=self.k + 1,
                                    timeout=max(self.timeout, 5.0))
        except PILLinkError:
            return None
        if got is None or got[0] != "STATS":
            return None
        return {k: int(v[0]) for k, v in got[1].items()}
