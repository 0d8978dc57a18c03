"""The live recorder: a session's signals streamed to disk as they happen.

``Recorder(path, sim)`` writes one frame of signals per ``log`` call to ``signals.mcap``
(``recording.SignalLog``, flushed every second) and keeps nothing of the session in
memory, so a recording of any length costs the server the same memory. ``close`` finishes
the log (its summary and index) and builds ``scene.viser`` from it in a separate process
(``python -m lab.recording.reconstruct PATH --force``), the one writer of scenes: the
server's memory does not carry the scene's messages either. A hard-killed session leaves
``signals.mcap`` readable up to its last flushed chunk, and ``--replay`` rebuilds the rest.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from lab.deploy.sim import AlmaSim
from lab.recording.signals import TWIN_PREFIX, SignalLog
from lab.wrench import HORIZONS_S


class Recorder:
    """A recording directory: ``signals.mcap`` + ``meta.json``, then ``scene.viser``.

    ``f_scale``, ``t_scale``: the wrench arrows' lengths (m per N, m per Nm) that the
    rebuilt scene draws, stored in ``meta.json``. ``flush_every_s``: wall-clock seconds
    between chunks written to disk (what a hard kill can lose); each chunk leaves an index
    entry of a few hundred bytes in memory until the log is closed."""

    def __init__(
        self,
        path: Path,
        sim: AlmaSim,
        f_scale: float | None = None,
        t_scale: float | None = None,
        flush_every_s: float = 1.0,
    ):
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.sim = sim
        started = time.time()
        self.signals = SignalLog(self.path / "signals.mcap", flush_every_s=flush_every_s,
                                 start_unix_s=started, t0=sim.time)  # fmt: skip
        self._events_seen = len(sim.stats.events)
        self.scene_job: subprocess.Popen | None = None
        self.meta = {"arm": sim.arm, "scene": sim.scene, "policy": sim.policy_name,
                     "started": time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(started)),
                     "started_unix": started, "sim_time": sim.time,
                     "f_scale": f_scale, "t_scale": t_scale}  # fmt: skip
        self.twin: AlmaSim | None = None
        self._write_meta()

    def _write_meta(self) -> None:
        (self.path / "meta.json").write_text(json.dumps(self.meta, indent=1))

    def set_twin(self, twin: AlmaSim | None, offset_w: np.ndarray | None = None) -> None:
        """Record compare mode's second robot from now on (None: no longer), under the
        ``/twin`` topics; ``meta.json`` says its policy and where it is drawn."""
        self.twin = twin
        if twin is not None:
            off = [0.0, 0.0, 0.0] if offset_w is None else [float(v) for v in offset_w]
            self.meta["twin"] = {"policy": twin.policy_name, "offset_w": off}
            self._write_meta()

    def log(self) -> None:
        """Write the sim's current frame (state, command, target, wrenches, MPC, the plan's
        end-effector path, and the events since the last frame), then compare mode's
        second robot's under ``/twin``."""
        self._log_robot(self.sim, "")
        sim = self.sim
        for te, kind, detail in sim.stats.events[self._events_seen :]:
            self.signals.write("/event", te, kind=kind, detail=detail)
        self._events_seen = len(sim.stats.events)
        if self.twin is not None:
            self._log_robot(self.twin, TWIN_PREFIX, sim.time)

    def _log_robot(self, sim: AlmaSim, prefix: str, stamp: float | None = None) -> None:
        """One robot's channels, stamped ``stamp`` (default: its own sim time)."""
        d = sim.data
        t = sim.time if stamp is None else stamp
        st, L, b = sim.loco.state(d), sim.layout, sim.base_body
        self.signals.write(
            prefix + "/state", t, base_pos=d.xpos[b], base_quat_wxyz=d.xquat[b],
            base_lin_vel_world=st.lin_vel_w[0], base_ang_vel_base=st.ang_vel_b[0],
            q_legs=d.qpos[L.leg_q], q_arm=d.qpos[L.arm_q], qd_legs=d.qvel[L.leg_v],
            qd_arm=d.qvel[L.arm_v],
        )  # fmt: skip
        source = "manual" if sim.manual_command is not None else "mpc"
        self.signals.write(
            prefix + "/command", t, v_x=sim.command[0], v_y=sim.command[1], w_z=sim.command[2],
            source=source,
        )  # fmt: skip
        self.signals.write(
            prefix + "/target",
            t,
            ee_target_world=sim.target_w,
            asked=sim.target_asked_w,
            ee_world=sim.ee_w,
        )
        self.signals.write(prefix + "/wrench/predicted", t, horizons=list(HORIZONS_S),
                           wrench_base=sim.wrench_pred_b)  # fmt: skip
        self.signals.write(prefix + "/wrench/measured", t, wrench_base=sim.wrench_meas_b)
        self.signals.write(prefix + "/wrench/decoded", t, wrench_base=sim.wrench_decoded_b)
        ee = sim.plan.ee_w if sim.plan is not None else None
        plan = ee.tolist() if ee is not None and np.isfinite(ee).all() else []
        stats = sim.stats
        self.signals.write(prefix + "/mpc", t, solve_ms=stats.mpc_ms, status=stats.mpc_status,
                           ee_plan_world=plan)  # fmt: skip

    def close(self, wait: bool = False) -> subprocess.Popen:
        """Finish the signal log and start building ``scene.viser`` from it in another
        process (returned; ``wait`` blocks until it is written). The process's messages go
        to ``scene.log`` in the recording directory (a file, so that however much it
        writes it never blocks on a full pipe)."""
        self.signals.close()
        if self.scene_job is None:
            cmd = [sys.executable, "-m", "lab.recording.reconstruct", str(self.path), "--force"]
            with open(self.path / "scene.log", "w") as log:
                self.scene_job = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        if wait:
            self.scene_job.wait()
        return self.scene_job
