"""Grasping an object's grip site with the end-effector, switched on and off at run time.

For each grip site ``<object>_grip`` the model holds one inactive ``connect`` equality
between the end-effector's body and the grip's body (``add_grasps``). ``Grasp.close``
switches it on when the end-effector site is within ``reach_m`` of the grip site: it
first writes the two anchors (the end-effector site in its body's frame, and the same
world point in the grip body's frame), so the constraint starts satisfied and nothing
jumps. The connect ties the two points together and leaves the relative orientation
free: a hand that holds a handle and lets it turn, as a lever or a bar turns in a
gripper. (A weld would also lock the orientation, which the MPC does not plan: the
wrist would be wrenched with every turn of a lever.)

While closed, the constraint's force is read every step (``Grasp.update``): the rows of
``efc_force`` that belong to the equality. A connect's residual is the world-frame gap
``p_1 - p_2`` between its two anchors, so its Jacobian is ``J_1 - J_2`` and the force
``f`` of its three rows acts on the end-effector's body at the anchor, and ``-f`` on
the object: ``f`` is what a force sensor at the wrist reads of the contact (low-pass
filtered over ``FILTER_S``). Above ``break_n`` the grasp opens, as a gripper slips.

``held_wrench_b`` carries that contact force to the base as a rigid arm would, the
force and its moment about the base origin, in the base frame::

    w_b = [R^T f, R^T ((p_grip - p_base) x f)]

the interaction-aware addition to the wrench prediction (``AlmaSim.interaction_aware``),
held over the prediction's horizons.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

GRIP_SUFFIX = "_grip"
FILTER_S = 0.05  # s, the contact force's low-pass time constant


def add_grasps(spec: mujoco.MjSpec, ee_body: str) -> list[str]:
    """One inactive connect equality ``grasp_<grip site>`` per grip site of ``spec``
    (names ending ``_grip``), from ``ee_body`` to the grip's body; the grips' names."""
    grips = [s.name for s in spec.sites if s.name.endswith(GRIP_SUFFIX)]
    for name in grips:
        site = spec.site(name)
        eq = spec.add_equality(name=f"grasp_{name}", type=mujoco.mjtEq.mjEQ_CONNECT,
                               objtype=mujoco.mjtObj.mjOBJ_BODY, name1=ee_body,
                               name2=site.parent.name)  # fmt: skip
        eq.active = False
    return grips


@dataclass
class Grasp:
    """The grasp state of one model (module docstring)."""

    model: mujoco.MjModel
    ee_site: int
    reach_m: float = 0.05
    break_n: float = 400.0
    held: str | None = None  # the grip site held, if any
    broke_at_n: float | None = None  # the force at which the last grasp broke
    force_n: float = 0.0  # the constraint force now (N), 0 when open
    force_w: np.ndarray = field(default_factory=lambda: np.zeros(3))  # f, filtered (world)
    _eq: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        m = self.model
        for i in range(m.neq):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_EQUALITY, i) or ""
            if name.startswith("grasp_"):
                self._eq[name.removeprefix("grasp_")] = i

    @property
    def grips(self) -> list[str]:
        return list(self._eq)

    def nearest(self, data: mujoco.MjData) -> tuple[str | None, float]:
        """The grip site nearest the end-effector and its distance (m)."""
        best, dist = None, float("inf")
        ee = data.site_xpos[self.ee_site]
        for g in self._eq:
            d = float(np.linalg.norm(data.site_xpos[self.model.site(g).id] - ee))
            if d < dist:
                best, dist = g, d
        return best, dist

    def close(self, data: mujoco.MjData) -> str:
        """Grasp the nearest grip site; ``ValueError`` saying why not (none in the scene,
        or the nearest farther than ``reach_m``). Returns the grip's name."""
        if not self._eq:
            raise ValueError("nothing to grasp: this scene has no object with a handle")
        grip, dist = self.nearest(data)
        assert grip is not None
        if dist > self.reach_m:
            raise ValueError(
                f"the end-effector is {100 * dist:.1f} cm from the nearest handle ({grip}); "
                f"a grasp needs it within {100 * self.reach_m:.0f} cm"
            )
        m, i = self.model, self._eq[grip]
        b1, b2 = m.eq_obj1id[i], m.eq_obj2id[i]
        p = data.site_xpos[self.ee_site]
        m.eq_data[i, 0:3] = data.xmat[b1].reshape(3, 3).T @ (p - data.xpos[b1])
        m.eq_data[i, 3:6] = data.xmat[b2].reshape(3, 3).T @ (p - data.xpos[b2])
        data.eq_active[i] = 1
        self.held, self.broke_at_n = grip, None
        return grip

    def open(self, data: mujoco.MjData) -> None:
        if self.held is not None:
            data.eq_active[self._eq[self.held]] = 0
        self.held, self.force_n = None, 0.0
        self.force_w = np.zeros(3)

    def update(self, data: mujoco.MjData) -> bool:
        """Read the held grasp's force after a step; open it above ``break_n``. Whether it
        broke now."""
        if self.held is None:
            return False
        i = self._eq[self.held]
        rows = (data.efc_type[: data.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY) & (
            data.efc_id[: data.nefc] == i
        )
        f = data.efc_force[: data.nefc][rows]
        self.force_n = float(np.linalg.norm(f))
        if f.size == 3:
            a = 1.0 - np.exp(-self.model.opt.timestep / FILTER_S)
            self.force_w += a * (f - self.force_w)
        if self.force_n > self.break_n:
            f = self.force_n
            self.open(data)
            self.broke_at_n = f
            return True
        return False

    def held_wrench_b(self, data: mujoco.MjData, base_body: int) -> np.ndarray:
        """The held contact's wrench on the base (6,), base frame (module docstring); zero
        with the hand open."""
        if self.held is None:
            return np.zeros(6)
        R = data.xmat[base_body].reshape(3, 3)
        arm = data.site_xpos[self.model.site(self.held).id] - data.xpos[base_body]
        f = self.force_w
        return np.concatenate([R.T @ f, R.T @ np.cross(arm, f)])
