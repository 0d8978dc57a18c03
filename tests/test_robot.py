"""ALMA from one description: masses, MuJoCo <-> Pinocchio <-> CasADi agreement, standing."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from lab.robot import ARM_CONFIG_NAMES, build_alma
from lab.robot import constants as C
from lab.robot import conventions as cv
from lab.robot.anymal import anymal_urdf_path
from lab.robot.casadi_kinematics import arm_fk_function, ee_world_function
from lab.robot.mujoco_model import PUBLIC_SITES, build_mujoco, stand_qpos
from lab.robot.pinocchio_model import build_pinocchio
from lab.robot.spatial import rpy_to_matrix

ARMED = [a for a in ARM_CONFIG_NAMES if a != "none"]
ARM_CHAIN_KG = sum(C.ARM_MASS.values())  # 7.374 kg [DA]


def _urdf_mass() -> float:
    root = ET.parse(anymal_urdf_path()).getroot()
    return sum(float(m.get("value", "0")) for m in root.iter("mass"))


@pytest.fixture(scope="module", params=ARM_CONFIG_NAMES)
def models(request):
    desc = build_alma(request.param)
    return desc, build_mujoco(desc), build_pinocchio(desc)


def _random_state(model: mujoco.MjModel, rng: np.random.Generator):
    """Random qpos (joints inside their ranges, base 3 m up so nothing touches) and qvel."""
    q = np.zeros(model.nq)
    q[0:3] = [rng.uniform(-1, 1), rng.uniform(-1, 1), 3.0]
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    lo, hi = model.jnt_range[1:, 0], model.jnt_range[1:, 1]
    q[7:] = rng.uniform(np.maximum(lo, -2.5), np.minimum(hi, 2.5))
    return q, rng.normal(size=model.nv)


def test_unknown_arm_config_lists_valid_names():
    with pytest.raises(ValueError, match=r"unknown arm configuration 'foo'.*'heavy'.*'brick'"):
        build_alma("foo")


def test_total_masses():
    # ANYmal alone equals the raw URDF's sum of link masses (52.13 kg) after merging.
    assert _urdf_mass() == pytest.approx(52.13485, abs=1e-9)
    expected = {
        "none": _urdf_mass(),
        "light": _urdf_mass() + ARM_CHAIN_KG,
        "heavy": _urdf_mass() + ARM_CHAIN_KG + 3.0,
        "long": _urdf_mass() + ARM_CHAIN_KG + C.ARM_MASS["forearm"] * (0.6 - 0.16 - 0.25) / 0.25,
        "wrist": _urdf_mass() + ARM_CHAIN_KG + 1.8,
        "brick": _urdf_mass() + ARM_CHAIN_KG + 2.3,
    }
    for arm, kg in expected.items():
        desc = build_alma(arm)
        assert desc.total_mass == pytest.approx(kg, abs=1e-9), arm
        assert float(build_mujoco(desc).body_mass.sum()) == pytest.approx(kg, abs=1e-9), arm
        assert pin.computeTotalMass(build_pinocchio(desc)) == pytest.approx(kg, abs=1e-9), arm
    assert expected["heavy"] == pytest.approx(62.509, abs=1e-3)


def test_joint_order_and_limits(models):
    desc, m, pm = models
    mj_names = [m.joint(i).name for i in range(1, m.njnt)]
    pin_names = [pm.names[i] for i in range(2, pm.njoints)]
    assert mj_names == pin_names == list(desc.joint_names)
    assert tuple(mj_names[:12]) == C.LEG_JOINTS
    if desc.arm is not None:
        assert tuple(mj_names[12:]) == C.ARM_JOINTS
        for name, (lo, hi) in C.ARM_JOINT_LIMITS.items():
            assert tuple(m.joint(name).range) == pytest.approx((lo, hi))
            k = pm.getJointId(name)
            assert pm.lowerPositionLimit[pm.idx_qs[k]] == pytest.approx(lo)
            assert m.actuator(name).ctrlrange[1] == pytest.approx(C.ARM_EFFORT_NM)
    assert m.actuator("LF_HFE").gainprm[0] == pytest.approx(C.LEG_KP)
    assert m.actuator("LF_HFE").biasprm[2] == pytest.approx(-C.LEG_KD)
    assert m.actuator("LF_HFE").forcerange[1] == pytest.approx(C.LEG_EFFORT_NM)
    assert tuple(m.joint("LF_HAA").range) == pytest.approx((-0.72, 0.49))
    assert tuple(m.joint("RF_HAA").range) == pytest.approx((-0.49, 0.72))


def test_mujoco_matches_pinocchio_dynamics_and_kinematics(models):
    """Mass matrix, inverse dynamics (incl. Coriolis and gravity) and frames agree to 1e-6."""
    desc, m, pm = models
    pd = pm.createData()
    d = mujoco.MjData(m)
    rng = np.random.default_rng(7)
    M_mj = np.zeros((m.nv, m.nv))
    for _ in range(5):
        qpos, qvel = _random_state(m, rng)
        qacc = rng.normal(size=m.nv)
        d.qpos[:], d.qvel[:], d.qacc[:] = qpos, qvel, qacc
        mujoco.mj_inverse(m, d)
        mujoco.mj_fullM(m, d, M_mj)
        assert d.ncon == 0
        q_pin = cv.qpos_mj_to_pin(qpos)
        v_pin = cv.qvel_mj_to_pin(qpos, qvel)
        a_pin = cv.qacc_mj_to_pin(qpos, qvel, qacc)

        M_pin = pin.crba(pm, pd, q_pin)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        np.testing.assert_allclose(cv.mass_matrix_pin_to_mj(qpos, M_pin), M_mj, atol=1e-6)

        g_pin = pin.computeGeneralizedGravity(pm, pd, q_pin)
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(
            cv.generalized_force_pin_to_mj(qpos, g_pin), d.qfrc_bias, atol=1e-6
        )
        assert np.linalg.norm(g_pin[0:3]) == pytest.approx(desc.total_mass * 9.81, rel=1e-9)

        tau_pin = pin.rnea(pm, pd, q_pin, v_pin, a_pin)
        d.qvel[:], d.qacc[:] = qvel, qacc  # mj_forward overwrote qacc
        mujoco.mj_inverse(m, d)
        np.testing.assert_allclose(
            cv.generalized_force_pin_to_mj(qpos, tau_pin), d.qfrc_inverse, atol=1e-6
        )

        pin.framesForwardKinematics(pm, pd, q_pin)
        mujoco.mj_kinematics(m, d)
        for site in PUBLIC_SITES:
            if not pm.existFrame(site):
                continue
            oMf = pd.oMf[pm.getFrameId(site)]
            sid = m.site(site).id
            np.testing.assert_allclose(oMf.translation, d.site_xpos[sid], atol=1e-9)
            np.testing.assert_allclose(oMf.rotation.ravel(), d.site_xmat[sid], atol=1e-9)


@pytest.mark.parametrize("arm", ARMED)
def test_casadi_fk_matches_pinocchio(arm):
    desc = build_alma(arm)
    pm = build_pinocchio(desc)
    pd = pm.createData()
    fk = arm_fk_function(desc, pm)
    ee_world = ee_world_function(desc, pm)
    rng = np.random.default_rng(3)
    ee = pm.getFrameId("ee")
    for _ in range(20):
        q_arm = rng.uniform(-3, 3, 4)
        base = np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-0.5, 0.5, 3)])
        q = pin.neutral(pm)
        q[0:3] = base[0:3]
        q[3:7] = pin.Quaternion(rpy_to_matrix(base[3:6])).coeffs()  # (x, y, z, w)
        q[cv.JointLayout.of(desc).arm_q] = q_arm
        pin.framesForwardKinematics(pm, pd, q)
        p_b, R_b = fk(q_arm)
        base_M = pd.oMi[1]
        np.testing.assert_allclose(
            np.asarray(p_b).ravel(), base_M.actInv(pd.oMf[ee]).translation, atol=1e-12
        )
        np.testing.assert_allclose(
            np.asarray(R_b), (base_M.actInv(pd.oMf[ee])).rotation, atol=1e-12
        )
        np.testing.assert_allclose(
            np.asarray(ee_world(base, q_arm)).ravel(), pd.oMf[ee].translation, atol=1e-12
        )


def test_casadi_fk_rejects_bare_anymal():
    with pytest.raises(ValueError, match="no arm"):
        arm_fk_function(build_alma("none"))


def test_spawn_puts_feet_on_the_ground():
    desc = build_alma("heavy")
    m = build_mujoco(desc)
    d = mujoco.MjData(m)
    d.qpos[:] = stand_qpos(desc)
    mujoco.mj_kinematics(m, d)
    feet = [g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE]
    feet = [g for g in feet if m.geom_size[g, 0] == pytest.approx(C.FOOT_SPHERE_RADIUS)]
    assert len(feet) == 4
    bottoms = [d.geom_xpos[g, 2] - C.FOOT_SPHERE_RADIUS for g in feet]
    assert min(bottoms) == pytest.approx(max(bottoms), abs=1e-9)  # symmetric stance
    assert 0.0 <= min(bottoms) < 0.005


@pytest.mark.parametrize("arm", ARM_CONFIG_NAMES)
def test_stands_ten_seconds_under_pd(arm):
    """Leg PD at the nominal stance + arm hold: no fall, no drift over 10 s."""
    from lab.control.hold import ArmHold

    desc = build_alma(arm)
    m = build_mujoco(desc)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    hold = ArmHold.of(desc) if desc.arm is not None else None
    L = cv.JointLayout.of(desc)
    steps_per_s = round(1.0 / m.opt.timestep)
    settled = None
    for k in range(10 * steps_per_s):
        if hold is not None:
            hold.apply(d)
        mujoco.mj_step(m, d)
        if k == steps_per_s - 1:
            settled = d.qpos[:3].copy()
    assert settled is not None and np.all(np.isfinite(d.qpos))
    drift = np.linalg.norm(d.qpos[:2] - settled[:2])
    assert drift < 0.02, f"{arm}: base drifted {drift:.3f} m between t=1 s and t=10 s"
    assert 0.45 < d.qpos[2] < 0.56, f"{arm}: base height {d.qpos[2]:.3f} m"
    up = cv.base_rotation(d.qpos)[:, 2]
    assert np.degrees(np.arccos(up[2])) < 6.0, f"{arm}: base tilted"
    assert np.abs(d.qvel).max() < 0.05  # at rest
    if hold is not None:
        assert np.abs(d.qpos[L.arm_q] - hold.q_ref).max() < 0.05


def test_import_lab_is_light():
    code = (
        "import sys, lab, lab.robot, lab.terrain, lab.wrench;"
        "heavy = {'mujoco', 'pinocchio', 'casadi', 'torch', 'viser', 'trimesh'};"
        "print(sorted(heavy & set(sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_cross_matches_numpy_for_vectors_and_batches():
    from lab.robot.spatial import cross

    rng = np.random.default_rng(3)
    for sa, sb in [((3,), (3,)), ((4, 3), (4, 3)), ((4, 3), (3,)), ((2, 5, 3), (5, 3))]:
        a, b = rng.normal(size=sa), rng.normal(size=sb)
        want = np.cross(a, b)
        got = cross(a, b)
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(cross([1, 0, 0], [0, 1, 0]), [0.0, 0.0, 1.0])


def test_the_arm_controllers_pinocchio_state_is_the_conventions_conversion():
    """``ArmComputedTorque.pinocchio_state`` gives exactly what
    ``conventions.qpos_mj_to_pin`` / ``qvel_mj_to_pin`` give, on a tilted, moving base."""
    from lab.control.arm_controller import ArmComputedTorque

    desc = build_alma("heavy")
    model = build_mujoco(desc)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    data.qpos[:] = model.qpos0 + rng.normal(0.0, 0.2, model.nq)
    data.qpos[3:7] /= np.linalg.norm(data.qpos[3:7])
    data.qvel[:] = rng.normal(0.0, 1.0, model.nv)
    ctrl = ArmComputedTorque(desc, model)
    q, v = ctrl.pinocchio_state(data)
    assert np.array_equal(q[:7], cv.qpos_mj_to_pin(data.qpos[:7]))
    assert np.array_equal(v[:6], cv.qvel_mj_to_pin(data.qpos[:7], data.qvel[:6]))
    assert np.array_equal(q[7:], data.qpos[ctrl._mj_qpos])
    assert np.array_equal(v[6:], data.qvel[ctrl._mj_dof])


def test_quat_to_matrix_normalises_like_numpy_and_is_a_rotation():
    """The same numbers as normalising with ``np.linalg.norm`` (bit for bit), orthonormal
    with determinant 1, and equal to Pinocchio's rotation of the quaternion."""
    from lab.robot.spatial import quat_to_matrix

    rng = np.random.default_rng(5)
    for _ in range(200):
        q = rng.normal(size=4) * rng.uniform(0.5, 2.0)
        w, x, y, z = (float(v) for v in q / np.linalg.norm(q))
        want = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
        R = quat_to_matrix(q)
        assert np.array_equal(R, want)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert abs(np.linalg.det(R) - 1.0) < 1e-12
        pq = pin.Quaternion(w, x, y, z)  # (w, x, y, z) constructor
        np.testing.assert_allclose(R, pq.toRotationMatrix(), atol=1e-12)
