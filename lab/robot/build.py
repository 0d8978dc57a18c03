"""``build_alma``: the ALMA description for a named arm configuration."""

from __future__ import annotations

from lab.robot.anymal import anymal_bodies
from lab.robot.arm import arm_bodies, resolve_arm_config
from lab.robot.description import RobotDescription


def build_alma(arm: str = "heavy") -> RobotDescription:
    """ANYmal C (+ the arm configuration ``arm``) as one ``RobotDescription``.

    ``arm`` is one of ``lab.robot.ARM_CONFIG_NAMES``: ``none`` (bare ANYmal, used in
    training), ``light``, ``heavy`` (the paper's default), ``long``, ``wrist``, ``brick``.
    Raises ValueError listing the valid names for anything else.
    """
    cfg = resolve_arm_config(arm)
    bodies = anymal_bodies()
    spec = None
    if cfg is not None:
        extra, spec = arm_bodies(cfg, bodies[0])
        bodies.extend(extra)
    desc = RobotDescription(name=f"alma_{arm}", arm_config=arm, bodies=bodies, arm=spec)
    desc.validate()
    return desc
