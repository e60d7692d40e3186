"""Matplotlib rendering of the world (``render_mode="rgb_array"`` needs no display)."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection
from matplotlib.figure import Figure

#: rgb_array frames are FRAME_SIZE x FRAME_SIZE x 3 uint8.
FRAME_SIZE = 480
_DPI = 80


def agent_colors(n: int) -> np.ndarray:
    """(n, 4) RGBA colours, one per agent, shared by every plot."""
    cmap = colormaps["tab20" if n > 10 else "tab10"]
    return np.array([cmap(i % cmap.N) for i in range(n)])


class Renderer:
    """Draws agents (coloured discs), goals (crosses) and obstacles (grey discs)."""

    def __init__(self, scenario, human: bool = False, fps: int = 20) -> None:
        self.human = human
        self.fps = fps
        size = FRAME_SIZE / _DPI
        if human:
            self.fig = plt.figure(figsize=(size, size), dpi=_DPI)
        else:
            self.fig = Figure(figsize=(size, size), dpi=_DPI)
            FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0.08, 0.08, 0.88, 0.88))
        pts = np.vstack([scenario.starts, scenario.goals,
                         scenario.obstacle_starts.reshape(-1, 2)])  # fmt: skip
        lo, hi = pts.min(axis=0) - 1.0, pts.max(axis=0) + 1.0
        span = max(hi - lo)
        mid = (lo + hi) / 2
        self.ax.set_xlim(mid[0] - span / 2, mid[0] + span / 2)
        self.ax.set_ylim(mid[1] - span / 2, mid[1] + span / 2)
        self.ax.set_aspect("equal")
        self.ax.set_xlabel("x [m]")
        self.ax.set_ylabel("y [m]")
        n = scenario.n_agents
        colors = agent_colors(n)
        self.ax.scatter(scenario.goals[:, 0], scenario.goals[:, 1], marker="x", c=colors, s=30)
        d = 2 * scenario.radii
        self.agents = EllipseCollection(d, d, np.zeros(n), units="xy", offsets=scenario.starts,
                                        offset_transform=self.ax.transData, facecolors=colors)  # fmt: skip
        self.ax.add_collection(self.agents)
        m = scenario.n_obstacles
        self.obstacles = None
        if m:
            do = 2 * scenario.obstacle_radii
            self.obstacles = EllipseCollection(do, do, np.zeros(m), units="xy",
                                               offsets=scenario.obstacle_starts,
                                               offset_transform=self.ax.transData,
                                               facecolors="0.5")  # fmt: skip
            self.ax.add_collection(self.obstacles)
        self.title = self.ax.set_title("")
        self._name = scenario.name

    def draw(self, world, time: float) -> np.ndarray:
        """Update to the world's state; return the frame, (FRAME_SIZE, FRAME_SIZE, 3) uint8."""
        self.agents.set_offsets(world.x[:, :2])
        if self.obstacles is not None:
            self.obstacles.set_offsets(world.obstacle_pos)
        self.title.set_text(f"{self._name}   t = {time:5.2f} s")
        self.fig.canvas.draw()
        frame = np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()
        if self.human:
            plt.pause(1.0 / self.fps)
        return frame

    def close(self) -> None:
        if self.human:
            plt.close(self.fig)
