"""Compare mode: a second robot under the same manipulation, beside the first.

The second robot (the *twin*) is a second ``AlmaSim`` with the same arm and terrain, its
own MuJoCo data, MPC and policy, stepped in lockstep with the first. Both simulate in
their own world at the same spawn point, so both stand on the same terrain; the viewer
draws the twin shifted by ``OFFSET_W``. Every manipulation is applied to both in each
robot's own base frame:

- a target ``p`` (world, asked of the first robot at base pose ``(b_1, R_1)``) becomes
  ``b_2 + R_2 R_1^T (p - b_1)`` for the twin: the same offset from its base;
- a push of force ``f_b`` (base frame) acts on each as ``R_i f_b``;
- payload, occlusion, base command, policy resets, arm and terrain switches are the same;
- so are the task (its objects are built in each robot's world and drawn shifted with the
  twin), its options, Grasp and Release, and the Demo, which runs its script on each.

``CompareRow`` is one robot's line of the panel's side-by-side table; ``TwinView`` draws
the twin.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import viser

from lab.app.drawing import Overlay, add_ground, object_meshes, wrench_overlay, wrench_segments
from lab.app.task_panel import task_figure
from lab.deploy.sim import AlmaSim
from lab.robot.meshes import body_meshes

OFFSET_W = np.array([0.0, 3.0, 0.0])  # m: where the twin is drawn, from the first robot


def twin_target(main: AlmaSim, twin: AlmaSim, p_w: np.ndarray) -> np.ndarray:
    """The twin's target for the first robot's target ``p_w`` (module docstring)."""
    b1, R1 = main.base_frame()
    b2, R2 = twin.base_frame()
    return b2 + R2 @ (R1.T @ (np.asarray(p_w, dtype=float) - b1))


def follow(main: AlmaSim, twin: AlmaSim) -> None:
    """Give the twin the first robot's task (objects built anew: it respawns), task
    options, payload, occlusion, base command and the arm's base feedback."""
    twin.set_task(main.task_spec)
    twin.base_feedback = main.base_feedback
    twin.interaction_aware, twin.payload_known = main.interaction_aware, main.payload_known
    twin.set_payload(main.payload_kg)
    twin.set_occlusion(main.occlusion)
    twin.set_manual_command(main.manual_command)


def each(sims: Callable[[], list[AlmaSim]], action: str) -> Callable[[], None]:
    """A command that calls ``sim.<action>()`` on every robot ``sims()`` gives, the first
    first (a refused grasp raises there)."""

    def run() -> None:
        for sim in sims():
            getattr(sim, action)()

    return run


def set_all(sims: list[AlmaSim], option: str, on: bool) -> None:
    """``sim.<option> = on`` on every robot."""
    for sim in sims:
        setattr(sim, option, on)


@dataclass
class CompareRow:
    """One robot's figures in the side-by-side table."""

    label: str
    policy: str
    falls: int
    tilt_deg: float
    ee_error_cm: float
    force_pred_n: float  # |F| predicted at t+0
    force_meas_n: float  # |F| measured at the mount
    task: str = ""  # the task's figure (``task_figure``)

    @staticmethod
    def of(label: str, sim: AlmaSim) -> CompareRow:
        return CompareRow(
            label=label,
            policy=sim.policy_name,
            falls=len(sim.falls),
            tilt_deg=float(sim.tilt_deg),
            ee_error_cm=100.0 * float(sim.ee_error_m),
            force_pred_n=float(np.linalg.norm(sim.wrench_pred_b[0, 0:3])),
            force_meas_n=float(np.linalg.norm(sim.wrench_meas_b[0:3])),
            task=task_figure(sim),
        )


def compare_table(rows: list[CompareRow]) -> str:
    """The markdown table of the compare panel: one column per robot."""
    head = "| | " + " | ".join(f"**{r.label}**" for r in rows) + " |"
    sep = "|---|" + "---|" * len(rows)
    lines = [
        ("policy", [r.policy for r in rows]),
        ("falls", [str(r.falls) for r in rows]),
        ("tilt", [f"{r.tilt_deg:.1f}°" for r in rows]),
        ("EE error", [f"{r.ee_error_cm:.1f} cm" for r in rows]),
        ("force predicted (t+0)", [f"{r.force_pred_n:.0f} N" for r in rows]),
        ("force measured", [f"{r.force_meas_n:.0f} N" for r in rows]),
        ("task", [r.task for r in rows]),
    ]
    body = ["| " + name + " | " + " | ".join(v) + " |" for name, v in lines]
    return "\n".join([head, sep, *body])


def label_position(sim: AlmaSim, offset_w: np.ndarray) -> np.ndarray:
    """Where a robot's label floats: 0.6 m above its base, shifted by ``offset_w``."""
    p, _ = sim.base_frame()
    return p + np.array([0.0, 0.0, 0.6]) + offset_w


class TwinView:
    """The twin's nodes in the scene: its meshes (``/twin/...``), its terrain copy, the
    two robots' labels and its wrench arrows, all drawn ``OFFSET_W`` from where it
    simulates. ``build`` draws them anew (after a switch of arm or terrain), ``stream``
    moves them each frame, ``remove`` takes them away."""

    def __init__(self, scene: viser.SceneApi, use_meshes: bool) -> None:
        self.scene = scene
        self.use_meshes = use_meshes
        self.handles: dict = {}  # body id -> mesh node; "ground", "label_a", "label_b"
        self.overlay: Overlay = wrench_overlay(scene, "/twin_wrench")

    def build(self, main: AlmaSim, twin: AlmaSim) -> None:
        sc = self.scene
        self.remove()
        for name, mesh in body_meshes(twin.desc, use_meshes=self.use_meshes).items():
            self.handles[twin.model.body(name).id] = sc.add_mesh_trimesh(
                f"/twin/{name}", mesh, cast_shadow=False, receive_shadow=False
            )
        for bid, (name, mesh) in object_meshes(twin.model, twin.base_body).items():
            self.handles[bid] = sc.add_mesh_trimesh(f"/twin/objects/{name}", mesh,
                                                    cast_shadow=False)  # fmt: skip
        ground, _ = add_ground(sc, "/twin_ground", twin.terrain, OFFSET_W, grid=False)
        if ground is not None:
            self.handles["ground"] = ground
        for key, sim, off in (("label_a", main, np.zeros(3)), ("label_b", twin, OFFSET_W)):
            tag = "A" if key == "label_a" else "B"
            self.handles[key] = sc.add_label(
                f"/{key}", f"{tag}: {sim.policy_name}", position=tuple(label_position(sim, off))
            )

    def stream(self, main: AlmaSim, twin: AlmaSim, scales: tuple[float, float],
               show_wrench: bool) -> None:  # fmt: skip
        hs = self.handles
        if not hs:
            return
        pos, quat = twin.body_poses()
        for bid, h in hs.items():
            if isinstance(bid, int):
                h.position = pos[bid] + OFFSET_W
                h.wxyz = quat[bid]
        hs["label_a"].position = tuple(label_position(main, np.zeros(3)))
        hs["label_b"].position = tuple(label_position(twin, OFFSET_W))
        origin, R = twin.base_frame()
        pts, cols = wrench_segments(origin + OFFSET_W, R, twin.wrench_pred_b,
                                    twin.wrench_meas_b, *scales,
                                    twin.wrench_decoded_b)  # fmt: skip
        self.overlay.draw(pts, cols, show_wrench)

    def remove(self) -> None:
        for h in self.handles.values():
            h.remove()
        self.handles = {}
        self.overlay.remove()
