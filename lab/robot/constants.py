"""Robot facts for ALMA (ANYmal C + a DynaArm-like 4-DOF arm), with their sources.

Everything else in ``lab.robot`` derives from the numbers here and from the ANYmal C URDF
shipped by the PyPI package ``example-robot-data`` (BSD-3, ANYbotics). Nothing outside
``lab.robot`` should hard-code a robot number.

Sources:
    [ERD]  example-robot-data 6.0.0, ``robots/anymal_c_simple_description/urdf/anymal.urdf``.
    [DA]   Duatic DynaArm public description (BSD-3): joint names/axes, link lengths,
           masses, 40 Nm / 4 rad/s drives, joint limits. Facts only; our geometry is ours.
    [MA22] Ma et al., RA-L 2022, Sec. IV-C: arm variants (light, long, heavy, wrist, brick).
    [LEE20] Lee et al., Science Robotics 2020: joint PD gains and foot trajectory generator.
"""

from __future__ import annotations

import math

# ---------------------------------------------------------------------------------------
# ANYmal C [ERD]
# ---------------------------------------------------------------------------------------
ANYMAL_URDF_PACKAGE = "example-robot-data"
ANYMAL_URDF_SUBDIR = "cmeel.prefix/share/example-robot-data/robots/anymal_c_simple_description"
ANYMAL_URDF_FILE = "urdf/anymal.urdf"
ANYMAL_MASS_KG = 52.13  # sum of the URDF link masses (rounded), see tests/test_robot.py

LEGS = ("LF", "RF", "LH", "RH")
LEG_JOINT_SUFFIXES = ("HAA", "HFE", "KFE")
LEG_JOINTS = tuple(f"{leg}_{j}" for leg in LEGS for j in LEG_JOINT_SUFFIXES)
FOOT_FRAMES = tuple(f"{leg}_FOOT" for leg in LEGS)
# The contact sphere of each foot sits 0.0225 m above the URDF FOOT frame along its z [ERD].
FOOT_SPHERE_OFFSET_Z = 0.0225
FOOT_SPHERE_RADIUS = 0.03

# Joint PD used for the legs (position actuators) [LEE20]; effort limit [ERD].
LEG_KP = 80.0  # Nm/rad
LEG_KD = 2.0  # Nm s/rad
LEG_EFFORT_NM = 80.0
LEG_VELOCITY_RAD_S = 7.5

# Nominal standing posture: HAA 0, HFE +-0.4, KFE -+0.8 (front legs HFE +, hind legs HFE -).
NOMINAL_LEG_Q = {
    "LF": (0.0, 0.4, -0.8),
    "RF": (0.0, 0.4, -0.8),
    "LH": (0.0, -0.4, 0.8),
    "RH": (0.0, -0.4, 0.8),
}
# Base origin height at which the nominal stance puts the foot spheres 2.5 mm above flat
# ground (checked in tests); it settles at ~0.5 m under kp 80.
SPAWN_BASE_HEIGHT = 0.55

# The hatch link's URDF inertia has identical off-diagonal entries (0.001) that make the
# tensor singular / not positive definite; we zero its off-diagonals.
SINGULAR_INERTIA_LINKS = ("hatch",)

# ---------------------------------------------------------------------------------------
# DynaArm-like 4-DOF arm [DA], mounted on top of the base (our choice of mount, below).
# ---------------------------------------------------------------------------------------
ARM_JOINTS = ("SH_ROT", "SH_FLE", "EL_FLE", "FA_ROT")
ARM_EFFORT_NM = 40.0
ARM_VELOCITY_RAD_S = 4.0
ARM_JOINT_LIMITS = {
    "SH_ROT": (-1.5 * math.pi, 1.5 * math.pi),
    "SH_FLE": (-(math.pi / 2 + 0.3), math.pi / 2 + 0.3),
    "EL_FLE": (-math.pi, math.pi),
    "FA_ROT": (-1.5 * math.pi, 1.5 * math.pi),
}
# Joint-level acceleration bound used by the MPC (our assumption; 40 Nm on ~1 kg m^2).
ARM_ACCELERATION_RAD_S2 = 20.0
# Reflected rotor inertia of each arm drive (our assumption: rotor ~1e-5 kg m^2 through a
# ~45:1 gear). It also keeps the light forearm roll joint numerically well behaved.
ARM_ARMATURE = 0.02  # kg m^2

# Mount frame of the arm in the ANYmal base frame (our choice: front top of the body).
ARM_MOUNT_POS = (0.22, 0.0, 0.125)  # on the top shell (its top is at z ~0.123)
# Link lengths [DA]: arm base (mount -> SH_ROT), shoulder (SH_ROT -> SH_FLE),
# upper arm 0.412 m (SH_FLE -> EL_FLE), forearm ~0.41 m from EL_FLE to the tool point,
# of which the last 0.25 m lie beyond FA_ROT in the 4-DOF variant.
ARM_BASE_HEIGHT = 0.05
ARM_SHOULDER_HEIGHT = 0.10
ARM_UPPER_LENGTH = 0.412
ARM_FOREARM_LENGTH = 0.41
ARM_FA_ROT_TO_EE = 0.25
# Link masses [DA] (4-DOF chain ~7.4 kg).
ARM_MASS = {
    "base": 1.894,  # fixed to the ANYmal base
    "shoulder": 2.644,  # moves with SH_ROT
    "upper_arm": 1.394,  # moves with SH_FLE
    "elbow": 1.1,  # moves with EL_FLE (proximal forearm)
    "forearm": 0.342,  # moves with FA_ROT (distal forearm)
}
# Link radii for inertia and collision primitives (our approximation of the shells).
ARM_LINK_RADIUS = {"base": 0.06, "shoulder": 0.06, "upper_arm": 0.045, "elbow": 0.045}
ARM_LINK_RADIUS["forearm"] = 0.035

# Variants [MA22]: long forearm 0.6 m with its mass scaled by length; 3 kg end-effector;
# 1.8 kg wrist; a fixed brick (our numbers: a standard 215 x 102.5 x 65 mm, 2.3 kg brick).
LONG_FOREARM_LENGTH = 0.6
HEAVY_EE_MASS = 3.0
HEAVY_EE_RADIUS = 0.06
WRIST_MASS = 1.8
WRIST_RADIUS = 0.05
WRIST_LENGTH = 0.12
BRICK_MASS = 2.3
BRICK_SIZE = (0.215, 0.1025, 0.065)

# Rest posture of the arm (folded above the front of the body, EE ~0.45 m above the base).
ARM_REST_Q = (0.0, -0.2, 2.4, 0.0)
