"""The viewer's live plots (viser uPlot panels) and their PNG export.

Each sample is one row ``[t, tilt, |w_xy|, |v_xy - c_xy|, MPC ms, |p_ee - p_target| (cm),
wrench predicted at t+0 (6), wrench measured (6), wrench decoded by a student (6; NaN
without one), and compare mode's second robot's tilt, |w_xy|, |v_xy - c_xy| and
|p_ee - p_target| (cm) (4; NaN without one)]``. The base and end-effector plots draw the
second robot's series dashed, in the same colours. The last
``history`` samples are kept (a bounded ring); the plots show the last ``window`` seconds
of simulated time (a slider, 2-60 s), on an x axis of sim seconds before the newest
sample (0 = now).
"""

from __future__ import annotations

from collections import deque
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import viser
import viser.uplot

from lab.deploy.sim import AlmaSim

WRENCH_NAMES = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")
WRENCH_COLORS = ("red", "orange", "brown", "blue", "navy", "purple")
NCOL = 28  # columns of a sample (module docstring)
W0 = 6  # the first wrench column
B0 = 24  # the first column of compare mode's second robot
DASH_B = (6.0, 3.0)  # the second robot's series


def _figures(sim: AlmaSim) -> list[float]:
    """A robot's tilt (deg), |w_xy| (rad/s), |v_xy - c_xy| (m/s), EE error (cm)."""
    _, R = sim.base_frame()
    tilt = float(np.degrees(np.arccos(np.clip(R[2, 2], -1, 1))))
    w = sim.data.qvel[3:6]
    s = sim.loco.state(sim.data)
    verr = float(np.linalg.norm(sim.command[0:2] - s.lin_vel_b[0, 0:2]))
    return [tilt, float(np.linalg.norm(w[0:2])), verr, 100.0 * sim.ee_error_m]


# The plots: title, aspect, series (column, label, colour, dash, what it needs: None, or
# "twin" (compare mode's second robot) or "decoded" (a student's decoded wrench)).
Spec = tuple[int, str, str, tuple[float, float] | None, str | None]
PLOTS: dict[str, tuple[str, float, list[Spec]]] = {
    "tilt": ("base tilt and roll/pitch rate", 2.0, [
        (1, "tilt (deg)", "red", None, None),
        (2, "roll/pitch rate (rad/s)", "blue", None, None),
        (B0, "B tilt (deg)", "red", DASH_B, "twin"),
        (B0 + 1, "B roll/pitch rate (rad/s)", "blue", DASH_B, "twin"),
    ]),
    "vel": ("velocity tracking error and MPC time", 2.0, [
        (3, "|v - v_cmd| (m/s)", "green", None, None),
        (4, "MPC solve (ms)", "gray", None, None),
        (B0 + 2, "B |v - v_cmd| (m/s)", "green", DASH_B, "twin"),
    ]),
    "ee": ("end-effector error", 2.0, [
        (5, "|p_ee - p_target| (cm)", "darkgreen", None, None),
        (B0 + 3, "B |p_ee - p_target| (cm)", "darkgreen", DASH_B, "twin"),
    ]),
    "wrench": ("wrench on the base: predicted (t+0), measured, decoded", 1.5, [
        *[(W0 + k, f"{n} pred", c, None, None)
          for k, (n, c) in enumerate(zip(WRENCH_NAMES, WRENCH_COLORS, strict=True))],
        *[(W0 + 6 + k, f"{n} meas", c, (4.0, 4.0), None)
          for k, (n, c) in enumerate(zip(WRENCH_NAMES, WRENCH_COLORS, strict=True))],
        *[(W0 + 12 + k, f"{n} decoded", c, (1.0, 3.0), "decoded")
          for k, (n, c) in enumerate(zip(WRENCH_NAMES, WRENCH_COLORS, strict=True))],
    ]),
}  # fmt: skip


class LivePlots:
    """Four plots: base tilt and roll/pitch rate; velocity tracking error and MPC time; the
    end-effector's distance from its target; the wrench on the base, predicted (t+0)
    against measured and a student's decoded.

    A plot carries only the series that have data: uPlot draws nothing at all (no axis,
    no series) once any value it is given is NaN. So the series of compare mode's second
    robot and of a decoded wrench are added when there is one (the plots are rebuilt in
    place, in the same order, when that changes), and the plots show only the samples in
    which every series they carry is finite."""

    def __init__(
        self, gui: viser.GuiApi, container=None, history: int = 1200, window_s: float = 10.0
    ) -> None:
        self.gui, self.container = gui, container
        self.history: deque[np.ndarray] = deque(maxlen=history)
        self.window = gui.add_slider("window (sim s)", 2.0, 60.0, 1.0, window_s)
        self.handles: dict[str, viser.GuiUplotHandle] = {}
        self.layout: frozenset[str] = frozenset()  # what the series may need: twin, decoded
        self._build(self.layout, enter=False)  # the caller has the container entered

    def columns(self, name: str, layout: frozenset[str] | None = None) -> list[Spec]:
        """The series plot ``name`` carries under ``layout`` (default: the current)."""
        have = self.layout if layout is None else layout
        return [c for c in PLOTS[name][2] if c[4] is None or c[4] in have]

    def _build(self, layout: frozenset[str], enter: bool = True) -> None:
        U = viser.uplot
        w = float(self.window.value)
        scales: dict[str, viser.uplot.Scale] = {"x": {"time": False, "range": (-w, 0.0)}}
        axes = (U.Axis(label="sim time before now (s)"), U.Axis())
        for name, (title, aspect, _) in PLOTS.items():
            cols = self.columns(name, layout)
            old = self.handles.pop(name, None)
            order = None if old is None else old.order
            if old is not None:
                old.remove()
            series = [U.Series(label="t (s)")] + [
                U.Series(label=label, stroke=c) if dash is None
                else U.Series(label=label, stroke=c, dash=dash)
                for _, label, c, dash, _ in cols
            ]  # fmt: skip
            # x is the sim time before the newest sample, on the fixed range [-window, 0]:
            # the browser never rescales x. (viser 1.1.1's client rescales an auto x axis
            # relative to the span it last applied; a chart rebuilt while its tab is hidden
            # keeps uPlot's [0, 1] from then on and shows a sliver of the window, or
            # nothing.) Until two samples arrive it shows this flat placeholder.
            x, y = np.array([-w, 0.0]), np.zeros(2)
            with self.container if enter and self.container is not None else nullcontext():
                self.handles[name] = self.gui.add_uplot(
                    (x,) + (y,) * len(cols), tuple(series), title=title, aspect=aspect,
                    scales=scales, axes=axes, order=order,
                )  # fmt: skip
        self.layout, self._window = layout, w

    def update(self, sim: AlmaSim, twin: AlmaSim | None = None) -> None:
        """Append the current sample of ``sim`` (and compare mode's ``twin``) and redraw."""
        tilt, rate, verr, ee = _figures(sim)
        dec = sim.wrench_decoded_b if sim.wrench_decoded_b is not None else np.full(6, np.nan)
        b = _figures(twin) if twin is not None else [np.nan] * 4
        self.history.append(
            np.concatenate([[sim.time, tilt, rate, verr, sim.stats.mpc_ms, ee],
                            sim.wrench_pred_b[0], sim.wrench_meas_b, dec, b])
        )  # fmt: skip
        layout = frozenset(
            k for k, on in (("twin", twin is not None), ("decoded", bool(np.isfinite(dec).all())))
            if on
        )  # fmt: skip
        if layout != self.layout or float(self.window.value) != self._window:
            self._build(layout)
        h = self.shown()
        t = h[:, 0]
        if t.size < 2 or t[-1] <= t[0]:
            return  # no x span yet: the placeholder stays (``_build``)
        for name, handle in self.handles.items():
            handle.data = (t - t[-1], *[h[:, c[0]] for c in self.columns(name)])

    def shown(self) -> np.ndarray:
        """The samples of the last ``window`` sim seconds in which every plotted series is
        finite (rows as in the module docstring; a reset that sends the clock back starts
        the window again)."""
        h = np.array(self.history)
        if h.size == 0:
            return h.reshape(0, NCOL)
        t = h[:, 0]
        back = np.flatnonzero(np.diff(t) < 0)  # the sim clock restarted here
        start = back[-1] + 1 if back.size else 0
        keep = np.flatnonzero(t[start:] >= t[-1] - float(self.window.value)) + start
        h = h[keep]
        if hasattr(self, "handles"):
            cols = sorted({c[0] for name in PLOTS for c in self.columns(name)})
            h = h[np.isfinite(h[:, cols]).all(axis=1)]
        return h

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
        if np.isfinite(h[:, B0]).any():
            ax[0].plot(h[:, 0], h[:, B0], "--", label="B tilt (deg)")
            ax[1].plot(h[:, 0], h[:, B0 + 2], "--", label="B |v - v_cmd| (m/s)")
            ax[2].plot(h[:, 0], h[:, B0 + 3], "--", label="B |p_ee - p_target| (cm)")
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
