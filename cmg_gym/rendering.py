"""Frames of CMGSlew-v0: body axes against the target axes, gimbal dials, and the
singularity measure over time. Matplotlib with the Agg canvas, so it works
headless; ``human`` mode opens a window only when a display exists."""

from __future__ import annotations

import math
import os

import numpy as np

from cmg_gym import layout as L
from cmg_gym.config import SlewConfig
from cmg_gym.physics import dcm

_AXIS_COLORS = ("tab:red", "tab:green", "tab:blue")


class Renderer:
    """Draws one frame per call; keeps the singularity-measure history of the episode."""

    def __init__(self, config: SlewConfig, human: bool = False, size: tuple[int, int] = (640, 360)):
        import matplotlib

        self._human = human and bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
        if not self._human:
            matplotlib.use("Agg", force=False)
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.config = config
        dpi = 80
        if self._human:
            import matplotlib.pyplot as plt

            self._plt = plt
            self.fig = plt.figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
        else:
            self.fig = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
            FigureCanvasAgg(self.fig)
        grid = self.fig.add_gridspec(2, 5)
        self.ax3d = self.fig.add_subplot(grid[:, :2], projection="3d")
        self.dials = [self.fig.add_subplot(grid[0, 2 + i], projection="polar") for i in range(3)]
        self.dial4 = self.fig.add_subplot(grid[1, 2], projection="polar")
        self.axm = self.fig.add_subplot(grid[1, 3:])
        self.fig.subplots_adjust(
            left=0.02, right=0.98, top=0.9, bottom=0.12, wspace=0.5, hspace=0.6
        )
        self._times: list[float] = []
        self._measures: list[float] = []

    def draw(self, row: np.ndarray, q_target: np.ndarray, time: float) -> np.ndarray:
        if time == 0.0 or (self._times and time < self._times[-1]):
            self._times, self._measures = [], []
        self._times.append(time)
        self._measures.append(float(row[L.MEASURE]))

        ax = self.ax3d
        ax.cla()
        body = dcm(row[L.Q]).T  # columns: body axes in inertial components
        target = dcm(q_target).T
        for k in range(3):
            ax.quiver(0, 0, 0, *body[:, k], color=_AXIS_COLORS[k], linewidth=2)
            ax.quiver(0, 0, 0, *target[:, k], color=_AXIS_COLORS[k], linestyle="--", alpha=0.5)
        ax.set_xlim(-1, 1)
        ax.set_ylim(-1, 1)
        ax.set_zlim(-1, 1)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_zticks([])
        ax.set_xlabel("x", fontsize=7, labelpad=-12)
        ax.set_ylabel("y", fontsize=7, labelpad=-12)
        ax.set_zlabel("z (inertial)", fontsize=7, labelpad=-12)
        err = math.degrees(row[L.ERR_ANGLE])
        ax.set_title(
            f"t = {time:6.1f} s   error {err:6.2f} deg\nbody (solid) vs target (dashed)", fontsize=8
        )

        sigma = row[L.SIGMA]
        for i, dial in enumerate([*self.dials, self.dial4]):
            dial.cla()
            dial.plot([0, sigma[i]], [0, 1], color="k", linewidth=2)
            dial.set_yticks([])
            dial.set_xticks(np.radians([0, 90, 180, 270]))
            dial.set_xticklabels([])
            dial.set_title(f"gimbal {i + 1}: {math.degrees(sigma[i]):.0f} deg", fontsize=7)

        axm = self.axm
        axm.cla()
        axm.plot(self._times, self._measures, color="tab:purple")
        axm.plot(self._times[-1:], self._measures[-1:], "o", color="tab:purple", markersize=3)
        axm.axhline(self.config.singularity_threshold, color="gray", linestyle=":", linewidth=1)
        axm.set_xlim(0, self.config.horizon)
        axm.set_ylim(0, 1.2 * max(1.0, max(self._measures)))
        axm.set_xlabel("time (s)", fontsize=7)
        axm.set_ylabel("det(Cn Cn^T)", fontsize=7)
        axm.tick_params(labelsize=6)
        axm.set_title(f"singularity measure {self._measures[-1]:.3f}", fontsize=8)

        self.fig.canvas.draw()
        frame = np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()
        if self._human:
            self._plt.pause(1.0 / 60.0)
        return frame

    def close(self) -> None:
        if self._human:
            self._plt.close(self.fig)
