"""The free-flyer view of a compiled model (``model.freeflyer``) and the Lie-group maths of its base.

Conventions are Pinocchio's ``JointModelFreeFlyer`` (docs/conventions.md, "The free flyer"):

- ``q = [x, y, z, qx, qy, qz, qw, q_1..q_n]``, shape (7 + n,): the world position of B's origin
  (m), the unit quaternion of ``R_b`` (B to world; Hamilton product, scalar last), the joints;
- ``v = [v^B, omega^B, dq]``, shape (6 + n,): the linear velocity of B's origin (m/s) and the
  angular velocity (rad/s), both in B, then the joint rates;
- ``u = [f^B, m^B, tau]``: force (N) and moment about B's origin (N m) on the base in B, then
  the joint torques (N m) or forces (N);
- ``dv``: the time derivative of ``v``'s components (Pinocchio's ``aba`` of a free flyer).

The dynamics are the generated ``ff_*`` kernels (``derive/freeflyer.py``); the group operations
(:func:`integrate`, :func:`difference`) are numpy here, equal to Pinocchio's ``integrate`` and
``difference`` on SE(3) x R^n.  No SymPy, no CasADi.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "QUATERNION_TOLERANCE",
    "quaternion_multiply",
    "quaternion_to_matrix",
    "exp_so3_quaternion",
    "integrate",
    "difference",
    "FreeFlyerView",
]

#: ``| |quaternion| - 1 |`` above which :class:`FreeFlyerView` refuses a configuration (the kernels assume a unit one).
QUATERNION_TOLERANCE = 1e-6

# Below this rotation angle (rad) the exponential's coefficients are their Taylor series (truncation < 1e-18).
_SMALL_ANGLE = 1e-4


def quaternion_multiply(a, b) -> np.ndarray:
    """Hamilton product ``a b`` of quaternions ``[x, y, z, w]`` (scalar last), shape (4,)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ])


def quaternion_to_matrix(quat) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion ``[x, y, z, w]`` (Eigen's ``toRotationMatrix``)."""
    x, y, z, w = quat
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def exp_so3_quaternion(phi) -> np.ndarray:
    """The unit quaternion ``[x, y, z, w]`` of ``exp([phi]_x)``, a rotation by ``|phi|`` rad about ``phi``."""
    phi = np.asarray(phi, dtype=float)
    theta = float(np.linalg.norm(phi))
    if theta < _SMALL_ANGLE:
        s = 0.5 - theta * theta / 48.0  # sin(theta / 2) / theta
        c = 1.0 - theta * theta / 8.0
    else:
        s = np.sin(0.5 * theta) / theta
        c = np.cos(0.5 * theta)
    return np.array([s * phi[0], s * phi[1], s * phi[2], c])


def _skew(w) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _left_jacobian(phi) -> np.ndarray:
    """``V(phi) = I + (1 - cos t)/t^2 [phi]_x + (t - sin t)/t^3 [phi]_x^2``: SE(3)'s exponential maps ``nu`` to ``V nu``."""
    theta = float(np.linalg.norm(phi))
    S = _skew(phi)
    if theta < _SMALL_ANGLE:
        a = 0.5 - theta * theta / 24.0
        b = 1.0 / 6.0 - theta * theta / 120.0
    else:
        a = 2.0 * np.sin(0.5 * theta) ** 2 / (theta * theta)  # (1 - cos t) / t^2 without the cancellation
        b = (theta - np.sin(theta)) / theta ** 3
    return np.eye(3) + a * S + b * (S @ S)


def _log_quaternion(quat) -> np.ndarray:
    """``phi`` with ``exp([phi]_x)`` the rotation of the unit quaternion ``quat``, ``|phi| <= pi``."""
    quat = np.asarray(quat, dtype=float)
    if quat[3] < 0.0:  # q and -q are one rotation: take the short way
        quat = -quat
    vec = quat[:3]
    s = float(np.linalg.norm(vec))
    theta = 2.0 * np.arctan2(s, quat[3])
    if s < 1e-12:
        return 2.0 * vec / quat[3]  # theta / s -> 2 / w
    return theta / s * vec


def _inverse_left_jacobian(phi) -> np.ndarray:
    """``V(phi)^{-1} = I - [phi]_x / 2 + (1 - t sin t / (2 (1 - cos t))) / t^2 [phi]_x^2``."""
    theta = float(np.linalg.norm(phi))
    S = _skew(phi)
    if theta < _SMALL_ANGLE:
        c = 1.0 / 12.0 + theta * theta / 720.0
    else:
        c = (1.0 - theta * np.sin(theta) / (2.0 * (1.0 - np.cos(theta)))) / (theta * theta)
    return np.eye(3) - 0.5 * S + c * (S @ S)


def integrate(q, v, dt: float = 1.0) -> np.ndarray:
    """``q (+) v dt``: the group exponential of SE(3) x R^n (Pinocchio's ``integrate(model, q, v * dt)``).

    The base moves along the body twist ``[v^B; omega^B] dt`` held constant over ``dt``:
    ``R_1 = R_0 exp([omega^B dt]_x)``, ``p_1 = p_0 + R_0 V(omega^B dt) v^B dt``; the joints
    add ``dq dt``.  The quaternion is the product ``q_0 exp(omega^B dt / 2)``, its sign chosen so
    that it stays on ``q_0``'s side (``q_0 . q_1 >= 0``) and normalised to first order, as
    Pinocchio's.

    Parameters
    ----------
    q : array_like, shape (7 + n,)
    v : array_like, shape (6 + n,)
    dt : float
        s.

    Returns
    -------
    ndarray, shape (7 + n,)
    """
    h = float(dt)
    # scalar arithmetic on Python floats: a plant calls this at every integration stage, where numpy's
    # per-call cost on 3- and 4-vectors would dominate
    ql = np.asarray(q, dtype=float).tolist()
    vl = [e * h for e in np.asarray(v, dtype=float).tolist()]
    px, py, pz, x, y, z, w = ql[:7]
    nx, ny, nz, ox, oy, oz = vl[:6]
    th2 = ox * ox + oy * oy + oz * oz
    th = math.sqrt(th2)
    if th < _SMALL_ANGLE:  # Taylor series (truncation < 1e-18)
        s, c = 0.5 - th2 / 48.0, 1.0 - th2 / 8.0
        a, b = 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0
    else:
        sh = math.sin(0.5 * th)
        s, c = sh / th, math.cos(0.5 * th)
        a, b = 2.0 * sh * sh / th2, (th - math.sin(th)) / (th2 * th)  # (1 - cos t)/t^2 without the cancellation
    # t = V(omega dt) nu = nu + a (omega x nu) + b omega x (omega x nu)
    c1x, c1y, c1z = oy * nz - oz * ny, oz * nx - ox * nz, ox * ny - oy * nx
    c2x, c2y, c2z = oy * c1z - oz * c1y, oz * c1x - ox * c1z, ox * c1y - oy * c1x
    tx, ty, tz = nx + a * c1x + b * c2x, ny + a * c1y + b * c2y, nz + a * c1z + b * c2z
    # p_1 = p_0 + R_0 t (quaternion_to_matrix written out)
    p1 = [px + (1 - 2 * (y * y + z * z)) * tx + 2 * (x * y - z * w) * ty + 2 * (x * z + y * w) * tz,
          py + 2 * (x * y + z * w) * tx + (1 - 2 * (x * x + z * z)) * ty + 2 * (y * z - x * w) * tz,
          pz + 2 * (x * z - y * w) * tx + 2 * (y * z + x * w) * ty + (1 - 2 * (x * x + y * y)) * tz]
    # q_1 = q_0 (s omega dt, c), the Hamilton product written out
    bx, by, bz = s * ox, s * oy, s * oz
    rx = w * bx + x * c + y * bz - z * by
    ry = w * by - x * bz + y * c + z * bx
    rz = w * bz + x * by - y * bx + z * c
    rw = w * c - x * bx - y * by - z * bz
    k = 1.5 - 0.5 * (rx * rx + ry * ry + rz * rz + rw * rw)  # first-order normalisation, as Pinocchio's
    if rx * x + ry * y + rz * z + rw * w < 0.0:  # a rotation beyond pi: stay on q_0's side of the double cover
        k = -k
    return np.array(p1 + [k * rx, k * ry, k * rz, k * rw] + [qi + di for qi, di in zip(ql[7:], vl[6:])])


def difference(q0, q1) -> np.ndarray:
    """``v`` with ``integrate(q0, v) = q1``: ``log6(M_0^{-1} M_1)`` and ``q1 - q0`` on the joints (Pinocchio's ``difference``).

    Parameters
    ----------
    q0, q1 : array_like, shape (7 + n,)

    Returns
    -------
    ndarray, shape (6 + n,)
        ``[nu (m, in B_0); phi (rad, in B_0); dq]``, the rotation part of angle at most pi.
    """
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    conj0 = q0[3:7] * np.array([-1.0, -1.0, -1.0, 1.0])
    phi = _log_quaternion(quaternion_multiply(conj0, q1[3:7]))
    t = quaternion_to_matrix(q0[3:7]).T @ (q1[0:3] - q0[0:3])
    return np.concatenate((_inverse_left_jacobian(phi) @ t, phi, q1[7:] - q0[7:]))


class FreeFlyerView:
    """The free-flyer model of a :class:`~amv_codegen.runtime.model.Model` (``model.freeflyer``).

    The same vehicle (payload and inertial parameters of the model it views), with
    Pinocchio's ``JointModelFreeFlyer`` root: ``q`` (7 + n,), ``v`` (6 + n,) as in the
    module docstring.  Every method takes one state (no batches) and returns float64 arrays.
    """

    def __init__(self, model):
        self._model = model
        self.n_joints: int = model.n_joints
        self.nq: int = 7 + model.n_joints
        self.nv: int = 6 + model.n_joints

    def _q(self, q) -> np.ndarray:
        if type(q) is not np.ndarray or q.dtype != np.float64 or q.shape != (self.nq,):
            q = np.asarray(q, dtype=float).reshape(-1)
            if q.shape != (self.nq,):
                raise ValueError(f"q must have shape ({self.nq},), got {q.shape}")
        x, y, z, w = q[3:7].tolist()  # Python floats: cheaper than a numpy dot on four numbers
        norm2 = x * x + y * y + z * z + w * w
        # |norm - 1| <= tol, checked on the square (no sqrt on the valid path)
        if not (1.0 - QUATERNION_TOLERANCE) ** 2 <= norm2 <= (1.0 + QUATERNION_TOLERANCE) ** 2:
            raise ValueError(f"q[3:7] must be a unit quaternion [qx, qy, qz, qw], got norm {math.sqrt(norm2)!r}")
        return q

    def _v(self, x, n: int, name: str) -> np.ndarray:
        if type(x) is np.ndarray and x.dtype == np.float64 and x.shape == (n,):
            return x
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (n,):
            raise ValueError(f"{name} must have shape ({n},), got {x.shape}")
        return x

    def _call(self, name: str, *args):
        """The outputs of kernel ``name`` (a list), the model inputs appended; the extension's fast call when it takes them."""
        return self._model._f[name](*args, *self._model._p)

    def _call1(self, name: str, *args) -> np.ndarray:
        """The one output of kernel ``name``: the fast call (no copies) for contiguous float64 inputs, else the generic one."""
        f = self._model._f[name]
        fast = getattr(f, "fast", None)
        if fast is not None:
            out = fast(*args, *self._model._p)
            if out is not None:
                return out
        return f(*args, *self._model._p)[0]

    # --------------------------------------------------------------- kinematics
    def ee_pose(self, q) -> tuple[np.ndarray, np.ndarray]:
        """End-effector pose: ``p_e`` (3,) m, world; ``R_e`` (3, 3), end-effector frame to world (eq. (1)-(2))."""
        p, R = self._model._f["ff_ee_pose"](self._q(q))
        return p, R

    def jacobians(self, q) -> np.ndarray:
        """``J`` (6, nv): ``[dp_e (m/s); omega_e (rad/s)] = J v``, world axes (Pinocchio's LOCAL_WORLD_ALIGNED frame Jacobian)."""
        return self._model._f["ff_jacobians"](self._q(q))[0]

    # ----------------------------------------------------------------- dynamics
    def mass_matrix(self, q) -> np.ndarray:
        """``M(q)`` (nv, nv), symmetric positive definite (Pinocchio's ``crba``); depends on the joints only."""
        return self._call1("ff_mass_matrix", self._q(q))

    def bias(self, q, v) -> np.ndarray:
        """``h(q, v) = C(q, v) v + g(q)`` (nv,): Pinocchio's ``nonLinearEffects``."""
        return self._call1("ff_bias", self._q(q), self._v(v, self.nv, "v"))

    def gravity(self, q) -> np.ndarray:
        """``g(q)`` (nv,): Pinocchio's ``computeGeneralizedGravity``."""
        return self._call1("ff_gravity", self._q(q))

    def forward_dynamics(self, q, v, u) -> np.ndarray:
        """``dv`` (nv,) solving ``M(q) dv + h(q, v) = u`` (Pinocchio's ``aba``).

        Parameters
        ----------
        q : array_like, shape (7 + n,)
        v : array_like, shape (6 + n,)
        u : array_like, shape (6 + n,)
            ``[f^B (N); m^B (N m, about B's origin); tau]``, base terms in B.
        """
        return self._call1("ff_forward_dynamics", self._q(q), self._v(v, self.nv, "v"), self._v(u, self.nv, "u"))

    def fd_commands(self, q, v, c) -> np.ndarray:
        """``dv`` (nv,) under the actuator commands ``c = [T, tau_x, tau_y, tau_z, tau_1..n]`` (4 + n,).

        Equals ``forward_dynamics(q, v, generalized_force(q, c[0], c[1:4], c[4:]))``.
        """
        return self._call1("ff_fd_commands", self._q(q), self._v(v, self.nv, "v"), self._v(c, 4 + self.n_joints, "c"))

    def fd_external(self, q, v, c, w_ext) -> np.ndarray:
        """``dv`` (nv,) under the commands ``c`` (4 + n,) and an external base wrench ``w_ext`` (6,) at B's origin, in B.

        ``w_ext = [f_x, f_y, f_z (N); m_x, m_y, m_z (N m)]`` adds to ``u[0:6]``.
        """
        return self._call1("ff_fd_external", self._q(q), self._v(v, self.nv, "v"), self._v(c, 4 + self.n_joints, "c"),
                           self._v(w_ext, 6, "w_ext"))

    def generalized_force(self, q, thrust, body_moment, joint_torque) -> np.ndarray:
        """``u = [W [T; tau_b]; tau]`` (nv,): the actuator's body wrench at B's origin in B, then the joint torques.

        In free-flyer coordinates eq. (9) needs no coordinate map: the wrench of the
        actuator's wrench matrix ``W`` (thrust along +z_B for the ideal wrench) is the
        base's generalized force itself.  ``q`` is checked only (``u`` does not depend on it).

        Parameters
        ----------
        q : array_like, shape (7 + n,)
        thrust : float
            N.
        body_moment : array_like, shape (3,)
            N m, in B.
        joint_torque : array_like, shape (n,)
            N m (revolute) or N (prismatic).
        """
        self._q(q)
        t = np.asarray(thrust, dtype=float)
        if t.size != 1:
            raise ValueError(f"thrust must be a scalar, got shape {t.shape}")
        base = np.concatenate((t.reshape(1), self._v(body_moment, 3, "body_moment")))
        W = self._model.actuator.wrench_matrix()
        return np.concatenate((W @ base, self._v(joint_torque, self.n_joints, "joint_torque")))

    def rotor_generalized_force(self, q, rotor_thrust, joint_torque) -> np.ndarray:
        """``u = [W f; tau]`` (nv,): the rotors' body wrench at B's origin in B (``W`` (6, nr), docs/rotors.md), the joint torques.

        Parameters
        ----------
        q : array_like, shape (7 + n,)
        rotor_thrust : array_like, shape (nr,)
            N, along each rotor's axis.
        joint_torque : array_like, shape (n,)
        """
        self._q(q)
        m = self._model
        if m.rotors is None:
            raise ValueError(f"model {m.name!r} has no [[rotor]] tables")
        w = m.rotors.wrench_matrix @ self._v(rotor_thrust, m.rotor_count, "rotor_thrust")
        return np.concatenate((w, self._v(joint_torque, self.n_joints, "joint_torque")))

    # ------------------------------------------------------------ conserved quantities
    def energy(self, q, v) -> tuple[float, float]:
        """``(kinetic, potential)`` energy, J (potential zero at z = 0, gravity along -z world)."""
        T, V = self._call("ff_energy", self._q(q), self._v(v, self.nv, "v"))
        return float(T[0]), float(V[0])

    def kinetic_energy(self, q, v) -> float:
        """``v^T M(q) v / 2``, J (Pinocchio's ``computeKineticEnergy``)."""
        return self.energy(q, v)[0]

    def potential_energy(self, q) -> float:
        """``g (m z + e_z^T R_b m c)``, J, zero at z = 0 (Pinocchio's ``computePotentialEnergy``)."""
        return self.energy(q, np.zeros(self.nv))[1]

    def momentum(self, q, v) -> np.ndarray:
        """World linear momentum ``P`` (kg m/s) and angular momentum about the world origin ``L_O`` (kg m^2/s), (6,).

        From the base rows of ``M(q) v``, the spatial momentum at B's origin in B:
        ``P = R_b (M v)[0:3]``, ``L_O = R_b (M v)[3:6] + p_b x P``.  Both are constant in a
        torque-free motion without gravity.
        """
        q = self._q(q)
        h = self.mass_matrix(q) @ self._v(v, self.nv, "v")
        R = quaternion_to_matrix(q[3:7])
        P = R @ h[0:3]
        return np.concatenate((P, R @ h[3:6] + np.cross(q[0:3], P)))

    # ------------------------------------------------------------- the group
    def integrate(self, q, v, dt: float = 1.0) -> np.ndarray:
        """``q (+) v dt`` on SE(3) x R^n (:func:`integrate`, Pinocchio's ``integrate``), shape (nq,)."""
        return integrate(self._q(q), self._v(v, self.nv, "v"), dt)

    def difference(self, q0, q1) -> np.ndarray:
        """``v`` with ``integrate(q0, v) = q1`` (:func:`difference`, Pinocchio's ``difference``), shape (nv,)."""
        return difference(self._q(q0), self._q(q1))

    def neutral(self) -> np.ndarray:
        """The configuration at the origin, level, joints at zero: ``[0, 0, 0, 0, 0, 0, 1, 0..0]`` (nq,)."""
        q = np.zeros(self.nq)
        q[6] = 1.0
        return q

    def __repr__(self) -> str:
        return f"FreeFlyerView({self._model.name!r}, nq={self.nq}, nv={self.nv})"
