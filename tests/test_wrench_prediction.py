"""Wrench prediction (Pinocchio RNEA on the plan) vs the mount reaction MuJoCo measures."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import mujoco
import numpy as np
import pytest

from lab.bench.mpc import (
    exp2_reference,
    piecewise_reference,
    random_targets,
    run_closed_loop,
)
from lab.control.ik import build_welded_mujoco
from lab.control.mpc import ArmMpc, BaseModelParams, MpcConfig
from lab.dynamics.wrench_prediction import (
    HORIZON_OFFSETS_S,
    WrenchPredictor,
    base_link_wrench,
    mount_wrench_mujoco,
)
from lab.robot import build_alma
from lab.robot import constants as C
from lab.robot.spatial import rpy_to_matrix

ARMED = ("light", "heavy", "long", "wrist", "brick")
TILT = (0.2, -0.3, 0.7)  # roll, pitch, yaw of the welded base in the static checks


def _arm_indices(desc, model):
    arm = desc.arm.joints
    return (
        np.array([model.joint(j).qposadr[0] for j in arm]),
        np.array([model.joint(j).dofadr[0] for j in arm]),
        np.array([model.actuator(j).id for j in arm]),
    )


@pytest.mark.parametrize("arm", ARMED)
def test_static_prediction_matches_mount_sensor(arm):
    """Arm held still (torques = MuJoCo bias) on a tilted welded base: the predicted wrench
    equals the sensor reaction + base-link weight to 1e-9 relative."""
    desc = build_alma(arm)
    model = build_welded_mujoco(desc, (0.1, -0.2, 0.5), TILT)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    qa, dof, act = _arm_indices(desc, model)
    wp = WrenchPredictor(desc)
    R = rpy_to_matrix(TILT)
    rng = np.random.default_rng(1)
    for _ in range(4):
        q = rng.uniform(-1.5, 1.5, 4)  # inside the joint ranges: no limit forces
        data.qpos[qa], data.qvel[:] = q, 0.0
        mujoco.mj_forward(model, data)
        data.ctrl[act] = data.qfrc_bias[dof]  # gravity compensation: qacc = 0
        mujoco.mj_forward(model, data)
        assert np.abs(data.qacc[dof]).max() < 1e-9
        measured = mount_wrench_mujoco(desc, model, data)
        predicted = wp.wrench(R, q, np.zeros(4), np.zeros(4))
        np.testing.assert_allclose(predicted, measured, rtol=0, atol=1e-9 * 100.0)
        # Statics: the force is the total arm weight, rotated into the base frame.
        m_arm = sum(b.inertial.mass for b in desc.bodies if b.name.startswith("arm_"))
        assert desc.arm is not None
        m_total = m_arm + desc.arm.base_link_inertial.mass
        np.testing.assert_allclose(
            predicted[0:3], R.T @ np.array([0.0, 0.0, -9.81 * m_total]), atol=1e-9
        )


def test_prediction_matches_mujoco_for_any_motion():
    """RNEA with MuJoCo's own acceleration equals the sensor for random q, qd, torques."""
    desc = build_alma("heavy")
    model = build_welded_mujoco(desc, (0.0, 0.0, 0.5), TILT)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    qa, dof, act = _arm_indices(desc, model)
    wp = WrenchPredictor(desc)
    rng = np.random.default_rng(2)
    for _ in range(10):
        q, qd = rng.uniform(-1.5, 1.5, 4), rng.uniform(-4.0, 4.0, 4)
        data.qpos[qa], data.qvel[dof], data.ctrl[act] = q, qd, rng.uniform(-40, 40, 4)
        mujoco.mj_forward(model, data)
        measured = mount_wrench_mujoco(desc, model, data)
        predicted = wp.wrench(rpy_to_matrix(TILT), q, qd, data.qacc[dof])
        np.testing.assert_allclose(predicted, measured, rtol=0, atol=1e-8)


def test_upright_rest_weight_and_sign():
    """Upright base, arm at rest: Fz = -(arm + base link) g, Fx = Fy = Tz = 0; the moment
    is that of the weight about the base origin (the arm sits at the front, +x)."""
    desc = build_alma("heavy")
    assert desc.arm is not None
    wp = WrenchPredictor(desc)
    q = np.array(desc.arm.rest_q)
    w = wp.wrench(np.eye(3), q, np.zeros(4), np.zeros(4))
    m_total = 8.48 + C.ARM_MASS["base"]  # 7.374 - 1.894 + 3 kg moving, + the base link
    assert w[2] == pytest.approx(-9.81 * m_total, abs=0.1)
    assert w[2] == pytest.approx(-101.77, abs=0.01)
    np.testing.assert_allclose(w[[0, 1, 5]], 0.0, atol=1e-12)
    assert w[4] > 0.0  # weight ahead of the origin: nose-down moment (+y torque)
    link = base_link_wrench(desc, np.eye(3))
    assert link[2] == pytest.approx(-9.81 * C.ARM_MASS["base"])
    assert link[4] == pytest.approx(0.22 * 9.81 * C.ARM_MASS["base"])


@pytest.fixture(scope="module")
def heavy_mpc():
    desc = build_alma("heavy")
    return desc, ArmMpc(desc, MpcConfig(mobile_base=False), BaseModelParams(h_des=0.5))


def _tracked(desc, mpc, ref, seconds, preview=True):
    """Closed loop on ``ref``; per physics step after t = 0.2 s: the t+0 prediction, the
    measured reaction, the static (zero-motion) wrench at the plan's position, and whether
    a drive saturated (then the arm cannot follow the plan's acceleration)."""
    wp = WrenchPredictor(desc)
    rows: list[tuple[float, np.ndarray, np.ndarray, np.ndarray, bool]] = []

    def hook(t, model, data, plan):
        pred = wp.predict(plan, np.eye(3), t)[0]
        # data.qpos is now the post-step state; the sensor belongs to the step's start,
        # so the static part is taken at the plan's position (within ~1 mm of it).
        static = wp.wrench(np.eye(3), plan.joint_reference(t)[0], np.zeros(4), np.zeros(4))
        tau = data.ctrl[[model.actuator(j).id for j in desc.arm.joints]]
        saturated = bool(np.any(np.abs(tau) >= C.ARM_EFFORT_NM - 1e-9))
        rows.append((t, pred, mount_wrench_mujoco(desc, model, data), static, saturated))

    run_closed_loop(desc, mpc, ref, seconds, on_step=hook, preview=preview)
    t = np.array([r[0] for r in rows])
    sel = t >= 0.2
    pred, meas, static = (np.array([r[i] for r in rows])[sel] for i in (1, 2, 3))
    saturated = np.array([r[4] for r in rows])[sel]
    return pred, meas, static, saturated


def _report(pred, meas, static, saturated):
    """Max relative force / torque error, RMS error relative to the RMS inertial part of
    the measured wrench, and that RMS inertial part (6,), over unsaturated samples."""
    ok = ~saturated
    err = (pred - meas)[ok]
    f_rel = np.linalg.norm(err[:, :3], axis=1) / np.linalg.norm(meas[ok, :3], axis=1)
    t_rel = np.linalg.norm(err[:, 3:], axis=1) / np.linalg.norm(meas[ok, 3:], axis=1)
    dyn = (meas - static)[ok]  # inertial part of the measured wrench
    dyn_rel = np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(dyn**2))
    return f_rel.max(), t_rel.max(), dyn_rel, np.sqrt(np.mean(dyn**2, axis=0))


def test_prediction_along_tracked_trajectory_exp2(heavy_mpc):
    """MuJoCo closed loop (computed torque on the plan, base welded) on the paper's Exp. 2
    reference: the t+0 prediction from the plan matches the measured mount reaction."""
    desc, mpc = heavy_mpc
    pred, meas, static, saturated = _tracked(desc, mpc, exp2_reference, 2.5)
    assert not saturated.any()
    f_rel, t_rel, dyn_rel, dyn_rms = _report(pred, meas, static, saturated)
    assert f_rel < 0.02 and t_rel < 0.03  # measured: 0.2 % and 1 %
    assert dyn_rms[1] > 2.0  # the motion is dynamic: |Fy| inertial part of several N
    assert dyn_rel < 0.05  # measured: 0.5 % of the inertial part


def test_prediction_along_tracked_trajectory_jumps(heavy_mpc):
    """Unannounced target jumps (fast, acceleration-limited motion): where the drives can
    follow the plan (no torque saturation, which the MPC does not model) it still matches."""
    desc, mpc = heavy_mpc
    targets = random_targets(desc, mpc, 3, np.random.default_rng(5))
    pred, meas, static, saturated = _tracked(
        desc, mpc, piecewise_reference(targets, 0.8), 2.4, False
    )
    assert saturated.mean() < 0.1
    f_rel, t_rel, dyn_rel, dyn_rms = _report(pred, meas, static, saturated)
    assert dyn_rms.max() > 10.0  # tens of N / Nm of inertial wrench
    assert f_rel < 0.05 and t_rel < 0.05
    assert dyn_rel < 0.05


def test_sequence_layout_matches_policy_observation(heavy_mpc):
    """(5, 6) at t + [0, 0.2, ..., 0.8] s sampled from the plan; it is one env's row of the
    policy's ``wrench_pred_b`` and goes through the observation term unchanged."""
    from lab.envs.locomotion.observations import WRENCH_SCALE, wrench_prediction

    desc, mpc = heavy_mpc
    mpc.reset()
    q = np.array(desc.arm.rest_q)
    res = mpc.step(np.array([0.0, 0.0, 0.5, 0, 0, 0]), q, np.zeros(4), [0.7, 0.3, 0.9], t=2.0)
    wp = WrenchPredictor(desc)
    R = rpy_to_matrix((0.05, -0.1, 1.0))
    seq = wp.predict(res, R, t=2.0)
    assert seq.shape == (len(HORIZON_OFFSETS_S), 6) == (5, 6)
    for i, dt in enumerate(HORIZON_OFFSETS_S):
        np.testing.assert_allclose(seq[i], wp.wrench(R, *res.joint_reference(2.0 + dt)))
    assert np.all(seq[:, 2] < -90.0)  # the arm's weight pulls the base down
    fake: Any = SimpleNamespace(wrench_pred_b=seq[None], state=SimpleNamespace(num=1))
    obs = wrench_prediction(fake)
    np.testing.assert_allclose(obs[0], (seq / WRENCH_SCALE).ravel())


def test_predictor_rejects_bare_anymal():
    with pytest.raises(ValueError, match=r"no arm.*heavy"):
        WrenchPredictor(build_alma("none"))
