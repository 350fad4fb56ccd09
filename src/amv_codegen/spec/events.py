"""Payload events of a task (``[[event]]``): grasp and release, applied to the plant through its payload input.

An event sets, from time ``t`` on, the point-mass payload at the end effector (eq. (1)-(9) of the
plant take it as the model parameter ``payload = [mass, com_E]``): a grasp gives ``payload_mass``
(kg) at ``payload_com`` (m, end-effector frame E), a release ``payload_mass = 0``.  It acts from the
first control period ``k`` with ``k Tc >= t`` (the plant and the controller change between two
periods; both loops apply it at the same period).

``known`` (default true) says whether the controller's model-based parts (the gravity
feed-forward mass ``m_total g`` of eq. (14), the loop solve of the ``kdd`` terms, the arm's gravity
compensation when on) use the new payload too; ``false`` leaves the controller with the payload it
had, so the grasp is a disturbance it rejects through its feedback.  The compiled loop shares one
parameter set between the controller and the plant, so an unknown payload is flown by the Python
loop only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

from amv_codegen.spec.validate import ConfigError, check

__all__ = ["PayloadEvent", "events_from_list", "MAX_PAYLOAD_MASS"]

#: heaviest payload an event may set, kg (the model file's mass bound)
MAX_PAYLOAD_MASS = 1.0e3


@dataclass(frozen=True)
class PayloadEvent:
    """From ``t`` (s) on, the payload is ``payload_mass`` (kg) at ``payload_com`` (m, frame E).

    ``known``: the controller's model uses it too (see the module notes).
    """

    t: float
    payload_mass: float = 0.0
    payload_com: tuple = (0.0, 0.0, 0.0)
    known: bool = True
    source: str | None = None

    def __post_init__(self):
        src, name = self.source, "event"
        put = object.__setattr__
        put(self, "t", check.number(src, f"{name}.t", self.t, nonneg=True))
        m = check.number(src, f"{name}.payload_mass", self.payload_mass, nonneg=True)
        if m > MAX_PAYLOAD_MASS:
            raise ConfigError(src, f"{name}.payload_mass", self.payload_mass, f"must be <= {MAX_PAYLOAD_MASS:g} kg")
        put(self, "payload_mass", m)
        put(self, "payload_com", check.vector(src, f"{name}.payload_com", self.payload_com, 3))
        if any(abs(c) > 10.0 for c in self.payload_com):
            raise ConfigError(src, f"{name}.payload_com", list(self.payload_com), "each within +-10 m of the EE frame")
        if not isinstance(self.known, bool):
            raise ConfigError(src, f"{name}.known", self.known, "expected true or false")

    @property
    def payload(self) -> tuple:
        """``(mass, com_x, com_y, com_z)``: the model's payload parameter."""
        return (self.payload_mass,) + tuple(self.payload_com)

    def as_dict(self) -> dict:
        return {"t": self.t, "payload_mass": self.payload_mass, "payload_com": list(self.payload_com),
                "known": self.known}


def events_from_list(data: Sequence, *, source=None) -> tuple[PayloadEvent, ...]:
    """The ``[[event]]`` tables (or :class:`PayloadEvent` objects), in time order.

    Raises
    ------
    ConfigError
        Not a list of tables, an unknown key, a bad value, or two events at the same time.
    """
    src = None if source is None else str(source)
    if isinstance(data, Mapping) or not isinstance(data, (list, tuple)):
        raise ConfigError(src, "event", data, "expected [[event]] tables (t, payload_mass, payload_com, known)")
    out = []
    for i, e in enumerate(data):
        if isinstance(e, PayloadEvent):
            out.append(e)
            continue
        e = check.table(src, f"event[{i}]", e)
        check.keys(src, f"event[{i}]", e, ("t", "payload_mass", "payload_com", "known"), required=("t", "payload_mass"))
        try:
            out.append(PayloadEvent(**e, source=src))
        except ConfigError as exc:
            raise ConfigError(src, exc.field.replace("event.", f"event[{i}].", 1), exc.value, exc.problem) from None
    out.sort(key=lambda ev: ev.t)
    for a, b in zip(out, out[1:]):
        if a.t == b.t:
            raise ConfigError(src, "event.t", b.t, "two events at the same time")
    return tuple(out)
