"""The paper's hierarchical controller (section CONTROL, Figure 3), one module per law.

* :mod:`.clik` -- closed-loop inverse kinematics, eq. (10)
* :mod:`.attitude` -- roll/pitch PD (11), yaw PID (12)
* :mod:`.position` -- x-y PID (13) -> roll/pitch demands, z PID (14) -> thrust
* :mod:`.joint` -- joint PD (15), optional gravity compensation
* :mod:`.hierarchy` -- the composition, its explicit state and the exact ``kdd`` loop solve
"""

from amv_codegen.laws.attitude import body_yaw_rate, roll_pitch_pd, yaw_moment, yaw_pid
from amv_codegen.laws.clik import ClikResult, chi_from_gamma, clik_rate, damped_pinv, gamma_from_chi
from amv_codegen.laws.hierarchy import ControllerState, ControlOutput, HierarchicalController, Target
from amv_codegen.laws.joint import joint_pd
from amv_codegen.laws.position import to_heading_frame, xy_accel_sensitivity, xy_pid, z_accel_sensitivity, z_pid

__all__ = [
    "ClikResult",
    "ControlOutput",
    "ControllerState",
    "HierarchicalController",
    "Target",
    "body_yaw_rate",
    "chi_from_gamma",
    "clik_rate",
    "damped_pinv",
    "gamma_from_chi",
    "joint_pd",
    "roll_pitch_pd",
    "to_heading_frame",
    "xy_accel_sensitivity",
    "xy_pid",
    "yaw_moment",
    "yaw_pid",
    "z_accel_sensitivity",
    "z_pid",
]
