"""The viewer's live plots (viser uPlot panels) and their PNG export.

Each sample is one row ``[t, tilt, |w_xy|, |v_xy - c_xy|, MPC ms, |p_ee - p_target| (cm),
wrench predicted at t+0 (6), wrench measured (6), wrench decoded by a student (6; NaN
without one)]``. The last
``history`` samples are kept (a bounded ring); the plots show the last ``window`` seconds
of simulated time (a slider, 2-60 s), on an x axis in sim seconds.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np
import viser
import viser.uplot

from lab.app.sim import AlmaSim

WRENCH_NAMES = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")
WRENCH_COLORS = ("red", "orange", "brown", "blue", "navy", "purple")
NCOL = 24  # columns of a sample (module docstring)
W0 = 6  # the first wrench column


class LivePlots:
    """Four plots: base tilt and roll/pitch rate; velocity tracking error and MPC time; the
    end-effector's distance from its target; the wrench on the base, predicted (t+0)
    against measured and a student's decoded."""

    def __init__(self, gui: viser.GuiApi, history: int = 1200, window_s: float = 10.0) -> None:
        U = viser.uplot
        x = np.zeros(1)
        t_series = U.Series(label="t (s)")
        self.history: deque[np.ndarray] = deque(maxlen=history)
        self.window = gui.add_slider("window (sim s)", 2.0, 60.0, 1.0, window_s)
        scales: dict[str, viser.uplot.Scale] = {"x": {"time": False}}  # seconds, not dates
        axes = (U.Axis(label="sim time (s)"), U.Axis())
        self.tilt = gui.add_uplot(
            (x, x, x),
            (t_series, U.Series(label="tilt (deg)", stroke="red"),
             U.Series(label="roll/pitch rate (rad/s)", stroke="blue")),
            title="base tilt and roll/pitch rate", aspect=2.0, scales=scales, axes=axes,
        )  # fmt: skip
        self.vel = gui.add_uplot(
            (x, x, x),
            (t_series, U.Series(label="|v - v_cmd| (m/s)", stroke="green"),
             U.Series(label="MPC solve (ms)", stroke="gray")),
            title="velocity tracking error and MPC time", aspect=2.0, scales=scales, axes=axes,
        )  # fmt: skip
        self.ee = gui.add_uplot(
            (x, x),
            (t_series, U.Series(label="|p_ee - p_target| (cm)", stroke="darkgreen")),
            title="end-effector error", aspect=2.0, scales=scales, axes=axes,
        )  # fmt: skip
        pairs = list(zip(WRENCH_NAMES, WRENCH_COLORS, strict=True))
        pred = [U.Series(label=f"{n} pred", stroke=c) for n, c in pairs]
        meas = [U.Series(label=f"{n} meas", stroke=c, dash=(4.0, 4.0)) for n, c in pairs]
        dec = [U.Series(label=f"{n} decoded", stroke=c, dash=(1.0, 3.0)) for n, c in pairs]
        self.wrench = gui.add_uplot(
            (x,) * 19,
            (t_series, *pred, *meas, *dec),
            title="wrench on the base: predicted (t+0), measured, decoded",
            aspect=1.5,
            scales=scales,
            axes=axes,
        )

    def update(self, sim: AlmaSim) -> None:
        """Append the sim's current sample and redraw."""
        _, R = sim.base_frame()
        tilt = np.degrees(np.arccos(np.clip(R[2, 2], -1, 1)))
        w = sim.data.qvel[3:6]
        s = sim.loco.state(sim.data)
        verr = float(np.linalg.norm(sim.command[0:2] - s.lin_vel_b[0, 0:2]))
        dec = sim.wrench_decoded_b if sim.wrench_decoded_b is not None else np.full(6, np.nan)
        self.history.append(
            np.concatenate([[sim.time, tilt, np.linalg.norm(w[0:2]), verr, sim.stats.mpc_ms,
                             100.0 * sim.ee_error_m], sim.wrench_pred_b[0], sim.wrench_meas_b, dec])
        )  # fmt: skip
        h = self.shown()
        t = h[:, 0]
        self.tilt.data = (t, h[:, 1], h[:, 2])
        self.vel.data = (t, h[:, 3], h[:, 4])
        self.ee.data = (t, h[:, 5])
        self.wrench.data = (t, *[h[:, W0 + k] for k in range(18)])

    def shown(self) -> np.ndarray:
        """The samples of the last ``window`` sim seconds (rows as in the module docstring;
        a reset that sends the clock back starts the window again)."""
        h = np.array(self.history)
        if h.size == 0:
            return h.reshape(0, NCOL)
        t = h[:, 0]
        back = np.flatnonzero(np.diff(t) < 0)  # the sim clock restarted here
        start = back[-1] + 1 if back.size else 0
        keep = np.flatnonzero(t[start:] >= t[-1] - float(self.window.value)) + start
        return h[keep]

    def export(self, out: Path) -> Path:
        """The plots' history as one PNG at ``out``; ValueError when nothing is plotted."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        h = self.shown()
        if h.size == 0:
            raise ValueError("nothing to export yet")
        fig, ax = plt.subplots(4, 1, figsize=(8, 11), sharex=True)
        ax[0].plot(h[:, 0], h[:, 1], label="tilt (deg)")
        ax[0].plot(h[:, 0], h[:, 2], label="roll/pitch rate (rad/s)")
        ax[1].plot(h[:, 0], h[:, 3], label="|v - v_cmd| (m/s)")
        ax[1].plot(h[:, 0], h[:, 4], label="MPC solve (ms)")
        ax[2].plot(h[:, 0], h[:, 5], label="|p_ee - p_target| (cm)")
        for k, n in enumerate(WRENCH_NAMES[:3]):
            ax[3].plot(h[:, 0], h[:, W0 + k], label=f"{n} predicted")
            ax[3].plot(h[:, 0], h[:, W0 + 6 + k], "--", label=f"{n} measured")
            if np.isfinite(h[:, W0 + 12 + k]).any():
                ax[3].plot(h[:, 0], h[:, W0 + 12 + k], ":", label=f"{n} decoded")
        for a in ax:
            a.legend(fontsize=7)
        ax[3].set_xlabel("sim time (s)")
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=100)
        plt.close(fig)
        return out
