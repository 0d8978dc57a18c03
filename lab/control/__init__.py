"""Controllers that run next to the physics.

Modules:
    mpc              the arm MPC (paper Sec. III-B): ``ArmMpc`` and its configuration
    workspace        ``Workspace``: the reachable shell around the shoulder, out of the trunk
    ik               inverse kinematics of a target (mink), the reachable point nearest to it
    arm_controller   computed-torque tracking of an MPC plan, and the hold at rest
    locomotion       ``LocomotionController``: the trained policy as the app runs it
"""
