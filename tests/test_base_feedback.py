"""The arm's base-motion feedback (``lab.control.base_feedback``): the joint correction puts
the end-effector where the plan meant it, on the base that was measured."""

from __future__ import annotations

import math
from types import SimpleNamespace

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from lab.control.base_feedback import BaseFeedback
from lab.robot import build_alma
from lab.robot import conventions as cv
from lab.robot.pinocchio_model import build_pinocchio
from lab.robot.spatial import rpy_to_matrix

Q_ARM = np.array([0.1, 0.8, 1.6, 0.2])  # rad: the hand 0.83 m ahead, 0.22 m up, far from singular


@pytest.fixture(scope="module")
def fb() -> BaseFeedback:
    desc = build_alma("heavy")
    L = cv.JointLayout.of(desc)
    return BaseFeedback(build_pinocchio(desc), L.arm_q, L.arm_v, velocity_gain=1.0)


def _plan(b0: np.ndarray, v: np.ndarray | None = None) -> SimpleNamespace:
    """A plan whose base starts at ``b0`` (6,) at t = 1 s and moves at ``v`` (6,) per s
    (None: stands)."""
    t = np.linspace(0.0, 1.0, 21)
    rate = np.zeros(6) if v is None else v
    return SimpleNamespace(t0=1.0, t=t, base_pose=b0 + t[:, None] * rate)


def _ee(fb: BaseFeedback, p: np.ndarray, R: np.ndarray, q: np.ndarray) -> np.ndarray:
    return p + R @ fb.ee_base(q)[0]


B0 = np.array([0.3, -0.2, 0.52, 0.02, -0.05, 0.7])  # [p, roll, pitch, yaw]


def test_no_correction_when_the_base_is_where_the_plan_has_it(fb):
    R = rpy_to_matrix(B0[3:6])
    dq, dqd = fb.correction(_plan(B0), 1.0, Q_ARM, B0[0:3], R, np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(dq, 0.0, atol=1e-12)
    np.testing.assert_allclose(dqd, 0.0, atol=1e-9)


def test_a_displaced_base_is_made_up_for_by_the_arm(fb):
    """The measured base 1 cm off and tilted by 3.7 degrees: the corrected joints put the
    end-effector within 3 mm of where the plan's joints put it on the plan's base (it was
    4.6 cm off before; one linearised step leaves 1.9 mm; with the plan's tilt taken for
    the measured one, over 1 cm is left)."""
    meas = B0 + np.array([0.01, -0.004, 0.008, 0.05, -0.04, 0.006])
    Rm, Rp = rpy_to_matrix(meas[3:6]), rpy_to_matrix(B0[3:6])
    want = _ee(fb, B0[0:3], Rp, Q_ARM)
    before = np.linalg.norm(_ee(fb, meas[0:3], Rm, Q_ARM) - want)
    dq, _ = fb.correction(_plan(B0), 1.0, Q_ARM, meas[0:3], Rm, np.zeros(3), np.zeros(3))
    after = np.linalg.norm(_ee(fb, meas[0:3], Rm, Q_ARM + dq) - want)
    assert 0.03 < before < 0.06 and after < 3e-3, (before, after)
    wrong, _ = fb.correction(_plan(B0), 1.0, Q_ARM, meas[0:3], Rp, np.zeros(3), np.zeros(3))
    assert np.linalg.norm(_ee(fb, meas[0:3], Rm, Q_ARM + wrong) - want) > 0.01


def test_a_base_moving_otherwise_than_planned_is_made_up_for_in_velocity(fb):
    """The plan's base moves at 0.1 m/s forward and 0.2 rad/s in pitch, the measured one
    stands: the joints' velocity correction gives the end-effector (world frame) the
    velocity the plan means, within 2 %; at gain 0.5 it is half the correction."""
    v = np.array([0.1, 0.0, 0.0, 0.0, 0.2, 0.0])
    plan, R = _plan(B0, v), rpy_to_matrix(B0[3:6])
    _, dqd = fb.correction(plan, 1.0, Q_ARM, B0[0:3], R, np.zeros(3), np.zeros(3))
    _, J = fb.ee_base(Q_ARM)
    r = fb.ee_base(Q_ARM)[0]
    h = 1e-4
    planned = (_ee(fb, *_pose(B0 + h * v), Q_ARM) - _ee(fb, *_pose(B0), Q_ARM)) / h
    got = R @ J @ dqd
    assert np.linalg.norm(got - planned) < 0.02 * np.linalg.norm(planned), (got, planned)
    assert np.linalg.norm(planned) > 0.1 and np.linalg.norm(r) > 0.3
    half = BaseFeedback(fb.model, fb.arm_q, fb.arm_v, velocity_gain=0.5)
    _, dqd2 = half.correction(plan, 1.0, Q_ARM, B0[0:3], R, np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(dqd2, 0.5 * dqd, rtol=1e-9, atol=1e-12)


def _pose(b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return b[0:3], rpy_to_matrix(b[3:6])


def test_a_far_off_base_does_not_throw_the_arm(fb):
    """A base 0.5 m and 1 m/s away from the plan's (a fall, a reset): each joint's
    correction stays within its clip."""
    meas = B0 + np.array([0.5, 0.0, -0.3, 0.4, 0.0, 0.0])
    R = rpy_to_matrix(meas[3:6])
    dq, dqd = fb.correction(_plan(B0), 1.0, Q_ARM, meas[0:3], R, np.ones(3), np.zeros(3))
    assert np.all(np.abs(dq) <= fb.max_rad + 1e-12) and np.all(np.abs(dqd) <= fb.max_rad_s)
    assert np.max(np.abs(dq)) == pytest.approx(fb.max_rad)


def test_bad_settings_say_what_is_allowed(fb):
    for kw, msg in (
        ({"velocity_gain": 1.5}, "velocity_gain must be in"),
        ({"damping_m": 0.0}, "damping_m must be > 0"),
        ({"max_rad": -1.0}, "must be > 0"),
    ):
        with pytest.raises(ValueError, match=msg):
            BaseFeedback(fb.model, fb.arm_q, fb.arm_v, **kw)


def test_a_base_moving_when_the_plan_has_it_still_is_held_off(fb):
    """The plan's base stands; the measured one moves at v = (0.05, -0.1, 0.08) m/s and
    w = (0.2, -0.1, 0.3) rad/s (world): the correction's end-effector velocity cancels what
    that motion gives the hand (a finite difference of the moved base), within 2 %."""
    v, w = np.array([0.05, -0.1, 0.08]), np.array([0.2, -0.1, 0.3])
    R = rpy_to_matrix(B0[3:6])
    _, dqd = fb.correction(_plan(B0), 1.0, Q_ARM, B0[0:3], R, v, w)
    h = 1e-5
    R1 = pin.exp3(h * w) @ R
    carried = (_ee(fb, B0[0:3] + h * v, R1, Q_ARM) - _ee(fb, B0[0:3], R, Q_ARM)) / h
    got = R @ fb.ee_base(Q_ARM)[1] @ dqd
    assert np.linalg.norm(carried) > 0.1
    assert np.linalg.norm(got + carried) < 0.02 * np.linalg.norm(carried), (got, carried)


class _StillPlan:
    """A plan that holds the arm at ``Q_ARM`` on a base standing at ``b0`` (6,)."""

    def __init__(self, b0: np.ndarray) -> None:
        self.t0, self.t = 0.0, np.linspace(0.0, 1.0, 21)
        self.base_pose = np.tile(b0, (21, 1))

    def joint_reference(self, t_abs: float | np.ndarray) -> tuple[np.ndarray, ...]:
        return Q_ARM.copy(), np.zeros(4), np.zeros(4)


def test_the_controller_reads_the_free_joint_as_mujoco_keeps_it():
    """``ArmComputedTorque`` on a MuJoCo model whose base turns about its own x axis at 0.3
    rad/s (MuJoCo's free joint: angular velocity in the body frame) under a base yawed by
    90 degrees, the plan's base still: the correction it applies is the one for the world
    angular velocity ``R w_body``, and none with the feedback off."""
    from lab.control.arm_controller import ArmComputedTorque
    from lab.robot.mujoco_model import build_mujoco

    desc = build_alma("heavy")
    model = build_mujoco(desc)
    data = mujoco.MjData(model)
    ctrl = ArmComputedTorque(desc, model)
    ctrl.use_base_feedback(True)
    assert ctrl.base_feedback is not None
    b0 = np.array([0.2, 0.1, 0.5, 0.0, 0.0, math.pi / 2])
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, rpy_to_matrix(b0[3:6]).ravel())
    data.qpos[0:3], data.qpos[3:7] = b0[0:3], quat
    data.qpos[ctrl.arm_qpos] = Q_ARM
    data.qvel[3:6] = [0.3, 0.0, 0.0]  # about the body's x axis: the world's y axis here
    plan = _StillPlan(b0)
    ctrl.torque_from_plan(data, plan, 0.0)
    assert ctrl.last_correction is not None
    R = rpy_to_matrix(b0[3:6])
    expect = ctrl.base_feedback.correction(
        plan, 0.0, Q_ARM, b0[0:3], R, np.zeros(3), np.array([0.0, 0.3, 0.0])
    )[1]
    np.testing.assert_allclose(ctrl.last_correction[1], expect, atol=1e-9)
    assert np.abs(expect).max() > 0.05
    ctrl.use_base_feedback(False)
    ctrl.torque_from_plan(data, plan, 0.0)
    assert ctrl.last_correction is None


def test_the_feedback_acts_only_while_the_base_stands():
    """``base_stands``: a plan held at an anchor, or whose base command stays within 0.05
    at every node, stands; one commanding 0.3 m/s sideways without an anchor walks, as
    does any plan under a manual command the policy walks on, and the controller then
    applies no correction, however far the measured base moves."""
    from lab.control.arm_controller import ArmComputedTorque
    from lab.control.base_feedback import STILL_COMMAND, base_stands
    from lab.robot.mujoco_model import build_mujoco

    cmd = np.zeros((21, 3))
    walk = cmd.copy()
    walk[:, 1] = 0.3
    assert base_stands(SimpleNamespace(anchor=None, base_cmd_plan=cmd))
    assert base_stands(SimpleNamespace(anchor=None, base_cmd_plan=cmd + STILL_COMMAND))
    assert not base_stands(SimpleNamespace(anchor=None, base_cmd_plan=walk))
    assert base_stands(SimpleNamespace(anchor=np.zeros(3), base_cmd_plan=walk))
    assert base_stands(SimpleNamespace())  # a plan without a base command
    # a pinned plan's base stands still, but a manual command walks the robot
    assert not base_stands(SimpleNamespace(anchor=None, base_cmd_plan=cmd), np.array([0.3, 0, 0]))
    assert base_stands(SimpleNamespace(anchor=None, base_cmd_plan=cmd), np.zeros(3))
    desc = build_alma("heavy")
    model = build_mujoco(desc)
    data = mujoco.MjData(model)
    ctrl = ArmComputedTorque(desc, model)
    ctrl.use_base_feedback(True)
    b0 = np.array([0.2, 0.1, 0.5, 0.0, 0.0, 0.0])
    data.qpos[0:3], data.qpos[3:7] = b0[0:3], [1.0, 0.0, 0.0, 0.0]
    data.qpos[ctrl.arm_qpos] = Q_ARM
    data.qvel[0:3] = [0.0, -0.5, 0.0]  # strafing faster than planned
    plan = _StillPlan(b0)
    for anchor, applied in ((None, False), (np.zeros(3), True)):
        plan.anchor, plan.base_cmd_plan = anchor, walk  # type: ignore[attr-defined]
        ctrl.torque_from_plan(data, plan, 0.0)
        assert (ctrl.last_correction is not None) == applied
    assert ctrl.last_correction is not None and np.abs(ctrl.last_correction[1]).max() > 0.1
    ctrl.base_command = np.array([0.0, -0.5, 0.0])  # the policy walks on a manual command
    ctrl.torque_from_plan(data, plan, 0.0)
    assert ctrl.last_correction is None


def test_the_sim_keeps_the_setting_across_arm_switches_and_seeds_the_plan_less_it():
    """``AlmaSim.base_feedback``: on by default, off and on again from the GUI's checkbox,
    kept when the arm is switched; while on, the MPC is seeded with the arm's joints less
    the correction last applied (a step of the plan's own base model, not the base's);
    under a manual walking command none is applied."""
    from lab.deploy.sim import AlmaSim

    sim = AlmaSim(arm="heavy", scene="flat")
    assert sim.base_feedback and sim.arm_ctrl.base_feedback is not None
    sim.step(60)  # the next step ticks the MPC (every second one)
    assert sim.arm_ctrl.last_correction is not None
    dq, dqd = (v.copy() for v in sim.arm_ctrl.last_correction)
    assert np.all(np.isfinite(dq)) and np.all(np.isfinite(dqd)) and np.any(dqd != 0.0)
    jobs, tick = [], sim.mpc_runner.tick
    sim.mpc_runner.tick = lambda job, cfg: jobs.append(job) or tick(job, cfg)  # type: ignore[method-assign]
    L, d = sim.layout, sim.data
    q, qd = d.qpos[L.arm_q].copy(), d.qvel[L.arm_v].copy()
    sim.step(1)
    np.testing.assert_array_equal(jobs[0][3], q - dq)
    np.testing.assert_array_equal(jobs[0][4], qd - dqd)
    sim.mpc_runner.tick = tick  # type: ignore[method-assign]
    sim.base_feedback = False
    assert sim.arm_ctrl.base_feedback is None and sim.arm_ctrl.last_correction is None
    sim.step(4)
    assert sim.arm_ctrl.last_correction is None
    sim.set_arm("light")
    assert not sim.base_feedback and sim.arm_ctrl.base_feedback is None
    sim.base_feedback = True
    sim.step(4)
    assert sim.arm_ctrl.base_feedback is not None and sim.arm_ctrl.last_correction is not None
    sim.set_manual_command(np.array([0.3, 0.0, 0.0]))  # a manual walk: held off
    sim.step(12)
    assert sim.arm_ctrl.last_correction is None
    sim.set_manual_command(None)
    sim.step(12)
    assert sim.arm_ctrl.last_correction is not None
    sim.close()
