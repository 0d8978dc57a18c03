"""Arm MPC (paper eq. 2-3, RTI with SQP + HPIPM), computed-torque controller and mink IK."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from lab.bench.mpc import (
    BASE_POSE,
    exp2_reference,
    piecewise_reference,
    random_targets,
    run_closed_loop,
    run_plan,
)
from lab.control.arm_controller import ArmComputedTorque, ComputedTorqueGains
from lab.control.ik import ArmIk, build_welded_mujoco
from lab.control.mpc import (
    ArmMpc,
    BaseModelParams,
    MpcConfig,
    MpcResult,
    MpcStatus,
    MpcWeights,
)
from lab.control.mpc.ocp import shift_expr
from lab.control.mpc.plan import clamp_command
from lab.control.mpc.targets import prepare_point, prepare_target
from lab.dynamics.arm_rnea import arm_inverse_dynamics_function
from lab.envs.locomotion.config import CommandConfig
from lab.paths import BASE_MODEL_PATH
from lab.robot import build_alma
from lab.robot import constants as C
from lab.robot.conventions import JointLayout
from lab.robot.hand_load import HandLoad
from lab.robot.pinocchio_model import build_pinocchio
from lab.robot.spatial import base_pose_from, rpy_to_matrix

ARMED = ("light", "heavy", "long", "wrist", "brick")
PARAMS = BaseModelParams(h_des=0.5)
LEVEL = np.array([0.0, 0.0, 0.5, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def heavy():
    desc = build_alma("heavy")
    return desc, ArmMpc(desc, MpcConfig(mobile_base=False), PARAMS)


def _finite(res: MpcResult) -> bool:
    arrays = (res.q, res.qd, res.qdd, res.base_pose, res.base_cmd, res.target_w, res.ee_w)
    return all(np.all(np.isfinite(a)) for a in arrays) and math.isfinite(res.target_error_m)


def _settle(mpc: ArmMpc, target, seconds=2.0, base=LEVEL, dt=0.01, log=None):
    """Plan-only loop (the next state is the plan at t + dt); returns the last result.
    ``log``: a list that receives each tick's base command."""
    assert mpc.desc.arm is not None
    q = np.array(mpc.desc.arm.rest_q)
    qd = np.zeros_like(q)
    b = base.copy()
    res = None
    for k in range(round(seconds / dt)):
        res = mpc.step(b, q, qd, target, t=k * dt)
        if log is not None:
            log.append(res.base_cmd)
        q, qd, _ = res.joint_reference(k * dt + dt)
        b = res.base_pose[0] + (dt / mpc.dt) * (res.base_pose[1] - res.base_pose[0])
    assert res is not None
    return res, q, b


# -- parameters and validation ----------------------------------------------------------
def test_base_model_file_loads():
    """policies/base_model.json (the documented defaults, or the fit) is valid."""
    data = json.loads(BASE_MODEL_PATH.read_text())
    assert {"kappa", "h_des", "kappa_v", "kappa_w"} <= set(data)
    p = BaseModelParams.load(strict=True)
    expected = [*data["kappa"], data["h_des"], data["kappa_v"], data["kappa_w"]]
    np.testing.assert_allclose(p.as_array(), expected)


def test_base_model_loading_validates(tmp_path):
    assert BaseModelParams.load(tmp_path / "missing.json") == BaseModelParams()
    f = tmp_path / "bm.json"
    f.write_text(json.dumps({"kappa_1": 3.0, "h_des": 0.45, "_note": "fit"}))
    assert BaseModelParams.load(f, strict=True) == BaseModelParams(kappa_1=3.0, h_des=0.45)
    # The record lab.eval.fit_base_model writes.
    fit = {"kappa": [4.0, 6.0, 7.5], "h_des": 0.48, "source": "fitted", "date": "2026-12-13"}
    f.write_text(json.dumps(fit))
    assert BaseModelParams.load(f, strict=True) == BaseModelParams(4.0, 6.0, 7.5, 0.48)
    f.write_text(json.dumps({**fit, "kappa_v": 12.0, "kappa_w": 25.0}))
    assert BaseModelParams.load(f, strict=True) == BaseModelParams(4.0, 6.0, 7.5, 0.48, 12.0, 25.0)
    f.write_text(json.dumps({"kappa_4": 1.0}))
    with pytest.raises(ValueError, match=r"kappa_4.*allowed.*'h_des', 'kappa'"):
        BaseModelParams.load(f, strict=True)
    f.write_text(json.dumps({"kappa": [1.0, 2.0]}))
    with pytest.raises(ValueError, match=r"'kappa' must be a list \[kappa_1, kappa_2, kappa_3\]"):
        BaseModelParams.load(f, strict=True)
    f.write_text("{not json")
    with pytest.warns(UserWarning, match="using the defaults"):
        assert BaseModelParams.load(f) == BaseModelParams()
    with pytest.raises(ValueError, match=r"kappa_2 must be in \(0, 1000\]"):
        BaseModelParams(kappa_2=-1.0)
    with pytest.raises(ValueError, match="h_des must be a finite number"):
        BaseModelParams(h_des=float("nan"))


def test_config_validation_lists_what_is_allowed():
    with pytest.raises(ValueError, match=r"horizon_s must be >= 1.0 s"):
        MpcConfig(horizon_s=0.5)
    with pytest.raises(ValueError, match=r"unknown solver 'osqp'.*'rti', 'ipopt'"):
        MpcConfig(solver="osqp")
    with pytest.raises(ValueError, match=r"no arm to plan for.*heavy"):
        ArmMpc(build_alma("none"))
    with pytest.raises(ValueError, match=r"torque_margin must be in \(0, 1\]"):
        MpcConfig(torque_margin=1.2)
    with pytest.raises(ValueError, match=r"qp_iter_max must be in \[1, 1000\]"):
        MpcConfig(qp_iter_max=0)


# -- dynamics, kinematics, consistency --------------------------------------------------
def test_plan_is_consistent_with_the_model_and_pinocchio(heavy):
    """Discrete dynamics of eq. 3 hold along the plan, the base relaxing to its rest pose:
    the measured height, roll and pitch low-pass filtered over the ticks
    (``MpcConfig.base_rest``); the CasADi end-effector of the plan equals Pinocchio's
    forward kinematics at the planned base pose and joints."""
    desc, mpc = heavy
    mpc.reset()
    mpc.mobile_base = True
    first = np.array([0.2, -0.1, 0.50, 0.0, 0.02, 0.3])
    mpc.step(first, np.array(desc.arm.rest_q), np.zeros(4), [1.8, 0.9, 0.8], t=0.0)
    base = np.array([0.2, -0.1, 0.56, 0.04, -0.03, 0.3])
    res = mpc.step(base, np.array(desc.arm.rest_q), np.zeros(4), [1.8, 0.9, 0.8], t=0.1)
    mpc.mobile_base = False
    a = 1.0 - np.exp(-0.1 / mpc.config.base_rest_tau_s)
    rest = first[2:5] + a * (base[2:5] - first[2:5])
    np.testing.assert_allclose(mpc.base_rest, np.tile(rest, (mpc.K + 1, 1)), atol=1e-12)
    dt, p = mpc.dt, PARAMS
    np.testing.assert_allclose(res.q[1:], res.q[:-1] + dt * res.qd[:-1] + 0.5 * dt**2 * res.qdd)
    np.testing.assert_allclose(res.qd[1:], res.qd[:-1] + dt * res.qdd)
    bp = res.base_pose
    for i, kappa in ((2, p.kappa_1), (3, p.kappa_2), (4, p.kappa_3)):
        decay = np.exp(-kappa * dt)
        np.testing.assert_allclose(
            bp[1:, i] - rest[i - 2], (bp[:-1, i] - rest[i - 2]) * decay, atol=1e-9
        )  # no gait phase given: no ripple
    assert np.abs(bp[:, 0:2] - base[0:2]).max() > 0.05  # the base was asked to move
    model = build_pinocchio(desc)
    data = model.createData()
    L = JointLayout.of(desc)
    ee = model.getFrameId(desc.arm.ee_site)
    for k in range(0, mpc.K + 1, 4):
        q = pin.neutral(model)
        q[0:3] = bp[k, 0:3]
        q[3:7] = pin.Quaternion(rpy_to_matrix(bp[k, 3:6])).coeffs()
        q[L.arm_q] = res.q[k]
        pin.framesForwardKinematics(model, data, q)
        np.testing.assert_allclose(res.ee_w[k], data.oMf[ee].translation, atol=1e-12)


def test_the_plan_moves_the_arm_against_the_gaits_sway(heavy):
    """A pinned base swaying sideways (1 cm) and in yaw (15 mrad) at a 1.45 Hz gait, for
    4 s, holding a target ahead: the plan's base poses are the measured one plus the sway
    still to come (``ArmMpc.base_sway``, more than 1.5 cm peak to peak over the horizon),
    and its joints move against it: the planned end-effector, at the swaying base, stays
    within a third of the distance it would drift with the joints held at the plan's
    start."""
    desc, mpc = heavy
    mpc.reset()
    f, dt = 1.45, 0.01
    target = LEVEL[0:3] + np.array([0.55, 0.05, 0.25])
    q = np.array(desc.arm.rest_q)
    qd = np.zeros_like(q)
    res = None
    for k in range(400):
        t = k * dt
        ph = 2 * math.pi * f * t
        b = LEVEL + np.array([0.0, 0.01 * math.sin(ph), 0, 0, 0, 0.015 * math.sin(ph + 0.5)])
        res = mpc.step(b, q, qd, target, t=t, gait_phase=ph % (2 * math.pi))
        q, qd, _ = res.joint_reference(t + dt)
    assert res is not None and res.ok
    sway = mpc.base_sway
    np.testing.assert_allclose(res.base_pose[:, [0, 1, 5]] - b[[0, 1, 5]], sway, atol=1e-12)
    np.testing.assert_allclose(res.base_pose[:, 2:5], np.tile(res.base_pose[0, 2:5], (21, 1)),
                               atol=1e-3)  # fmt: skip
    assert np.ptp(sway[:, 1]) > 0.015, sway
    held = np.array([np.asarray(mpc.ee_world(bk, res.q[0])).ravel() for bk in res.base_pose])
    drift = np.linalg.norm(held - held[0], axis=1).max()
    planned = np.linalg.norm(res.ee_w - res.ee_w[0], axis=1).max()
    assert drift > 0.01 and planned < drift / 3, (planned, drift)


def test_joint_reference_interpolates_exactly(heavy):
    desc, mpc = heavy
    mpc.reset()
    res = mpc.step(LEVEL, np.array(desc.arm.rest_q), np.zeros(4), [0.6, 0.4, 1.0], t=3.0)
    q, qd, _ = res.joint_reference(3.0 + res.t)
    np.testing.assert_allclose(q, res.q, atol=1e-12)
    np.testing.assert_allclose(qd, res.qd, atol=1e-12)
    qa, _, _ = res.joint_reference(3.0 + 0.05 - 1e-9)  # continuous across a node
    np.testing.assert_allclose(qa, res.q[1], atol=1e-7)
    q_late, _, _ = res.joint_reference(100.0)  # clamped to the horizon
    np.testing.assert_allclose(q_late, res.q[-1])
    # a scalar time (the controller's path, no arrays of times) reads the batch's numbers
    times = np.array([-1.0, 3.0, 3.0137, 3.05, 3.4999, 100.0, np.nan])
    batch = res.joint_reference(times)
    for i, t in enumerate(times):
        for one, many in zip(res.joint_reference(float(t)), batch, strict=True):
            assert one.shape == (mpc.n,) and np.array_equal(one, many[i]), t


def test_solver_shift_equals_the_numpy_shift(heavy):
    """The warm-start shift inside the solver (less than a node) equals ``_shifted``."""
    _, mpc = heavy
    import casadi as ca

    rng = np.random.default_rng(0)
    w = 0.2 * rng.normal(size=mpc._nw)  # small: the numpy version's limit clip stays idle
    w_s, s_s = ca.SX.sym("w", mpc._nw), ca.SX.sym("s")
    shift = ca.Function("shift", [w_s, s_s], [shift_expr(mpc.problem, w_s, s_s)])
    for s in (0.0, 0.01, 0.033, mpc.dt - 1e-6):
        np.testing.assert_allclose(
            np.asarray(shift(w, s)).ravel(), mpc.plan_layout.shifted(w, s), atol=1e-14
        )


# -- tracking ---------------------------------------------------------------------------
@pytest.mark.parametrize("arm", ARMED)
def test_converges_to_reachable_static_target(arm):
    """A reachable target (forward kinematics of a posture inside the limits) is reached
    within 1 cm (measured: < 0.1 mm) on the MPC's own model, base fixed."""
    desc = build_alma(arm)
    mpc = ArmMpc(desc, MpcConfig(mobile_base=False), PARAMS)
    q_goal = np.array([0.7, 0.6, 1.2, 0.3])
    target = LEVEL[0:3] + np.asarray(mpc.arm_fk(q_goal)[0]).ravel()
    res, _, _ = _settle(mpc, target, 2.0)
    assert res.ok and res.status == MpcStatus.OK
    err = np.linalg.norm(res.ee_w[0] - target)
    assert err < 0.01, f"{arm}: {err * 1e3:.2f} mm"
    assert err < 1e-3
    np.testing.assert_allclose(res.base_cmd, 0.0)
    assert np.abs(res.qd[0]).max() < 0.05  # at rest


@pytest.mark.slow
def test_rti_matches_converged_ipopt_on_a_static_target(heavy):
    desc, rti = heavy
    target = np.array([0.75, -0.25, 0.95])
    rti.reset()
    res_rti, q_rti, _ = _settle(rti, target, 1.5)
    ipopt = ArmMpc(desc, MpcConfig(mobile_base=False, solver="ipopt"), PARAMS)
    res_ip, q_ip, _ = _settle(ipopt, target, 1.5)
    assert np.linalg.norm(res_rti.ee_w[0] - res_ip.ee_w[0]) < 1e-3
    np.testing.assert_allclose(q_rti, q_ip, atol=0.02)


def test_moving_target_tracking_on_plan_and_in_mujoco(heavy):
    """Paper Exp. 2 reference (base welded): on the plan and in MuJoCo closed loop with the
    computed-torque controller, RMS error over t >= 1.5 s (measured ~5 / ~7 mm)."""
    desc, mpc = heavy
    plan = run_plan(mpc, exp2_reference, 3.0)
    closed = run_closed_loop(desc, mpc, exp2_reference, 3.0)
    assert plan.rms(1.5) < 0.012
    assert closed.rms(1.5) < 0.015
    assert set(plan.status) == set(closed.status) == {"ok"}


def test_mobile_base_commands_stay_in_the_policy_range(heavy):
    """A target 2.5 m ahead of a base turned to +y: the MPC drives the base forward (heading
    frame: v_x > 0, v_y ~ 0), inside the command bounds (themselves inside the policy's
    training range), and gets there. The command starts from rest and changes at most at
    its rate bound."""
    desc, _ = heavy
    cfg = MpcConfig(mobile_base=True)
    mpc = ArmMpc(desc, cfg, PARAMS)
    base = np.array([0.0, 0.0, 0.5, 0.0, 0.0, math.pi / 2])
    target = np.array([0.0, 2.5, 1.0])
    cmds: list[np.ndarray] = []
    res, _, b = _settle(mpc, target, 8.0, base=base, log=cmds)
    for k in range(5):
        cmds.append(mpc.step(b, res.q[0], res.qd[0], target, t=8.0 + 0.01 * k).base_cmd)
    c = np.array(cmds)
    np.testing.assert_allclose(c[0], 0.0, atol=1e-9)  # continuous from rest
    assert np.all(np.hypot(c[:, 0], c[:, 1]) <= cfg.v_max + 1e-9)
    assert np.all(np.abs(c[:, 2]) <= cfg.w_z_max + 1e-9)
    turn = (cfg.v_max**2 - cfg.v_max_turning**2) * (c[:, 2] / cfg.w_z_max) ** 2
    assert np.all(c[:, 0] ** 2 + c[:, 1] ** 2 + turn <= cfg.v_max**2 + 1e-6)  # turning: slower
    trained = CommandConfig()  # the policy's training range
    assert cfg.v_max <= trained.max_lin and cfg.w_z_max <= trained.max_yaw
    step = np.abs(np.diff(c, axis=0)).max(axis=0)  # per 10 ms tick
    assert np.all(step[0:2] <= cfg.cmd_acc_max * 0.01 + 1e-6)
    assert step[2] <= cfg.cmd_yaw_acc_max * 0.01 + 1e-6
    walking = c[100]  # after 1 s
    assert walking[0] > 0.2 and abs(walking[1]) < 0.05 * walking[0]
    assert np.linalg.norm(res.ee_w[0] - target) < 0.01
    assert b[1] > 1.0  # the base walked towards the target


# -- the base command ---------------------------------------------------------------------
def test_lagged_command_step_matches_integration():
    """The closed-form interval of the command-following model equals a fine Euler
    integration of c' = r, v' = kappa (c - v), p' = v."""
    from lab.control.mpc import lagged_command_step

    v, c = np.array([0.1, -0.2, 0.3]), np.array([0.2, 0.1, -0.1])
    r, kappa, dt = np.array([0.5, -1.0, 0.3]), np.array([4.0, 12.0, 30.0]), 0.05
    c_n, v_n, moved = lagged_command_step(v, c, r, kappa, dt)
    h, vv, cc, d = dt / 20000, v.copy(), c.copy(), np.zeros(3)
    for _ in range(20000):  # midpoint steps
        vm = vv + 0.5 * h * kappa * (cc - vv)
        d += h * vm
        vv = vv + h * kappa * (cc + 0.5 * h * r - vm)
        cc = cc + h * r
    np.testing.assert_allclose(c_n, cc, atol=1e-12)
    np.testing.assert_allclose(v_n, vv, atol=1e-7)
    np.testing.assert_allclose(moved, d, atol=1e-9)


def _walk_figures(cfg: MpcConfig, ref, seconds: float):
    from lab.bench.mpc import command_figures, run_walk

    log = run_walk(ArmMpc(build_alma("heavy"), cfg, BaseModelParams.load()), ref, seconds)
    return log, command_figures(log)


UNDAMPED = MpcConfig(
    weights=MpcWeights(cmd_rate_xy=0.0, cmd_rate_wz=0.0), cmd_acc_max=100.0, cmd_yaw_acc_max=100.0
)


@pytest.mark.slow
def test_walking_command_on_target_jumps_is_smooth():
    """Targets jumping 3 m from side to side every 3 s (a gizmo dragged to and fro), the
    base a lagged stand-in for the walking robot: the command changes by at most its rate
    bound per 0.1 s (0.8 m/s^2 per component: 0.113 m/s in norm; 1.5 rad/s^2; to the QP's
    accuracy, 5 %), reverses at
    most twice per jump and component, and the MPC without the rate cost and bound (the
    command as an input, as before) reverses more and jumps by > 0.4 m/s in 0.1 s. The
    arm still reaches the targets the base can walk to (ends of holds: < 0.05 m)."""
    from lab.bench.mpc import piecewise_reference

    jumps = np.array([[0.3, 1.5, 0.8], [0.3, -1.5, 0.8]] * 3)
    ref = piecewise_reference(jumps, 3.0)
    log, (rev, lin, yaw) = _walk_figures(MpcConfig(), ref, 18.0)
    _, (rev_old, lin_old, _) = _walk_figures(UNDAMPED, ref, 18.0)
    # the bound holds to the QP's accuracy (HPIPM stops after at most 12 iterations)
    assert lin <= 0.8 * 0.1 * math.sqrt(2.0) * 1.05 and yaw <= 1.5 * 0.1 * 1.05
    assert rev * 18.0 / 60.0 <= 2 * 3 * 6  # reversals in the run <= 2 per jump and component
    assert rev_old > rev and lin_old > 0.4
    assert np.min(log.at(3.0 * np.arange(1, 7) - 1e-6)) < 0.05


def test_every_plan_starts_at_the_measured_state_and_the_command_is_continuous():
    """x_0 is not a QP variable, so each plan starts exactly at the state it was given
    (joints, base pose, velocity) and at the command the previous plan had reached (within
    the command's bounds, which a linearised plan can pass by 1e-6), also in the ticks
    after a target jump where HPIPM stops at its iteration cap."""
    from lab.bench.mpc import BASE_POSE, piecewise_reference

    mpc = ArmMpc(build_alma("heavy"), MpcConfig(), BaseModelParams.load())
    ref = piecewise_reference(np.array([[0.3, 1.5, 0.8], [0.3, -1.5, 0.8]]), 1.0)
    b = BASE_POSE.copy()
    assert mpc.desc.arm is not None
    q, qd = np.array(mpc.desc.arm.rest_q), np.zeros(4)
    prev = None
    for k in range(150):
        t = 0.01 * k
        twist = np.array([0.1, -0.05, 0.2]) * min(1.0, t)
        res = mpc.step(b, q, qd, ref(np.array([t]))[0], t, base_twist=twist)
        assert res.ok, res.message
        np.testing.assert_array_equal(res.q[0], q)
        np.testing.assert_array_equal(res.qd[0], qd)
        np.testing.assert_array_equal(res.base_pose[0], b)
        np.testing.assert_array_equal(res.base_vel[0], twist)
        if prev is not None:
            cfg = mpc.config
            reached = clamp_command(prev.base_cmd_at(t), cfg.v_max, cfg.w_z_max, cfg.v_max_turning)
            np.testing.assert_allclose(res.base_cmd_plan[0], reached, atol=1e-12)
        prev = res
        q, qd, _ = res.joint_reference(t + 0.01)
        b[0:2] += 0.01 * twist[0:2]


@pytest.mark.slow
def test_walking_command_on_the_exp1_reference():
    """Paper Experiment 1 targets (3 x 3 m square, 0.6-1.1 m high, 5 s holds) walked to by the
    lagged stand-in, 24 holds from three target seeds: the EE error at the end of a hold
    stays near that of the undamped command (median < 0.03 m and within 15 mm of it;
    measured 23.1 mm against 22.0 mm; 13.5 against 13.1 mm with the walking plan's
    acceleration weight at the pinned base's 2e-3, which reaches targets sooner) while the
    command reverses at most 2.5 times per hold (measured 1.5-1.9 at the former 0.5 range)
    and never changes by more than its rate bound per 0.1 s; the undamped command changes by
    more than three times that bound (0.34 m/s) in 0.1 s at least once in each seed's walk
    (measured 0.398-0.413 m/s). The errors are bimodal: about 13 mm once the arm has reached
    the target, 30-50 mm (one 0.21 m) while a slowly walking base still leaves it out of
    reach at the end of the hold; over 8 holds alone the median lands on either mode (at the
    former 0.5 range, seed 1: 35 mm, seeds 2 and 3: 13-14 mm)."""
    from lab.bench.mpc import piecewise_reference, walk_targets

    n = 8
    ends = 5.0 * (np.arange(n) + 1) - 1e-6
    cfg = MpcConfig()
    bound_lin = cfg.cmd_acc_max * 0.1 * math.sqrt(2.0)  # per 0.1 s, norm of both components
    err, err_old = [], []
    for seed in (1, 2, 3):
        ref = piecewise_reference(walk_targets(n, np.random.default_rng(seed)), 5.0)
        log, (rev, lin, yaw) = _walk_figures(cfg, ref, 5.0 * n)
        log_old, (_, lin_old, _) = _walk_figures(UNDAMPED, ref, 5.0 * n)
        err.extend(log.at(ends))
        err_old.extend(log_old.at(ends))
        assert rev * (5.0 / 60.0) <= 2.5
        assert lin <= bound_lin * 1.05 and yaw <= cfg.cmd_yaw_acc_max * 0.1 * 1.05
        assert lin_old > 3.0 * bound_lin
    assert np.median(err) < 0.03
    assert np.median(err) < np.median(err_old) + 0.015


# -- torques ----------------------------------------------------------------------------
@pytest.mark.parametrize("arm", ARMED)
def test_casadi_rnea_matches_pinocchio(arm):
    """The MPC's CasADi RNEA (base fixed, gravity from roll and pitch) equals
    ``pinocchio.rnea`` of the full floating-base model at zero base velocity and
    acceleration, armature included, for a tilted and turned base, any leg posture and a
    load of 0-5 kg in the hand (``HandLoad.apply`` on the Pinocchio model)."""
    desc = build_alma(arm)
    model = build_pinocchio(desc)
    data = model.createData()
    L = JointLayout.of(desc)
    rnea = arm_inverse_dynamics_function(desc, model)
    hand = HandLoad.of(model)
    rng = np.random.default_rng(11)
    for i in range(20):
        load = 0.0 if i % 4 == 0 else rng.uniform(0.0, 5.0)
        hand.apply(model, load)
        rpy = rng.uniform(-0.6, 0.6, 3) * [1.0, 1.0, 5.0]
        q_arm, qd, qdd = rng.uniform(-2.0, 2.0, (3, 4)) * [[1.0], [4.0], [20.0]]
        q = pin.neutral(model)
        q[0:3] = rng.normal(size=3)
        q[3:7] = pin.Quaternion(rpy_to_matrix(rpy)).coeffs()
        q[L.leg_q] = rng.uniform(-1.0, 1.0, L.n_leg)
        q[L.arm_q] = q_arm
        v, a = np.zeros(model.nv), np.zeros(model.nv)
        v[L.arm_v], a[L.arm_v] = qd, qdd
        expected = pin.rnea(model, data, q, v, a)[L.arm_v]
        got = np.asarray(rnea(rpy[0:2], q_arm, qd, qdd, load)).ravel()
        np.testing.assert_allclose(got, expected, atol=1e-9)
    hand.apply(model, 0.0)
    np.testing.assert_allclose(model.inertias[hand.joint].mass, hand.bare.mass, atol=0.0)


def test_known_load_enters_the_torque_bound(heavy):
    """Heavy arm, stretched forward, 2.5 kg known in the hand: the plan's torques are the
    loaded arm's (``tau_fn`` equals the CasADi RNEA with the load, which differs from the
    bare arm's by more than 10 Nm at the shoulder), and its first interval keeps them
    within the bound; a plan that does not know the load asks the loaded arm for more
    than the bound. Bad loads get a ``ValueError`` and change nothing."""
    _, mpc = heavy
    q, qd = np.array(mpc.desc.arm.rest_q), np.zeros(4)
    target = LEVEL[0:3] + np.array([0.75, 0.0, 0.3])
    first: dict[float, np.ndarray] = {}
    for load in (0.0, 2.5):
        mpc.reset()
        mpc.set_payload(load)
        qk, qdk = q.copy(), qd.copy()
        for k in range(150):
            res = mpc.step(LEVEL, qk, qdk, target, t=0.01 * k)
            qk, qdk, _ = res.joint_reference(0.01 * (k + 1))
        zero = np.zeros(2)
        loaded = np.asarray(mpc.arm_rnea(zero, res.q[0], res.qd[0], res.qdd[0], 2.5)).ravel()
        bare = np.asarray(mpc.arm_rnea(zero, res.q[0], res.qd[0], res.qdd[0], 0.0)).ravel()
        np.testing.assert_allclose(res.tau[0], loaded if load else bare, atol=1e-9)
        if load:  # the plan keeps the load it was made with (a child process's plan too)
            mpc.set_payload(0.0)
            again = dataclasses.replace(res)
            np.testing.assert_allclose(again.tau[0], loaded, atol=1e-9)
            mpc.set_payload(load)
        first[load] = loaded
        assert np.abs(loaded - bare).max() > 10.0  # the load's weight at the shoulder
    assert np.abs(first[2.5][mpc.tau_joints]).max() <= mpc.tau_max.max() + 1e-2
    assert np.abs(first[0.0][mpc.tau_joints]).max() > mpc.tau_max.max() + 1.0
    for bad in (-1.0, math.nan, 25.0, "heavy"):
        with pytest.raises(ValueError, match="0-20 kg"):
            mpc.set_payload(bad)  # type: ignore[arg-type]
    assert mpc.payload_kg == 2.5
    mpc.set_payload(0.0)


def _jump_run(mpc: ArmMpc, seconds: float = 3.0, hold: float = 0.5):
    """Plan-only loop over random reachable targets held ``hold`` s each (a jump each),
    each reached by a posture the drives can hold within the bound (holding torque at
    most 0.8 of it), so the bound can be met at rest."""
    assert mpc.desc.arm is not None
    rng = np.random.default_rng(5)
    q, qd = np.array(mpc.desc.arm.rest_q), np.zeros(4)
    target, out = LEVEL[0:3], []
    zero = np.zeros(4)
    for k in range(round(seconds / 0.01)):
        t = 0.01 * k
        if k % round(hold / 0.01) == 0:
            while True:
                q_goal = rng.uniform(mpc.q_lower_mpc, mpc.q_upper_mpc) * [1.0, 0.5, 0.8, 1.0]
                hold_tau = np.asarray(mpc.arm_rnea(np.zeros(2), q_goal, zero, zero, 0.0)).ravel()
                if np.all(np.abs(hold_tau) <= 0.8 * mpc.tau_max):
                    break
            target = LEVEL[0:3] + np.asarray(mpc.arm_fk(q_goal)[0]).ravel()
        res = mpc.step(LEVEL, q, qd, target, t=t)
        out.append(res)
        q, qd, _ = res.joint_reference(t + 0.01)
    return out


def test_torque_bound_holds_on_target_jumps(heavy):
    """Heavy arm, a sudden target jump every 0.5 s: the torque every plan asks over its
    first interval (what the controller executes) stays within the bound (0.7 x 40 Nm).
    Later nodes are linearised once a tick, so right after a jump they exceed it by some
    Nm (measured: median of the plans' maxima 28.8 Nm, 95th percentile 42.2 Nm, with the
    standing base's weights; 28.3 and 39.5 Nm with the walking base's); without the bound
    the same jumps ask for more than twice the drives' 40 Nm in the first interval."""
    desc, mpc = heavy
    mpc.reset()
    bound = mpc.tau_max
    np.testing.assert_allclose(bound, 0.7 * C.ARM_EFFORT_NM)
    assert list(mpc.tau_joints) == [0, 1, 2]  # FA_ROT never gets near it (< 2 Nm)
    plans = _jump_run(mpc)
    assert all(r.ok for r in plans)
    first = np.array([r.tau[0] for r in plans])
    # from a state moving too fast to brake within the bound the slack lets the plan
    # exceed it, and says so (measured: 4 of 300 plans here, by at most 0.07 Nm),
    # well inside the drives' 40 Nm
    soft = np.array(["torque bound exceeded" in r.message for r in plans])
    assert np.all(np.abs(first[~soft]) <= bound + 1e-3)
    assert soft.mean() < 0.02 and np.all(np.abs(first[soft]) <= bound + 3.0)
    assert np.all(np.abs(first) < C.ARM_EFFORT_NM)
    assert np.abs(first).max() > 0.99 * bound.max()  # the bound is active on the jumps
    whole = np.array([np.abs(r.tau).max() for r in plans])
    assert np.median(whole) <= bound.max() + 1.0
    assert np.percentile(whole, 95) <= bound.max() + 16.0
    free = ArmMpc(desc, MpcConfig(mobile_base=False, torque_limit=False), PARAMS)
    assert free.nu == 3 + 4  # no slack input without the bound
    unbounded = [r.tau for r in _jump_run(free)]
    assert max(np.abs(t[0]).max() for t in unbounded) > 2.0 * C.ARM_EFFORT_NM
    assert np.percentile([np.abs(t).max() for t in unbounded], 95) > 2.0 * C.ARM_EFFORT_NM


def test_torque_bound_is_soft_from_states_that_cannot_keep_it(heavy):
    """Stretched out and swinging at full speed towards a joint limit: braking in time
    needs more than the bound; the slack keeps the QP feasible, the plan brakes and the
    message says by how much the bound is exceeded."""
    _, mpc = heavy
    mpc.reset()
    q, qd = np.array([0.0, 1.6, 0.3, 0.0]), np.array([-4.0, 4.0, 4.0, 0.0])
    res = mpc.step(LEVEL, q, qd, [0.6, 0.0, 1.0], t=0.0)
    assert res.ok and _finite(res)
    assert "torque bound exceeded" in res.message
    assert np.abs(res.tau[0]).max() > mpc.tau_max.max()
    assert np.all(res.q <= mpc.q_upper_mpc + 1e-6)  # the joint limit holds (hard)


def test_torque_bound_in_mujoco_closed_loop(heavy):
    """Closed loop on random jumps: the computed-torque controller never asks the drives
    for more than their 40 Nm (without the bound the bench saw 99-490 Nm before
    clipping)."""
    desc, mpc = heavy
    rng = np.random.default_rng(2)
    targets = random_targets(desc, mpc, 3, rng)
    log = run_closed_loop(desc, mpc, piecewise_reference(targets, 1.0), 3.0, preview=False)
    assert set(log.status) <= {"ok", "target_adjusted"}
    assert max(log.tau_req) <= C.ARM_EFFORT_NM
    assert max(log.tau_plan) <= mpc.tau_max.max() + 1e-3
    ends = np.arange(1, 4) * 1.0 - 1e-6
    assert np.median(log.at(ends)) < 0.01  # still reaches the targets


def test_buffered_solver_equals_a_plain_call(heavy):
    """The RTI runs through a FunctionBuffer; on a sequence of different QPs (resting
    guess, target jumps) each result equals a plain ``Function.call`` of the same
    function (a buffer on the conic alone carried state between solves)."""
    desc, mpc = heavy
    mpc.reset()
    solver = mpc.solver
    fn = solver.functions[False]
    q = np.array(desc.arm.rest_q)
    for k, target in enumerate(([0.7, 0.3, 1.0], [0.2, -0.6, 0.7], [0.8, 0.0, 1.3])):
        res = mpc.step(LEVEL, q, np.zeros(4), target, t=0.1 * k)
        assert res.status == MpcStatus.OK
        w_prev, shift, p = solver.w_prev.copy(), float(solver.shift[0]), solver.p.copy()
        expected = np.asarray(fn(w_prev, shift, p)[0]).ravel()
        np.testing.assert_allclose(solver.call(w_prev, shift, p, False), expected, atol=1e-12)
        q, _, _ = res.joint_reference(0.1 * k + 0.03)


def test_cpu_clock_is_read_only_when_asked(heavy):
    """The thread's CPU clock is read only with ``measure_cpu_time`` (benchmarks): the
    plan is the same to the bit either way, ``cpu_time_s`` is NaN without it and within
    [0, wall time + 1 ms] with it."""
    desc, mpc = heavy
    q = np.array(desc.arm.rest_q)
    plans = []
    for measure in (False, True):
        mpc.reset()
        mpc.measure_cpu_time = measure
        try:
            res = mpc.step(LEVEL, q, np.zeros(4), [0.7, 0.3, 1.0], t=0.0)
        finally:
            mpc.measure_cpu_time = False
        assert res.status == MpcStatus.OK and _finite(res)
        if measure:
            assert 0.0 <= res.cpu_time_s <= res.solve_time_s + 1e-3
        else:
            assert math.isnan(res.cpu_time_s)
        plans.append(res.q)
    np.testing.assert_array_equal(plans[0], plans[1])


def test_compiled_torque_rows_equal_casadi_s_own():
    """With and without compiling the torque rows to C the plans are the same."""
    desc = build_alma("heavy")
    plans = []
    for compile_torque in (True, False):
        mpc = ArmMpc(desc, MpcConfig(mobile_base=False, compile_torque=compile_torque), PARAMS)
        if compile_torque and not mpc.torque_compiled:
            pytest.skip("no C compiler")
        plans.append(_jump_run(mpc, seconds=0.6, hold=0.3))
    for a, b in zip(*plans, strict=True):
        np.testing.assert_allclose(a.q, b.q, atol=1e-9)
        np.testing.assert_allclose(a.qdd, b.qdd, atol=1e-7)


def test_compiled_qp_construction_gives_the_same_plans_to_the_bit():
    """The QP's construction compiled to C (installed when its background build ends)
    and CasADi's virtual machine give the same plans, bit for bit, on a walking base with
    target jumps: so the moment of the swap changes nothing but the time."""
    desc = build_alma("heavy")
    vm = ArmMpc(desc, MpcConfig(compile_qp=False), PARAMS)
    cc = ArmMpc(desc, MpcConfig(compile_qp=True), PARAMS)
    cc.solver.swap_compiled(wait_s=None)
    if not all(cc.solver.qp_compiled.values()):
        pytest.skip("no C compiler")
    assert not any(vm.solver.qp_compiled.values())
    runs = [_jump_run(m, seconds=1.0, hold=0.25) for m in (vm, cc)]
    for a, b in zip(*runs, strict=True):
        for name in ("q", "qd", "qdd", "base_pose", "base_cmd_plan", "base_cmd_rate"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


# -- limits and bad input ---------------------------------------------------------------
def test_joint_limits_hold(heavy):
    """A target behind and below the shoulder drives joints to their limits: every planned
    position stays inside the limits; a measured state beyond them is clamped."""
    desc, mpc = heavy
    mpc.reset()
    lo = np.array([C.ARM_JOINT_LIMITS[j][0] for j in desc.arm.joints])
    hi = np.array([C.ARM_JOINT_LIMITS[j][1] for j in desc.arm.joints])
    q, qd = np.array(desc.arm.rest_q), np.zeros(4)
    for k in range(150):
        res = mpc.step(LEVEL, q, qd, [-0.6, 0.0, 0.45], t=0.01 * k)
        assert np.all(res.q >= lo) and np.all(res.q <= hi)
        assert np.all(np.abs(res.qd) <= C.ARM_VELOCITY_RAD_S + 1e-9)
        assert np.all(np.abs(res.qdd) <= C.ARM_ACCELERATION_RAD_S2 + 1e-9)
        q, qd, _ = res.joint_reference(0.01 * (k + 1))
    assert np.isclose(res.q[0], hi - mpc.config.limit_margin, atol=0.02).any()
    # Measured beyond the limit and moving further out: clamped, still feasible.
    q_out = np.array([0.0, hi[1] + 0.1, hi[2] - 0.01, 0.0])
    res = mpc.step(LEVEL, q_out, np.array([0.0, 4.0, 4.0, 0.0]), [0.6, 0.2, 1.0], t=2.0)
    assert res.status == MpcStatus.STATE_CLAMPED and res.ok
    assert np.all(res.q <= hi - mpc.config.limit_margin + 1e-9)


BAD_TARGETS = {
    "nan": [np.nan, 0.0, 1.0],
    "inf": [np.inf, -np.inf, 1.0],
    "far": [100.0, -50.0, 30.0],
    "inside_trunk": [0.0, 0.0, 0.5],
    "below_ground": [0.3, 0.1, -2.0],
    "wrong_shape": [1.0, 2.0],
    "not_numbers": "up",
    "none": None,
}


@pytest.mark.parametrize("case", sorted(BAD_TARGETS))
def test_bad_targets_stay_finite_and_feasible(heavy, case):
    desc, mpc = heavy
    mpc.reset()
    mpc.mobile_base = case == "far"  # a mobile base must not run off either
    try:
        q, qd = np.array(desc.arm.rest_q), np.zeros(4)
        for k in range(30):
            res = mpc.step(LEVEL, q, qd, BAD_TARGETS[case], t=0.01 * k)
            assert _finite(res), case
            assert res.ok, (case, res.status, res.message)
            assert res.status == MpcStatus.TARGET_ADJUSTED, case
            assert np.hypot(*res.base_cmd[:2]) <= 0.5 + 1e-9
            q, qd, _ = res.joint_reference(0.01 * (k + 1))
        ws = mpc.workspace
        p_b = res.target_w[0] - LEVEL[0:3]
        assert not np.all((p_b > ws.box_lo) & (p_b < ws.box_hi))  # never inside the trunk
        assert np.all(res.target_w[:, 2] >= 0.05 - 1e-9)  # above the (flat) ground
        if case == "far":
            assert res.target_error_m > 100.0  # reported distance asked -> used
    finally:
        mpc.mobile_base = False


def test_sudden_jumps_and_bad_states(heavy):
    desc, mpc = heavy
    mpc.reset()
    rng = np.random.default_rng(3)
    q, qd = np.array(desc.arm.rest_q), np.zeros(4)
    for k in range(60):  # a new random target 0.3-1 m away every tick
        target = np.array([0.5, 0.0, 0.9]) + rng.uniform(-0.5, 0.5, 3)
        res = mpc.step(LEVEL, q, qd, target, t=0.01 * k)
        assert _finite(res) and res.ok
        q, qd, _ = res.joint_reference(0.01 * (k + 1))
    prev = res
    for bad in (
        (LEVEL, np.full(4, np.nan), qd),
        (np.array([0, 0, np.inf, 0, 0, 0]), q, qd),
        (LEVEL, q, [1.0, 2.0]),
    ):
        res = mpc.step(bad[0], bad[1], bad[2], [0.6, 0.0, 1.0], t=0.61)
        assert res.status == MpcStatus.INVALID_STATE and not res.ok
        assert _finite(res)
        np.testing.assert_allclose(res.base_cmd, 0.0)
    np.testing.assert_allclose(res.q[0], prev.joint_reference(0.61)[0], atol=1e-9)
    res = mpc.step(LEVEL, q, qd, [0.6, 0.0, 1.0], t=float("nan"))  # bad clock: next node
    assert _finite(res) and res.t0 == pytest.approx(0.61 + mpc.dt)


def test_failed_solve_falls_back_to_the_shifted_plan(heavy):
    desc, mpc = heavy
    mpc.reset()
    q = np.array(desc.arm.rest_q)
    good = mpc.step(LEVEL, q, np.zeros(4), [0.7, 0.3, 1.0], t=1.0)
    solver = mpc.solver

    class Broken:
        def call(self, *_args, **_kwargs):
            raise RuntimeError("hpipm: QP solver failed")

    mpc.solver = Broken()
    try:
        res = mpc.step(LEVEL, q, np.zeros(4), [0.7, 0.3, 1.0], t=1.05)
    finally:
        mpc.solver = solver
    assert res.status == MpcStatus.FALLBACK and "hpipm" in res.message and _finite(res)
    # One node later: the old plan's states from node 1 on.
    np.testing.assert_allclose(res.q[:-1], good.q[1:], atol=1e-12)
    np.testing.assert_allclose(res.qd[:-1], good.qd[1:], atol=1e-12)
    np.testing.assert_allclose(res.base_cmd, 0.0)
    again = mpc.step(LEVEL, q, np.zeros(4), [0.7, 0.3, 1.0], t=1.06)
    assert again.status == MpcStatus.OK


def test_base_pose_from_rotation_round_trip():
    rpy = np.array([0.1, -0.4, 2.9])
    np.testing.assert_allclose(base_pose_from([1, 2, 3], rpy_to_matrix(rpy))[3:], rpy)


# -- computed torque --------------------------------------------------------------------
def test_computed_torque_realises_the_planned_acceleration():
    """With zero PD gains the MuJoCo arm acceleration equals the reference (welded, tilted
    base, moving arm): the RNEA feed-forward matches MuJoCo's dynamics."""
    desc = build_alma("heavy")
    model = build_welded_mujoco(desc, (0.0, 0.0, 0.5), (0.1, 0.2, 0.3))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    ctrl = ArmComputedTorque(desc, model, ComputedTorqueGains(0.0, 0.0))
    rng = np.random.default_rng(4)
    for _ in range(5):
        data.qpos[ctrl.arm_qpos] = rng.uniform(-1.2, 1.2, 4)
        data.qvel[ctrl.arm_dof] = rng.uniform(-2, 2, 4)
        mujoco.mj_forward(model, data)
        qdd = rng.uniform(-5, 5, 4)
        data.ctrl[ctrl.arm_ctrl] = ctrl.torque(data, np.zeros(4), np.zeros(4), qdd)
        assert np.all(np.abs(data.ctrl[ctrl.arm_ctrl]) < C.ARM_EFFORT_NM)
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(data.qacc[ctrl.arm_dof], qdd, atol=1e-9)


def test_computed_torque_on_the_floating_model_is_clipped_and_finite():
    desc = build_alma("heavy")
    model = mujoco.MjModel.from_xml_string(
        __import__("lab.robot.mujoco_model", fromlist=["to_mjcf"]).to_mjcf(desc)
    )
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    mujoco.mj_forward(model, data)
    ctrl = ArmComputedTorque(desc, model, ComputedTorqueGains())
    q = data.qpos[ctrl.arm_qpos].copy()
    hold = ctrl.torque(data, q, np.zeros(4), np.zeros(4))
    # At rest the torque is gravity compensation: MuJoCo's bias on the arm joints.
    np.testing.assert_allclose(hold, data.qfrc_bias[ctrl.arm_dof], atol=1e-6)
    big = ctrl.torque(data, q + 3.0, np.zeros(4), np.full(4, 1e3))
    assert np.all(np.abs(big) <= C.ARM_EFFORT_NM)
    nan = ctrl.torque(data, np.full(4, np.nan), np.zeros(4), np.zeros(4))
    np.testing.assert_allclose(nan, hold, atol=1e-9)


# -- IK ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ik():
    return ArmIk(build_alma("heavy"))


def test_ik_reaches_reachable_targets_moving_only_the_arm(ik):
    base = np.array([0.3, -0.2, 0.48, 0.05, -0.04, 0.6])
    R = rpy_to_matrix(base[3:6])
    rng = np.random.default_rng(6)
    legs_before = ik.model.key("stand").qpos[: len(ik.desc.leg_joint_names)].copy()
    for _ in range(5):
        q_true = rng.uniform([-2, -0.8, 0.3, -1], [2, 0.9, 2.0, 1])
        target = base[0:3] + R @ ik.ee_base(q_true)
        res = ik.solve(target, base)
        assert res.status == "ok" and res.distance_m < 1e-3
        np.testing.assert_allclose(res.reachable_w, target, atol=1e-3)
        assert res.iterations <= 30
    legs_after = ik.configuration.q[: len(ik.desc.leg_joint_names)]
    np.testing.assert_allclose(legs_after, legs_before, atol=1e-12)


def test_ik_reports_unreachable_and_invalid_targets(ik):
    ws = ik.workspace
    far = LEVEL[0:3] + ws.shoulder_b + np.array([3.0, 0.0, 0.0])
    res = ik.solve(far, LEVEL)
    assert res.status == "clamped"
    assert res.distance_m == pytest.approx(3.0 - ws.r_max, abs=0.005)  # r_max: full reach
    inside = LEVEL[0:3] + np.array([0.0, 0.0, 0.0])  # the base origin, inside the trunk
    res = ik.solve(inside, LEVEL)
    assert res.status == "clamped" and res.reachable_w[2] - LEVEL[2] >= ws.box_hi[2] - 0.01
    res = ik.solve([np.nan, 0.0, 1.0], LEVEL)
    assert res.status == "invalid_target" and np.all(np.isfinite(res.q))
    np.testing.assert_allclose(res.q, ik.nominal_posture())
    with pytest.raises(ValueError, match="base_pose must be 6 finite"):
        ik.solve([0.5, 0.0, 1.0], [0.0, 0.0])


def test_ik_warm_start_puts_the_first_plan_on_target(heavy, ik):
    desc, mpc = heavy
    target = np.array([0.7, 0.35, 1.0])
    sol = ik.solve(target, LEVEL)
    mpc.reset()
    q = np.array(desc.arm.rest_q)
    mpc.warm_start(LEVEL, q, sol.q)
    res = mpc.step(LEVEL, q, np.zeros(4), target, t=0.0)
    cold = ArmMpc(desc, MpcConfig(mobile_base=False), PARAMS).step(
        LEVEL, q, np.zeros(4), target, t=0.0
    )
    err_warm = np.linalg.norm(res.ee_w[-1] - target)
    err_cold = np.linalg.norm(cold.ee_w[-1] - target)
    assert err_warm < 0.01 and err_warm < err_cold


def test_importing_lab_control_stays_light():
    code = (
        "import sys, lab, lab.control, lab.dynamics;"
        "heavy = {'casadi', 'pinocchio', 'mink', 'mujoco'};"
        "print(sorted(heavy & set(sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_bench_reference_is_the_paper_experiment_2():
    t = np.array([0.0, 0.6 * math.pi / 2])
    np.testing.assert_allclose(exp2_reference(t), [[0.5, 0.0, 1.1], [0.5, 0.5, 1.1]])
    assert BASE_POSE[2] == 0.5


def test_one_point_target_path_equals_the_array_path(heavy):
    """A held point (the usual tick) takes the scalar path; the array path, given the same
    point on every node, must produce the same target, distance and flag: targets inside
    the trunk, beyond reach, under the floor, at the shoulder pivot, on a tilted base."""
    _, mpc = heavy
    ws = mpc.workspace
    rng = np.random.default_rng(11)
    cases = [ws.shoulder_b + LEVEL[0:3], np.array([0.0, 0.0, 0.5]), np.array([9.0, -4.0, 0.3])]
    cases += list(rng.uniform([-2.0, -2.0, -0.5], [2.0, 2.0, 2.0], (200, 3)))
    n_adjusted, K = 0, mpc.K
    for extra in (0.0, mpc.config.v_max * mpc.config.horizon_s):  # pinned, mobile
        for k, target in enumerate(cases):
            b = LEVEL.copy()
            if k % 2:
                b = b + np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-0.4, 0.4, 3)])
            floor_z = b[2] - mpc.base_params.h_des + mpc.config.ground_clearance
            fast = prepare_point(ws, b, target, K, floor_z, extra)
            assert fast is not None
            tile = np.tile(target, (K + 1, 1))
            slow = prepare_target(ws, b, tile, K, floor_z, extra, fill=lambda t=tile: t)
            np.testing.assert_allclose(fast[0], slow[0], rtol=0, atol=1e-12)
            assert abs(fast[1] - slow[1]) < 1e-12 and fast[2] == slow[2]
            n_adjusted += fast[2]
    assert 50 < n_adjusted < 2 * len(cases) - 50  # both branches were exercised
    nan_point = np.array([np.nan, 0.0, 1.0])
    assert prepare_point(ws, LEVEL, nan_point, K, 0.0, 0.0) is None  # array path


def _held_base_error(mpc: ArmMpc, base: np.ndarray, target: np.ndarray, seconds=2.0) -> float:
    """The arm follows each plan for one tick while the base stays where it is (sagged and
    tilted, as a standing robot keeps it under the arm's load): the end-effector's
    distance from the target at the end (m)."""
    assert mpc.desc.arm is not None
    q, qd, dt = np.array(mpc.desc.arm.rest_q), np.zeros(4), 0.01
    for k in range(round(seconds / dt)):
        res = mpc.step(base, q, qd, target, t=k * dt)
        q, qd, _ = res.joint_reference(k * dt + dt)
    return float(np.linalg.norm(np.asarray(mpc.ee_world(base, q)).ravel() - target))


def test_a_base_that_does_not_level_is_planned_as_it_is():
    """Paper eq. 3 as written (``base_rest="nominal"``) plans the base rising to h_des and
    levelling: on a base that stays sagged and pitched the arm rests short of the target,
    waiting for a motion that never comes. Resting at the measured pose, it reaches it."""
    desc = build_alma("heavy")
    base = np.array([0.0, 0.0, 0.47, 0.01, 0.06, 0.0])  # 3 cm low, pitched 3.4 deg
    target = base[0:3] + rpy_to_matrix(base[3:6]) @ np.array([0.55, 0.1, 0.35])
    errs = {}
    for rest in ("nominal", "measured"):
        mpc = ArmMpc(desc, MpcConfig(mobile_base=False, base_rest=rest), PARAMS)
        errs[rest] = _held_base_error(mpc, base, target)
    assert errs["nominal"] > 0.02, errs
    assert errs["measured"] < 0.002, errs


def test_station_keeping_draws_the_base_back_to_its_anchor(heavy):
    """With the target within reach and the command settled, the anchor is set where the
    base stands; a base pushed 10 cm off it is commanded back (and not without station
    keeping); a target beyond the arm's reach from the anchor drops it."""
    desc, _ = heavy
    q = np.array(desc.arm.rest_q)
    cmds = {}
    for keep in (True, False):
        mpc = ArmMpc(desc, MpcConfig(station_keeping=keep), PARAMS)
        target = np.asarray(mpc.ee_world(LEVEL, q)).ravel() + np.array([0.05, 0.0, 0.0])
        mpc.step(LEVEL, q, np.zeros(4), target, t=0.0)
        if keep:
            assert mpc.anchor is not None
            np.testing.assert_allclose(mpc.anchor, [0.0, 0.0, 0.0])
        off = LEVEL + np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.17])  # 10 cm ahead, turned 10 deg
        for k in range(1, 20):
            res = mpc.step(off, q, np.zeros(4), target, t=0.01 * k)
        cmds[keep] = res.base_cmd
        if keep:
            mpc.step(off, q, np.zeros(4), target + np.array([2.0, 0.0, 0.0]), t=0.3)
            assert mpc.anchor is None
    assert cmds[True][0] < -0.01 and cmds[True][2] < -0.01, cmds
    assert abs(cmds[False][0]) < 0.005 and abs(cmds[False][2]) < 0.005, cmds


def test_reseed_frees_an_arm_folded_the_wrong_way(heavy):
    """The arm folded the wrong way under a target above the shoulder (the pose measured
    in an Experiment 1 soak: shoulder turned by ~pi, elbow at its limit): without the
    re-seed every plan stops > 10 cm short for 2 s; with it the plan reaches the target
    within 1 cm, after one re-seed."""
    desc, _ = heavy
    q0 = np.array([2.9, 1.82, 3.08, -1.28])
    target = LEVEL[0:3] + np.array([0.26, -0.04, 0.43])
    short = {}
    for reseed in (False, True):
        mpc = ArmMpc(desc, MpcConfig(mobile_base=False, reseed=reseed), PARAMS)
        q, qd = q0.copy(), np.zeros(4)
        for k in range(200):
            res = mpc.step(LEVEL, q, qd, target, t=0.01 * k)
            q, qd, _ = res.joint_reference(0.01 * k + 0.01)
        ee_end = np.asarray(mpc.ee_world(res.base_pose[-1], res.q[-1])).ravel()
        short[reseed] = (float(np.linalg.norm(ee_end - target)), mpc.reseed.count)
    assert short[False][0] > 0.1 and short[False][1] == 0, short
    assert short[True][0] < 0.01 and short[True][1] >= 1, short


def test_reseed_rule_waits_and_cools_down():
    from lab.control.mpc.reseed import Reseed

    r = Reseed(short_m=0.04, after_s=0.3, cooldown_s=1.0, reach_m=0.01)
    assert not r.due(0.0, 0.1) and not r.due(0.2, 0.1)  # short, but not for long enough
    assert r.due(0.3, 0.1)
    r.fired(0.3)
    assert not r.due(0.7, 0.1) and not r.due(1.2, 0.1)  # cooling down (and a new wait)
    assert not r.due(1.25, 0.01)  # on target: the wait restarts
    assert not r.due(1.3, 0.1) and r.due(1.6, 0.1)
    with pytest.raises(ValueError, match="reseed_short_m"):
        MpcConfig(reseed_short_m=0.0)


def test_reseed_unwinds_an_arm_wound_to_its_limits(heavy):
    """The arm wound to three joint limits (SH_ROT +4.66, SH_FLE -1.82, EL_FLE -3.09 rad,
    the pose measured in an Experiment 1 soak) under a target above the shoulder: without
    the re-seed the plan stays 26 cm short. The re-seed posture is 5.5 rad away in SH_ROT,
    a path of ~2.9 s that first leads away from the target, so the plan follows the path
    (``reseed.Transit``, ``MpcConfig.reseed_transit``); without that, it falls back after
    every re-seed and stays short. With it the end-effector is within 1 cm after one
    re-seed, 5 s from the start."""
    desc, _ = heavy
    q0 = np.array([4.6, -1.77, -3.04, 0.0])
    target = LEVEL[0:3] + np.array([0.26, -0.07, 0.52])
    out = {}
    for reseed in (False, True):
        cfg = MpcConfig(mobile_base=False, reseed=reseed, reseed_transit=True)
        mpc = ArmMpc(desc, cfg, PARAMS)
        q, qd = q0.copy(), np.zeros(4)
        transit = 0
        for k in range(500):
            res = mpc.step(LEVEL, q, qd, target, t=0.01 * k)
            q, qd, _ = res.joint_reference(0.01 * k + 0.01)
            transit += "in transit" in res.message
        err = float(np.linalg.norm(np.asarray(mpc.ee_world(LEVEL, q)).ravel() - target))
        out[reseed] = (err, mpc.reseed.count, transit)
    assert out[False][0] > 0.2 and out[False][1:] == (0, 0), out
    assert out[True][0] < 0.01 and out[True][1] == 1 and out[True][2] > 100, out


def test_the_command_is_slower_while_turning():
    """``clamp_command``: straight, ``|c_xy|`` up to ``v_max``; at the full yaw rate up to
    ``v_turning``; between, on the ellipse; without ``v_turning``, ``v_max`` at any yaw
    rate. A ``v_max_turning`` above ``v_max`` is refused."""
    fast = np.array([0.6, 0.8, 0.0])  # 1 m/s
    np.testing.assert_allclose(np.hypot(*clamp_command(fast, 0.5, 0.4, 0.3)[0:2]), 0.5)
    turning = clamp_command(np.array([0.6, 0.8, -0.9]), 0.5, 0.4, 0.3)
    assert turning[2] == -0.4
    np.testing.assert_allclose(turning[0:2], [0.18, 0.24])  # 0.3 m/s, the same heading
    half = clamp_command(np.array([0.6, 0.8, 0.2]), 0.5, 0.4, 0.3)
    np.testing.assert_allclose(np.hypot(*half[0:2]), math.sqrt(0.25 - 0.16 * 0.25))
    untied = clamp_command(np.array([0.6, 0.8, 0.4]), 0.5, 0.4)
    np.testing.assert_allclose(np.hypot(*untied[0:2]), 0.5)
    slow = np.array([0.1, 0.0, 0.4])
    np.testing.assert_array_equal(clamp_command(slow, 0.5, 0.4, 0.3), slow)  # inside: kept
    with pytest.raises(ValueError, match="v_max_turning must be in"):
        MpcConfig(v_max=0.4, v_max_turning=0.45)
