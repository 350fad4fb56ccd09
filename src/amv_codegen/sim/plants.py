"""The plants of the Python reference loop: what a command does to the vehicle over one control period.

A plant owns what differs between actuations, so that :func:`amv_codegen.sim.core.run` has one
period loop and one integration path over any plant (the generated C has the same seam: one period
loop in ``derive/templates/rollout.c.j2`` over the hooks of ``derive/templates/plants/<name>.c.j2``):

* its own state beyond ``(chi, dchi)`` and its packed layout
  (:data:`amv_codegen.contract.layouts.PLANT_STATE_FIELDS`, the C's ``amv_<model>_<plant>_state``);
* :meth:`command`: the period's controller command as the plant takes it (an allocation to rotors),
  with its own log row (:data:`~amv_codegen.contract.layouts.PLANT_LOG_FIELDS`);
* :meth:`period`: the accelerations ``accel(x, v)`` of the integrator over the period, under the
  environment's loads (wind, drag, faults: :class:`~amv_codegen.sim.conditions.PlantConditions`, or
  None for still air) and the integrator state it acts on (:meth:`pack`, :meth:`unpack`);
* :meth:`finish`: its logs and limits in the :class:`~amv_codegen.sim.result.Result`.

``IdealPlant`` holds the commands as the body wrench and joint torques (eq. (9)); ``RotorPlant``
allocates the wrench command to the ``[[rotor]]`` thrusts, each a first-order lag (docs/rotors.md).
Both fly bit for bit the arithmetic of the C plants.
"""

from __future__ import annotations

import numpy as np

from amv_codegen.contract import layouts
from amv_codegen.laws.allocation import allocate

__all__ = ["IdealPlant", "RotorPlant", "PLANT_CLASSES", "plant_for"]


class IdealPlant:
    """The commands ``c = [fz, mx, my, mz, tau]`` are the body wrench and joint torques, held over the period.

    Parameters
    ----------
    model : Model
        The model the integrator flies (:meth:`set_model` after a payload event).
    env : PlantConditions or None
        The environment's loads and faults; None: still air, the true state, no fault.
    n_periods : int
        Rows of the run (the plant's own logs).
    """

    name = "ideal"

    def __init__(self, model, env=None, *, n_periods: int):
        self.env = env
        self.n_periods = int(n_periods)
        self.nq = 6 + int(model.n_joints)
        self.logs: dict = {}
        self.set_model(model)

    @property
    def state_layout(self) -> layouts.Layout:
        """The packed layout of the plant's own state (:func:`~amv_codegen.contract.layouts.plant_state_layout`)."""
        return layouts.plant_state_layout(self.name)

    def saturation_names(self) -> list[str]:
        """The names of the saturation mask's bits (:func:`~amv_codegen.contract.layouts.saturation_bits`)."""
        return [nm for nm, _ in layouts.saturation_bits(self.nq - 6, self.model.actuator)]

    def set_model(self, model) -> None:
        """Fly ``model`` from now on (a payload grasped or released); the environment's plant carries it too."""
        self.model = model
        self._fd, self._im = model.forward_dynamics, model.input_matrix
        self._ff = getattr(model, "freeflyer", None)  # the free-flyer view (issue 25), when derived
        if self.env is not None:
            self.env.model = model

    @property
    def reuses_controller_accel(self) -> bool:
        """The controller's ``ddchi`` is this plant's acceleration at the period's start (the first RK4 stage),
        when the controller knows the plant's payload: true without conditions."""
        return self.env is None

    def command(self, k: int, c: np.ndarray, *, allocation=None) -> None:
        """Period ``k``'s command as the plant takes it: as it is (no log of its own; ``allocation``,
        a controller's own rotor thrusts, is for plants with rotors)."""

    def period(self, k: int, chi: np.ndarray, dchi: np.ndarray, c: np.ndarray):
        """``(accel, dchi)``: the accelerations ``accel(x, v)`` of period ``k`` with ``c`` held, and the
        rate after a lock's engaging impulse (under conditions, with the joints' torque limits)."""
        if self.env is None:
            def accel(x, v, c=c, fd=self._fd, im=self._im):
                return fd(x, v, im(x) @ c)

            return accel, dchi
        env = self.env
        # the controller's ddchi is its model's (still air, the measured state), not the plant's
        c_plant, dchi = env.plant_commands(k, chi, dchi, c)

        def accel(x, v, c=c_plant, k=k):
            return env.accel(k, x, v, c)

        return accel, dchi

    def period_freeflyer(self, k: int, q: np.ndarray, v: np.ndarray, c: np.ndarray):
        """The free-flyer base's ``accel(q, v) -> dv`` of period ``k`` with ``c`` held (``model.freeflyer``'s
        ``fd_commands``: the thrust along the moving z_B, no Euler angles anywhere).  Still air only
        (``build_run_spec`` refuses conditions on the free-flyer base)."""
        def accel(x, w, c=c, fd=self._ff.fd_commands):
            return fd(x, w, c)

        return accel

    def pack(self, chi: np.ndarray, dchi: np.ndarray) -> tuple:
        """The integrator's state ``(x, v)`` of the body state: the body state itself (``(q, v)`` on the free-flyer base)."""
        return chi, dchi

    def unpack(self, x: np.ndarray, v: np.ndarray) -> tuple:
        """``(chi, dchi)`` after an integrator step (and the plant's own state updated)."""
        return x, v

    def finish(self, res, rows: int, logs: dict | None = None) -> None:
        """Record the plant in ``res``: its name, its own logs (``logs``: those of the C, else its own)."""
        res.actuation = self.name


class RotorPlant(IdealPlant):
    """The wrench command allocated to the ``[[rotor]]`` thrusts ``f``, each with ``df/dt = (f_cmd - f) / tau``.

    The thrusts ride in the integrator's rate vector (their integral, unused, in the position vector), so
    every registered integrator advances them with the body, stage by stage; they are clipped to the
    thrust limits after every step.  At the first period the motors start at their commanded thrust.
    Under conditions a ``[motor] time_constant`` replaces every rotor's ``tau``, a rotor fault scales each
    rotor's thrust (``env.effectiveness``, the allocation is not told) and the rotor wrench ``W (eff f)``
    enters as the commands ``[fz, mx, my, mz]`` plus a body force along x_B, y_B beside the external
    wrench (the C's ``rotor_stage_fd``).
    """

    name = "rotors"

    def __init__(self, model, env=None, *, n_periods: int):
        self.rotors = model.rotors
        tau_m = self.rotors.time_constant
        tc = getattr(getattr(env, "p", None), "motor_time_constant", None)
        if tc is not None:  # [motor] time_constant: every motor's, in place of the [[rotor]] tables'
            tau_m = np.full(self.rotors.count, float(tc))
        self._lagged = tau_m > 0.0
        self._inv_tau = np.where(self._lagged, 1.0 / np.where(self._lagged, tau_m, 1.0), 0.0)
        self.f = None  # set from the first period's allocation: the motors start at their commanded thrust
        super().__init__(model, env, n_periods=n_periods)
        sizes = {"nr": self.rotors.count}
        self.logs = {}
        for fl in layouts.PLANT_LOG_FIELDS[self.name]:
            cols = sizes.get(fl.cols, fl.cols)
            self.logs[fl.name] = np.zeros((self.n_periods,) if cols == 1 else (self.n_periods, cols),
                                          dtype=layouts.LOG_DTYPES[fl.ctype])

    @property
    def state_layout(self) -> layouts.Layout:
        return layouts.plant_state_layout(self.name, self.rotors.count)

    def set_model(self, model) -> None:
        super().set_model(model)
        self._rgf = model.rotor_generalized_force

    @property
    def reuses_controller_accel(self) -> bool:
        return False  # the controller solved the ideal wrench, the plant flies the lagged thrusts

    def command(self, k: int, c: np.ndarray, *, allocation=None) -> None:
        """Allocate period ``k``'s wrench command to the rotors and log the thrusts produced.

        ``allocation``: the controller's own (the firmware's ``ctrl_step_rotors``), else the
        allocation of :mod:`amv_codegen.laws.allocation`, re-solved for the rotor effectiveness the
        controller is told of (``[[fault]] known = true``).
        """
        alloc = allocation or allocate(self.rotors, c[:4], known=self.env.known(k) if self.env is not None else None)
        if self.f is None:
            self.f = alloc.thrust.copy()
        self.f = np.where(self._lagged, self.f, alloc.thrust)  # no lag: the thrust is its command
        self._alloc = alloc
        self._eff = self.env.effectiveness(k) if self.env is not None else None  # rotor faults: the share each produces
        f_out = self.f if self._eff is None else self._eff * self.f
        self.logs["rotor_thrust"][k] = f_out
        self.logs["rotor_thrust_cmd"][k] = alloc.thrust
        self.logs["rotor_saturation"][k] = alloc.saturated
        self.logs["achieved_wrench"][k] = self.rotors.wrench_matrix @ f_out

    def period(self, k: int, chi: np.ndarray, dchi: np.ndarray, c: np.ndarray):
        nq, inv_tau, fc = self.nq, self._inv_tau, self._alloc.thrust
        if self.env is None:
            tj = c[4:]

            def accel(x, v, fc=fc, tj=tj, fd=self._fd, rgf=self._rgf):
                f = v[nq:]
                return np.concatenate((fd(x[:nq], v[:nq], rgf(x[:nq], f, tj)), (fc - f) * inv_tau))

            return accel, dchi
        env = self.env
        c_plant, dchi = env.plant_commands(k, chi, dchi, c)
        tj, Wr = c_plant[4:], self.rotors.wrench_matrix

        def accel(x, v, fc=fc, tj=tj, k=k, eff=self._eff):
            f = v[nq:]
            fo = f if eff is None else eff * f  # the thrusts produced, which also scale the rotor drag
            wr = Wr @ fo
            extra = np.array([wr[0], wr[1], 0.0, 0.0, 0.0, 0.0])
            a = env.accel(k, x[:nq], v[:nq], np.concatenate((wr[2:], tj)), extra, thrust=fo)
            return np.concatenate((a, (fc - f) * inv_tau))

        return accel, dchi

    def period_freeflyer(self, k: int, q: np.ndarray, v: np.ndarray, c: np.ndarray):
        """The free-flyer base driven by the lagged thrusts: ``[dv under u = [W f; tau], (f_cmd - f) / tau]``.

        On the free-flyer base the rotor wrench ``W f`` (body axes, about B's origin) is the generalized
        force itself, lateral components included (``model.freeflyer.forward_dynamics``).  The extended
        state ``([q; integral of f], [v; f])`` rides the group's additive part (as the joints do).
        """
        nq, nv, inv_tau, fc = self.nq + 1, self.nq, self._inv_tau, self._alloc.thrust
        tj, Wr, fd = c[4:], self.rotors.wrench_matrix, self._ff.forward_dynamics

        def accel(x, w, fc=fc, tj=tj):
            f = w[nv:]
            return np.concatenate((fd(x[:nq], w[:nv], np.concatenate((Wr @ f, tj))), (fc - f) * inv_tau))

        return accel

    def pack(self, chi: np.ndarray, dchi: np.ndarray) -> tuple:
        """``([chi; integral of f = 0], [dchi; f])``: the extended state of the integrator (``chi``, ``dchi``
        are ``q``, ``v`` on the free-flyer base)."""
        return np.concatenate((chi, np.zeros(self.rotors.count))), np.concatenate((dchi, self.f))

    def unpack(self, x: np.ndarray, v: np.ndarray) -> tuple:
        """``(chi, dchi)`` (``(q, v)`` on the free-flyer base); the thrusts clipped to their limits after every step."""
        nr = self.rotors.count
        self.f = np.minimum(np.maximum(v[-nr:], self.rotors.thrust_min), self.rotors.thrust_max)
        return x[:-nr], v[:-nr]

    def finish(self, res, rows: int, logs: dict | None = None) -> None:
        super().finish(res, rows, logs)
        src = self.logs if logs is None else logs
        for fl in layouts.PLANT_LOG_FIELDS[self.name]:
            a = src[fl.name]
            setattr(res, fl.name, a if rows == a.shape[0] and logs is not None else a[:rows].copy())
        res.rotor_speed = self.rotors.speeds(res.rotor_thrust)
        res.rotor_limits = (self.rotors.thrust_min.copy(), self.rotors.thrust_max.copy())


#: The plant of each actuation (:data:`amv_codegen.contract.layouts.PLANTS`).
PLANT_CLASSES = {cls.name: cls for cls in (IdealPlant, RotorPlant)}


def plant_for(actuation: str, model, env=None, *, n_periods: int) -> IdealPlant:
    """The plant of ``actuation`` (a name of :data:`PLANT_CLASSES`) on ``model`` under ``env``."""
    return PLANT_CLASSES[actuation](model, env, n_periods=n_periods)
