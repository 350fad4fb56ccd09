"""Random controller cases shared by the C-controller and firmware golden tests (not a test module)."""

from __future__ import annotations

import math

import numpy as np

from amv_codegen.spec.config import Limits
from amv_codegen.laws import Target, gamma_from_chi

#: Limit sets the single-step comparisons cycle through: none, tight (they clip), loose.
LIMIT_SETS = {
    "none": Limits(),
    "tight": Limits(thrust=(0.0, 15.0), body_moment=0.1, tilt=0.05, joint_torque=0.2, joint_position=(-0.5, 0.5)),
    "loose": Limits(thrust=(5.0, 40.0), body_moment=(0.5, 0.5, 0.2), tilt=0.3, joint_torque=(1.0, 0.5),
                    joint_position=((-1.0, 1.0), (-2.0, 2.0))),
}


def random_case(rng: np.random.Generator, n: int, near_singular: bool = False):
    """``(chi, dchi, gamma_r, target)`` of one control period, for an arm of ``n`` joints (callers draw the rest).

    ``near_singular``: no roll and shoulder + pitch = +-90 deg, so the wrist-roll
    and yaw axes align and J_gamma is (nearly) singular: damped least squares.
    """
    chi = np.concatenate((rng.uniform(-1, 1, 2), rng.uniform(1, 3, 1), rng.uniform(-math.pi, math.pi, 1),
                          rng.uniform(-0.4, 0.4, 2), rng.uniform(-1.2, 1.2, n)))
    dchi = rng.uniform(-1, 1, 6 + n)
    gamma_r = gamma_from_chi(chi) + rng.uniform(-0.3, 0.3, 4 + n)
    if near_singular:
        chi[5] = 0.0
        gamma_r[4] = math.copysign(math.pi / 2, rng.uniform(-1, 1)) - chi[4] + rng.uniform(-5e-4, 5e-4)
    rate = rng.uniform(-0.2, 0.2, 6) if rng.uniform() < 0.5 else None
    return chi, dchi, gamma_r, Target(rng.uniform(-1, 1, 3) + [0, 0, 2], rng.uniform(-0.5, 0.5, 3), rate=rate)
