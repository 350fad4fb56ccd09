"""The actuator seam: what a vehicle's actuators take, what wrench they produce, and how they are limited and logged.

An actuator turns the controller's command vector ``c`` (``n_commands(n)``
entries, held over a control period) into the generalized force of eq. (9).
Everything downstream asks the model's actuator instead of assuming the
paper's input:

* the generator (``derive/dynamics.py``) builds ``G(chi)`` and the body-frame
  command wrench of the closed-loop kernels from :meth:`Actuator.wrench_matrix`;
* the C controller's command bounds and the Python controller's clipping come
  from :meth:`Actuator.command_bounds`, the names in its saturation mask from
  :meth:`Actuator.command_names`;
* the log (:data:`amv_codegen.contract.layouts.LOG_FIELDS`, the C rollout's
  rows, :class:`amv_codegen.sim.result.Result`, ``log.npz``) stores the
  commands as the actuator's :attr:`Actuator.groups`.

:class:`IdealWrench`, the paper's total thrust along ``+z_B`` plus three body
moments and the joint torques, is the first implementation.  A new actuator
is one subclass here, registered in :data:`ACTUATORS`, selected by the model
file's ``[actuator] kind = "..."`` section, and a regeneration.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from amv_codegen.spec.model import ModelFileError

__all__ = ["CommandGroup", "Actuator", "IdealWrench", "ACTUATORS", "DEFAULT_ACTUATOR", "actuator_for", "RotorSet",
           "rotors_for", "YAW_HEADROOM"]


@dataclass(frozen=True)
class CommandGroup:
    """A run of consecutive commands logged as one field (one C log buffer, one ``Result`` attribute).

    Attributes
    ----------
    name : str
        Log field and ``Result`` attribute (``"thrust"``).
    offset : int
        Index of its first command in ``c``.
    size : int or str
        Number of commands: an int, or ``"nj"`` (one per arm joint).
    unit : str
        Unit and frame, for the generated headers.
    doc : str
        Meaning, for the log's header.
    kernel_doc : str
        Meaning as an input of the ``generalized_force`` kernel.
    """

    name: str
    offset: int
    size: int | str
    unit: str
    doc: str
    kernel_doc: str

    def count(self, n: int) -> int:
        """Number of commands for an arm of ``n`` joints."""
        return n if self.size == "nj" else int(self.size)


class Actuator:
    """Interface of an actuator model (see the module docstring); subclasses fill the class attributes.

    Attributes
    ----------
    kind : str
        What the model file's ``[actuator] kind`` says.
    groups : tuple of CommandGroup
        The command vector, in order, as logged.
    """

    kind: str = ""
    groups: tuple = ()

    @classmethod
    def from_table(cls, table: Mapping, *, source) -> "Actuator":
        """The actuator of a model file's ``[actuator]`` table (keys other than ``kind`` are its options)."""
        extra = sorted(set(table) - {"kind"})
        if extra:
            raise ModelFileError(source, f"actuator.{extra[0]}", table[extra[0]],
                                 f"unknown key for kind '{cls.kind}' (allowed: kind)")
        return cls()

    def n_commands(self, n: int) -> int:
        """Length of the command vector ``c`` for ``n`` arm joints."""
        return sum(g.count(n) for g in self.groups)

    def command_names(self, n: int) -> list[str]:
        """One name per command (saturation report, mask bits, plots)."""
        raise NotImplementedError

    def wrench_matrix(self) -> np.ndarray:
        """Body wrench per unit of each base command, shape (6, n_commands(0)).

        Rows: force along ``x_B, y_B, z_B`` (N), moment about them at B's
        origin (N m); joint commands pass through as joint torques.
        """
        raise NotImplementedError

    def command_bounds(self, limits, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` of every command from the ``[limits]`` section, each shape (n_commands(n),); +-inf where off."""
        raise NotImplementedError

    def split(self, commands: np.ndarray, n: int) -> dict[str, np.ndarray]:
        """The logged fields of a (rows, n_commands(n)) command log: ``{group name: (rows,) or (rows, size)}``."""
        out = {}
        for grp in self.groups:
            k = grp.count(n)
            block = commands[:, grp.offset:grp.offset + k]
            out[grp.name] = block[:, 0].copy() if grp.size == 1 else block.copy()
        return out


class IdealWrench(Actuator):
    """The paper's input (eq. 9): thrust along ``+z_B``, three body moments, one torque per joint.

    ``c = [T, tau_x, tau_y, tau_z, tau_1..n]`` (N, N m in B, N m or N).  The
    ``[limits]`` keys ``thrust``, ``body_moment`` and ``joint_torque`` bound it.
    """

    kind = "ideal"
    groups = (
        CommandGroup("thrust", 0, 1, "N", "thrust along +z_B", "(1,) N, total rotor thrust along +z_B"),
        CommandGroup("body_moment", 1, 3, "N m (body frame)", "[tau_x, tau_y, tau_z]",
                     "(3,) N m, body moments [tau_x, tau_y, tau_z] in B"),
        CommandGroup("joint_torque", 4, "nj", "N m (N prismatic)", "arm joint torques", "N m (revolute) or N (prismatic)"),
    )

    def command_names(self, n: int) -> list[str]:
        return ["thrust", "tau_x", "tau_y", "tau_z"] + [f"tau_{i + 1}" for i in range(n)]

    def wrench_matrix(self) -> np.ndarray:
        W = np.zeros((6, 4))
        W[2, 0] = 1.0  # thrust along +z_B
        W[3:, 1:] = np.eye(3)  # body moments
        return W

    def command_bounds(self, limits, n: int) -> tuple[np.ndarray, np.ndarray]:
        from amv_codegen.spec.config import per_joint

        lo, hi = np.full(4 + n, -np.inf), np.full(4 + n, np.inf)
        if limits.thrust is not None:
            lo[0], hi[0] = limits.thrust
        if limits.body_moment is not None:
            bm = np.broadcast_to(np.asarray(limits.body_moment, dtype=float), (3,))
            lo[1:4], hi[1:4] = -bm, bm
        if limits.joint_torque is not None and n:
            jt = per_joint(limits.joint_torque, n, "limits.joint_torque")
            lo[4:], hi[4:] = -jt, jt
        return lo, hi


#: kind -> actuator class
ACTUATORS = {cls.kind: cls for cls in (IdealWrench,)}

#: The actuator of a model file without an ``[actuator]`` section.
DEFAULT_ACTUATOR = IdealWrench.kind


def actuator_for(spec) -> Actuator:
    """The actuator of a model specification (its ``[actuator]`` table; the ideal wrench without one).

    Raises
    ------
    ModelFileError
        Unknown ``kind`` or option (the message names the file and the key).
    """
    table = dict(getattr(spec, "actuator", None) or {"kind": DEFAULT_ACTUATOR})
    kind = table.get("kind", DEFAULT_ACTUATOR)
    if kind not in ACTUATORS:
        raise ModelFileError(getattr(spec, "source", None), "actuator.kind", kind,
                             f"unknown actuator (allowed: {', '.join(ACTUATORS)})")
    return ACTUATORS[kind].from_table(table, source=getattr(spec, "source", None))


# --------------------------------------------------------------------------- rotors
# The controller keeps commanding the ideal wrench [T, tau_x, tau_y, tau_z]; with [[rotor]] tables the plant
# is driven by rotor thrusts allocated from it (laws/allocation.py, docs/rotors.md).  What both sides
# must agree on -- W, its allocation matrix, the limits -- is fixed here from the specification.

#: Share of (thrust_max - thrust_min) by which the yaw desaturation may overshoot thrust_max before the
#: thrust is reduced (PX4's mixYaw allows 15 %): some yaw authority at full thrust.
YAW_HEADROOM = 0.15


@dataclass(frozen=True, eq=False)
class RotorSet:
    """The rotors of a model as constant arrays (all from :func:`amv_codegen.spec.model.rotor_wrench_matrix`).

    Attributes
    ----------
    wrench_matrix : numpy.ndarray, shape (6, nr)
        ``W``: body force (N) and moment about B's origin (N m) per newton of each rotor.
    allocation : numpy.ndarray, shape (nr, 4)
        ``A``: rotor thrusts per unit of ``[T, tau_x, tau_y, tau_z]``; the inverse of the
        ``[fz, mx, my, mz]`` rows ``W4`` of ``W`` when square, its Moore-Penrose pseudo-inverse
        otherwise (the least-squares thrusts, ``W4 A = I``).
    thrust_min, thrust_max, time_constant : numpy.ndarray, shape (nr,)
        N, N, s.
    thrust_coefficient : numpy.ndarray, shape (nr,), or None
        ``c_f`` (N s^2/rad^2) when every rotor gives one.
    hover_thrust : float
        ``f_h`` (N): each rotor's thrust when all give the same and they carry the bare vehicle,
        ``m_total g / sum_i W[2, i]`` (0 without gravity); the reference of the rotor drag's
        speed scaling (docs/conditions.md).
    """

    wrench_matrix: np.ndarray
    allocation: np.ndarray
    thrust_min: np.ndarray
    thrust_max: np.ndarray
    time_constant: np.ndarray
    thrust_coefficient: np.ndarray | None
    hover_thrust: float = 0.0

    @property
    def count(self) -> int:
        """Number of rotors, nr."""
        return self.wrench_matrix.shape[1]

    def speeds(self, thrust) -> np.ndarray | None:
        """Rotor speeds ``sqrt(f / c_f)`` (rad/s) of thrusts ``(..., nr)``; None without ``c_f``."""
        if self.thrust_coefficient is None:
            return None
        return np.sqrt(np.maximum(np.asarray(thrust, dtype=float), 0.0) / self.thrust_coefficient)


def rotors_for(spec) -> RotorSet | None:
    """The :class:`RotorSet` of a model specification; None when it has no ``[[rotor]]`` tables."""
    from amv_codegen.spec.model import rotor_wrench_matrix

    rotors = tuple(getattr(spec, "rotors", ()) or ())
    if not rotors:
        return None
    W = rotor_wrench_matrix(rotors)
    W4 = W[2:, :]
    A = np.linalg.inv(W4) if W4.shape[1] == 4 else np.linalg.pinv(W4)
    cf = [r.thrust_coefficient for r in rotors]
    arr = lambda name: np.array([getattr(r, name) for r in rotors], dtype=float)  # noqa: E731
    lift = float(W[2, :].sum())
    weight = float(spec.total_mass) * float(getattr(spec, "gravity", 0.0))
    return RotorSet(W, A, arr("thrust_min"), arr("thrust_max"), arr("time_constant"),
                    None if any(c is None for c in cf) else np.array(cf, dtype=float),
                    hover_thrust=weight / lift if lift > 0.0 and weight > 0.0 else 0.0)
