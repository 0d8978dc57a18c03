"""Manipulation tasks (``lab.tasks``): the objects in the scene, the grasp, the door's latch
and each task's progress."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from lab.deploy.world import build_world
from lab.tasks import TASKS, TaskSpec, TaskState
from lab.tasks.objects import BOX_HALF_M, TABLE_TOP_M


def _world(name: str, **kw):
    _, model, data, _ = build_world("heavy", "flat", task=TaskSpec(name, **kw))
    return model, data, TaskState(TaskSpec(name, **kw), model, data, model.site("ee").id)


def test_each_task_adds_its_objects_after_the_robot_and_the_robot_is_unchanged():
    _, m0, d0, _ = build_world("heavy", "flat")
    for name in TASKS:
        m, d, task = _world(name)
        assert m.nu == m0.nu and m.nv >= m0.nv
        np.testing.assert_array_equal(d.qpos[: m0.nq], d0.qpos)  # the robot's part first
        np.testing.assert_allclose(m.body_mass[: m0.nbody], m0.body_mass)
        assert task.grasp.grips == {"reach": [], "door": ["door_grip"], "cart": ["cart_grip"],
                                    "carry": ["box_grip"]}[name]  # fmt: skip
    m, _, _ = _world("cart", cart_mass_kg=55.0)
    cart = m.body("cart").id
    assert m.body_subtreemass[cart] == pytest.approx(55.0 + 4 * 0.2 + 0.5 + 2 * 0.2)


def test_bad_task_parameters_say_what_is_allowed():
    with pytest.raises(ValueError, match=r"unknown task 'fly'; valid: \['reach', 'door'"):
        TaskSpec("fly")
    with pytest.raises(ValueError, match=r"cart mass must be in \[10, 80\] kg; got 5.0"):
        TaskSpec("cart", cart_mass_kg=5.0)
    with pytest.raises(ValueError, match=r"box mass must be in \[0, 5\] kg; got nan"):
        TaskSpec("carry", box_mass_kg=float("nan"))


def test_a_grasp_far_from_a_handle_is_refused_and_changes_nothing():
    _, d, task = _world("carry")
    before = d.eq_active.copy()
    with pytest.raises(ValueError, match=r"cm from the nearest handle \(box_grip\); a grasp "
                                         r"needs it within 5 cm"):  # fmt: skip
        task.grasp.close(d)
    np.testing.assert_array_equal(d.eq_active, before)
    assert task.grasp.held is None
    _, d2, reach = _world("reach")
    with pytest.raises(ValueError, match="nothing to grasp"):
        reach.grasp.close(d2)


def _put_grip_at_ee(m, d, grip: str, body: str) -> None:
    """Move the free object ``body`` so that its ``grip`` site sits at the end-effector."""
    a = m.jnt_qposadr[m.body(body).jntadr[0]]
    d.qpos[a : a + 3] += d.site_xpos[m.site("ee").id] - d.site_xpos[m.site(grip).id]
    mujoco.mj_forward(m, d)


def test_the_grasp_holds_the_box_at_the_hand_and_breaks_above_its_limit():
    """Grasped, the box hangs at the end-effector (the constraint carries its weight, about
    m g); let go, it falls; with a limit below its weight the grasp breaks at once."""
    m, d, task = _world("carry", box_mass_kg=3.0)
    _put_grip_at_ee(m, d, "box_grip", "box")
    assert task.grasp.close(d) == "box_grip" and d.eq_active.any()
    ee, grip = m.site("ee").id, m.site("box_grip").id
    nq, nv = m.jnt_qposadr[m.joint("box_free").id], m.jnt_dofadr[m.joint("box_free").id]
    robot_q = d.qpos[:nq].copy()
    for _ in range(100):  # the robot held where it stands, the box hanging from the hand
        d.qpos[:nq], d.qvel[:nv] = robot_q, 0.0
        mujoco.mj_step(m, d)
        assert not task.update(d)
    assert np.linalg.norm(d.site_xpos[grip] - d.site_xpos[ee]) < 0.01
    weight = (3.0 + 0.05) * 9.81
    assert task.grasp.force_n == pytest.approx(weight, rel=0.15)
    f = task.grasp.force_w  # what the wrist reads: the box pulls the hand down
    assert f[2] == pytest.approx(-weight, rel=0.15) and np.linalg.norm(f[:2]) < 0.1 * weight
    base = m.body("base").id
    w = task.grasp.held_wrench_b(d, base)
    R = d.xmat[base].reshape(3, 3)
    arm = d.site_xpos[grip] - d.xpos[base]
    np.testing.assert_allclose(w, np.r_[R.T @ f, R.T @ np.cross(arm, f)], atol=1e-9)
    task.grasp.open(d)
    assert not task.grasp.held_wrench_b(d, base).any()
    z0 = d.site_xpos[grip][2]
    for _ in range(40):
        mujoco.mj_step(m, d)
    assert d.site_xpos[grip][2] < z0 - 0.05 and not d.eq_active.any()
    m, d, task = _world("carry", box_mass_kg=3.0)
    _put_grip_at_ee(m, d, "box_grip", "box")
    task.grasp.break_n = 10.0
    task.grasp.close(d)
    broke = False
    for _ in range(10):
        d.qpos[:nq], d.qvel[:nv] = robot_q, 0.0
        mujoco.mj_step(m, d)
        broke = broke or task.update(d)
    f = task.grasp.broke_at_n
    assert broke and task.grasp.held is None and f is not None and f > 10.0


def test_the_box_starts_at_its_spot_and_counts_on_the_goal_table_while_over_it():
    """The box rests on the start table ``BOX_INSET_M`` in from its near edge; it counts as
    on the goal table with its centre over the top up to a quarter of its side overhanging,
    at the table's height, and only once let go."""
    from lab.tasks.objects import BOX_INSET_M, TABLE_HALF_M, box_spot
    from lab.tasks.task import TABLES_AT

    m, d, task = _world("carry")
    mujoco.mj_forward(m, d)
    start, goal = TABLES_AT
    box = d.xpos[m.body("box").id]
    np.testing.assert_allclose(box, [start.x - TABLE_HALF_M + BOX_INSET_M, start.y,
                                     TABLE_TOP_M + BOX_HALF_M[2]], atol=1e-9)  # fmt: skip
    assert not task.progress(d)["box_on_goal"]
    a = m.jnt_qposadr[m.joint("box_free").id]
    spot = box_spot(goal)
    for dx, dz, on in ((0.0, 0.0, True), (-0.06, 0.0, True), (-0.08, 0.0, False),
                       (0.0, 0.05, False)):  # fmt: skip
        d.qpos[a : a + 3] = spot + np.array([dx, 0.0, BOX_HALF_M[2] + dz])
        assert task.progress(d)["box_on_goal"] is on, (dx, dz)
    mujoco.mj_forward(m, d)
    _put_grip_at_ee(m, d, "box_grip", "box")
    task.grasp.close(d)
    d.qpos[a : a + 3] = spot + np.array([0.0, 0.0, BOX_HALF_M[2]])
    got = task.progress(d)
    assert got["box_on_goal"] and not got["done"]  # on the table, but still held
    task.grasp.open(d)
    assert task.progress(d)["done"]


def test_the_door_opens_only_with_the_lever_turned():
    """A 40 N pull on the panel towards the robot leaves a latched door shut; with the
    lever held down it swings open, and the progress reads its angle."""
    m, d, task = _world("door")
    panel, lever = m.body("door_panel").id, m.joint("door_lever").id
    pull = np.array([-40.0, 0.0, 0.0])  # world -x: towards the robot (the door faces it)
    for _ in range(200):
        d.xfrc_applied[panel, :3] = pull
        mujoco.mj_step(m, d)
        task.update(d)
    assert task.latched and task.progress(d)["door_deg"] < 1.0
    for _ in range(400):
        d.qpos[m.jnt_qposadr[lever]] = 0.8  # the lever held turned down
        d.xfrc_applied[panel, :3] = pull
        mujoco.mj_step(m, d)
        task.update(d)
    got = task.progress(d)
    assert not task.latched and got["door_deg"] > 20.0, got


@pytest.mark.slow
@pytest.mark.parametrize("name", ["door", "cart", "carry"])
def test_each_task_s_demo_succeeds_headless_with_ours_without_a_fall(name):
    """The scripted demo (``lab.tasks.demo``) in the deployed loop, heavy arm: the door
    opens 60 degrees, the 30-kg cart rolls 3 m, the 2-kg box is lifted (not dragged: its
    bottom at least 20 cm over the table top while held) and ends on the other table."""
    from lab.deploy.sim import AlmaSim
    from lab.tasks.demo import run_demo

    sim = AlmaSim("heavy", "flat", policy="ours")
    lift = [0.0]

    def watch(s: AlmaSim) -> None:
        if name == "carry" and s.task.grasp.held is not None:
            z = s.data.xpos[s.model.body("box").id][2] - BOX_HALF_M[2] - TABLE_TOP_M
            lift[0] = max(lift[0], float(z))

    try:
        sim.set_task(TaskSpec(name))
        sim.step(400)
        res = run_demo(sim, watch)
        print(name, res, f"lift {lift[0]:.3f} m")
        assert res.done and res.falls == 0, res
        kinds = [kind for _, kind, _ in sim.stats.events]
        assert "grasp" in kinds and "grasp broke" not in kinds
        assert name != "carry" or lift[0] >= 0.2, lift
    finally:
        sim.close()


def test_the_free_reaching_task_has_no_demo():
    from lab.deploy.sim import AlmaSim
    from lab.tasks.demo import DemoRunner

    sim = AlmaSim("heavy", "flat")
    try:
        with pytest.raises(ValueError, match=r"task 'reach' has no demo; demos: \['carry'"):
            DemoRunner(sim)
    finally:
        sim.close()


@pytest.mark.slow
def test_the_task_folder_builds_the_objects_grasps_and_rejects_bad_masses():
    """In the viewer: picking a task rebuilds the scene with its objects drawn; Grasp far
    from a handle is refused with the distance; a mass out of range is refused and the
    task in force stays; Demo runs the script from the loop's ticks."""
    from lab.app.viewer import LabViewer, ViewerConfig
    from lab.recording.reconstruct import free_port

    v = LabViewer(ViewerConfig(host="127.0.0.1", port=free_port(), policy="ours"))
    tp = v.task_panel
    try:
        tp.task.value = "cart"
        v._drain()
        assert v.sim.task_spec.name == "cart"
        assert v.sim.model.body("cart").id in v.handles  # drawn and streamed
        v.commands.put(v.sim.grasp)
        v._drain()
        assert "cm from the nearest handle (cart_grip)" in v.message.content
        tp.cart_mass.value = 5.0
        v.commands.put(v._set_task)
        v._drain()
        assert "cart mass must be in [10, 80] kg" in v.message.content
        assert v.sim.task_spec.cart_mass_kg == 30.0
        tp.cart_mass.value = 20.0
        v.commands.put(v._start_demo)
        v._drain()
        assert v.sim.task_spec.cart_mass_kg == 20.0 and tp.demo is not None
        while not tp.demo.finished:
            v.sim.step(4)
            tp.tick(v.sims())
        assert tp.demo.result(v.sim).done
        from lab.app.task_panel import progress_text

        assert "**done**" in progress_text(v.sim, tp.demo)
    finally:
        v.sim.close()
        v.server.stop()


@pytest.mark.slow
def test_compare_mode_gives_the_twin_the_task_its_grasp_and_its_own_demo():
    """Compare mode on with a task set: the twin gets the task (its objects built in its
    world and drawn with it), the task options, Grasp (refused far from a handle, for
    both), and a demo of its own that advances on its own ticks; the compare table shows
    each robot's task figure; switching the task switches both."""
    from lab.app.compare import compare_table, each
    from lab.app.viewer import LabViewer, ViewerConfig
    from lab.recording.reconstruct import free_port

    v = LabViewer(ViewerConfig(host="127.0.0.1", port=free_port(), policy="ours"))
    tp = v.task_panel
    try:
        tp.task.value = "door"
        tp.aware.value = True
        v._drain()
        v._start_twin("no_wrench")
        twin = v.twin
        assert twin is not None and twin.task_spec == v.sim.task_spec
        assert twin.interaction_aware and twin.task_spec.name == "door"
        assert twin.model.body("door_panel").id in v.twin_view.handles  # drawn with the twin
        v.commands.put(each(v.sims, "grasp"))
        v._drain()
        assert "cm from the nearest handle (door_grip)" in v.message.content
        v.commands.put(v._start_demo)
        v._drain()
        assert len(tp.demos) == 2
        for _ in range(round(4.0 / (4 * v.sim.model.opt.timestep))):  # 4 s, both robots
            for sim in v.sims():
                sim.step(4)
            tp.tick(v.sims())
        assert [d.k for d in tp.demos] == [1, 1]  # each is past its first move, on its own
        a, b = (np.asarray(sim.target_w) for sim in v.sims())
        assert np.linalg.norm(a - b) < 0.2  # the same handle in each robot's world
        assert compare_table(v.compare_rows()).count("door open") == 2
        tp.task.value = "cart"
        v._drain()
        assert twin.task_spec.name == "cart" and tp.demos == []
        assert twin.model.body("cart").id in v.twin_view.handles
    finally:
        v._stop_twin()
        v.sim.close()
        v.server.stop()


def test_the_interaction_aware_prediction_adds_the_held_contact_at_every_horizon():
    """With ``interaction_aware`` the policy's wrench observation is the MPC's prediction
    plus the held contact's wrench on the base at all five horizons; off, it is not."""
    from lab.deploy.sim import AlmaSim

    sim = AlmaSim("heavy", "flat")
    try:
        sim.set_task(TaskSpec("carry", box_mass_kg=2.0))
        m, d = sim.model, sim.data
        _put_grip_at_ee(m, d, "box_grip", "box")
        sim.grasp()
        sim.step(sim.decimation * 10)
        held = sim.task.grasp.held_wrench_b(d, sim.base_body)
        assert held[2] < -15.0  # about the box's weight, pulling the base down
        sim.interaction_aware = False
        sim._policy_tick()
        off = sim.wrench_pred_b.copy()
        sim.interaction_aware = True
        sim._policy_tick()
        np.testing.assert_allclose(sim.wrench_pred_b - off, np.tile(held, (5, 1)), atol=1e-9)
    finally:
        sim.close()


def test_a_known_payload_adds_its_weight_at_the_hand_to_the_arm_s_feed_forward():
    """``ArmComputedTorque.set_payload``: at rest the torque difference is the point mass's
    weight through the end-effector's Jacobian, tau = -J_p^T (0, 0, -m g); 0 removes it;
    a mass out of range is refused."""
    import pinocchio as pin

    from lab.control.arm_controller import ArmComputedTorque
    from lab.robot import build_alma

    desc = build_alma("heavy")
    _, model, data, _ = build_world("heavy", "flat")
    ctrl = ArmComputedTorque(desc, model)
    q_arm = data.qpos[ctrl.arm_qpos].copy()
    zero = np.zeros_like(q_arm)
    before = ctrl.torque(data, q_arm, zero, zero)
    ctrl.set_payload(2.5)
    after = ctrl.torque(data, q_arm, zero, zero)
    q, _ = ctrl.pinocchio_state(data)
    pm, pd = ctrl.pin_model, ctrl.pin_model.createData()
    fid = pm.getFrameId("ee")
    J = pin.computeFrameJacobian(pm, pd, q, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
    g = np.array([0.0, 0.0, -9.81 * 2.5])
    expect = -(J.T @ g)[ctrl.layout.arm_v]
    np.testing.assert_allclose(after - before, expect, atol=1e-6)
    ctrl.set_payload(0.0)
    np.testing.assert_allclose(ctrl.torque(data, q_arm, zero, zero), before, atol=1e-9)
    with pytest.raises(ValueError, match="a known payload is 0-20 kg"):
        ctrl.set_payload(-1.0)


def test_a_known_payload_enters_the_wrench_prediction_and_leaves_with_the_release():
    """``WrenchPredictor.set_payload``: at rest the predicted wrench changes by the point
    mass's weight at the end-effector, ``[m g_b, p_ee x m g_b]`` (base frame, about the
    base origin); in the sim a carried box's mass enters with the grasp when it is known,
    never a cart's (its wheels carry it), and leaves with the release."""
    import pinocchio as pin

    from lab.dynamics.wrench_prediction import WrenchPredictor
    from lab.robot import build_alma

    desc = build_alma("heavy")
    pred = WrenchPredictor(desc)
    q = np.array([0.0, 0.6, -1.2, 0.0])[: pred.n]
    z = np.zeros(pred.n)
    R = pin.rpy.rpyToMatrix(0.05, -0.1, 0.3)
    before = pred.wrench(R, q, z, z)
    pred.set_payload(2.5)
    after = pred.wrench(R, q, z, z)
    m = pred.model
    d = m.createData()
    qf = pin.neutral(m)
    qf[pred.layout.arm_q] = q
    pin.framesForwardKinematics(m, d, qf)
    p_ee = d.oMf[m.getFrameId("ee")].translation
    f = 2.5 * (R.T @ np.array([0.0, 0.0, -9.81]))
    np.testing.assert_allclose(after - before, np.concatenate([f, np.cross(p_ee, f)]), atol=1e-9)
    pred.set_payload(0.0)
    np.testing.assert_allclose(pred.wrench(R, q, z, z), before, atol=1e-12)
    with pytest.raises(ValueError, match="a known payload is 0-20 kg"):
        pred.set_payload(float("nan"))

    from lab.deploy.sim import AlmaSim
    from lab.tasks import TaskSpec

    for task, kg in (("carry", 2.5), ("cart", 0.0)):
        mass = {"box_mass_kg": 2.5} if task == "carry" else {"cart_mass_kg": 30.0}
        sim = AlmaSim("heavy", "flat")
        try:
            sim.payload_known = True
            sim.interaction_aware = True
            sim.set_task(TaskSpec(task, **mass))
            body = "box" if task == "carry" else "cart"
            _put_grip_at_ee(sim.model, sim.data, f"{body}_grip", body)
            sim.grasp()
            # the box and its handle (50 g)
            assert sim.stack.predictor.payload_kg == pytest.approx(kg, abs=0.06)
            assert sim.arm_ctrl.payload_kg == sim.stack.predictor.payload_kg
            sim.step(sim.decimation * 5)
            assert sim.stack.mpc.payload_kg == sim.arm_ctrl.payload_kg  # the torque bound's
            sim._policy_tick()
            aware = sim.wrench_pred_b.copy()
            sim.interaction_aware = False
            sim._policy_tick()
            if task == "carry":  # the model carries the box: the contact is not added again
                np.testing.assert_allclose(aware, sim.wrench_pred_b, atol=1e-9)
            else:  # the cart's pull is the contact's alone
                assert np.abs(aware - sim.wrench_pred_b).max() > 1e-3
            sim.release()
            assert sim.stack.predictor.payload_kg == 0.0 and sim.arm_ctrl.payload_kg == 0.0
            sim.step(sim.decimation)
            assert sim.stack.mpc.payload_kg == 0.0
        finally:
            sim.close()


def test_the_cart_ladders_climb_together_and_each_stops_at_its_first_failure(monkeypatch):
    """The tasks experiment's cart figure: every (policy, setting, start) ladder runs one
    mass at a time, all ladders still climbing in one batch, and keeps the last mass pulled
    3 m; a ladder that failed runs no heavier mass."""
    from types import SimpleNamespace

    from lab.experiments import tasks as exp
    from lab.experiments.common import ExperimentContext

    pols = [SimpleNamespace(name=n, variant=n, seed=0) for n in ("ours", "no_wrench")]
    limit = {("ours", False): 40.0, ("ours", True): 60.0, ("no_wrench", False): 0.0,
             ("no_wrench", True): 20.0}  # fmt: skip
    batches: list[list[tuple]] = []

    def fake_run_jobs(fn, jobs, ctx, desc):
        jobs = list(jobs)
        if jobs and jobs[0][1] == "cart":
            batches.append(jobs)
        return [{"done": j[1] != "cart" or j[4] <= limit[(j[0], j[2])],
                 "seconds": 1.0, "falls": 0, "ee_err_m": 0.01, "tilt_deg": 2.0}
                for j in jobs]  # fmt: skip

    monkeypatch.setattr(exp, "pick", lambda ctx, variants: pols)
    monkeypatch.setattr(exp, "run_jobs", fake_run_jobs)
    res = exp.run(ExperimentContext(progress=False))
    got = {(r["policy"], r["aware"], r["start"]): r["cart_kg"] for r in res["cart_rows"]}
    assert len(got) == 2 * 2 * exp.STARTS
    for (p, a, _), kg in got.items():
        assert kg == limit[(p, a)]
    assert [len(b) for b in batches] == [12, 9, 9, 6, 6, 3, 3]  # climbing ladders per rung
    for b in batches:
        assert len({j[4] for j in b}) == 1  # one mass per batch
    summary = res["summary"]["cart kg pulled 3 m"]
    assert summary["aware=True"]["ours"]["mean"] == 60.0
