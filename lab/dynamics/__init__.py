"""Rigid-body dynamics on top of the robot description (Pinocchio).

Modules (import them directly; importing ``lab.dynamics`` loads neither Pinocchio nor
MuJoCo):
    wrench_prediction  ``WrenchPredictor``: the wrench the arm exerts on the base, from the
                       MPC plan at t + [0, 0.2, 0.4, 0.6, 0.8] s (paper Sec. III-B), and
                       ``MountSensor`` / ``mount_wrench_mujoco``: the same wrench
                       measured in MuJoCo
"""
