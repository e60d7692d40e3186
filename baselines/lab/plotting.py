"""Result figures from an :class:`~vo_env.recording.EpisodeLog` (no display needed).

Every trajectory function takes ``log = EpisodeLog.arrays()`` (see :mod:`vo_env.recording`),
writes one file to ``path`` (parent folders are created) and returns the path as a
:class:`~pathlib.Path`:

* :func:`plot_trajectories` - 2-D paths with references, discs, goals (the paper's Fig. 5(a)).
* :func:`plot_trajectories_3d` - x-y-time lines (Fig. 5(b)).
* :func:`plot_pairwise_distances` - centre distance (or clearance) of every pair over time
  (Fig. 6); the series come from the pure helper :func:`pairwise_series`.
* :func:`animate` - a GIF of the episode.
* :func:`plot_closest_approach` - the scene at the moment of closest approach.
* :func:`plot_lines` - a generic line / error-bar plot for result figures.
* :func:`plot_tradeoff` - one point per policy: collision rate against goal rate, cost as size.

Figures are :class:`matplotlib.figure.Figure` objects on an Agg canvas, never registered with
pyplot, so nothing stays open and no display is used. Colours come from
:func:`vo_env.rendering.agent_colors` so that every plot of the same episode agrees.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from vo_env.rendering import agent_colors

PathLike = str | os.PathLike
Log = Mapping[str, np.ndarray]

#: Style of each marker kind, in order of appearance: (colour, marker).
_MARKER_STYLES = [("#ff0000", "o"), ("#ff00ff", "s"), ("#000000", "^"), ("#00c000", "D")]
_OBSTACLE_COLOR = "0.45"


# ----------------------------------------------------------------------------- shared helpers
def _figure(
    size: tuple[float, float] = (6.0, 6.0),
    dpi: int = 100,
    projection: str | None = None,
    layout: str | None = "constrained",
) -> tuple[Figure, Axes]:
    """A pyplot-free figure on an Agg canvas with one axes."""
    fig = Figure(figsize=size, dpi=dpi, layout=layout)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection=projection)
    return fig, ax


def _save(fig: Figure, path: PathLike, **savefig_kw) -> Path:
    """Write ``fig`` to ``path`` (creating its folder) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, **savefig_kw)
    return path


def _dt(log: Log) -> float:
    """Sampling time in s (1 if the log has a single state)."""
    t = np.asarray(log["times"])
    return float(t[1] - t[0]) if len(t) > 1 else 1.0


def _every_second(log: Log, period: float = 1.0) -> np.ndarray:
    """State indices spaced ``period`` s apart, excluding the first and last state."""
    n_states = len(log["times"])
    step = max(1, round(period / _dt(log)))
    return np.arange(step, n_states - 1, step)


def world_limits(log: Log, pad: float = 0.3) -> tuple[tuple[float, float], tuple[float, float]]:
    """Square (xlim, ylim) in m covering all paths, references, goals and obstacles."""
    pts = [
        np.asarray(log[k]).reshape(-1, 2) for k in ("positions", "references", "goals", "obstacle_positions")
    ]
    pts = np.vstack(pts)
    pts = pts[np.isfinite(pts).all(axis=1)]
    r = max(np.max(log["radii"], initial=0.0), np.max(log["obstacle_radii"], initial=0.0))
    lo, hi = pts.min(axis=0) - r - pad, pts.max(axis=0) + r + pad
    half = max(hi - lo) / 2
    mid = (lo + hi) / 2
    return (mid[0] - half, mid[0] + half), (mid[1] - half, mid[1] + half)


def _world_axes(ax: Axes, log: Log) -> None:
    """Equal-aspect square limits and metre labels, shared by the 2-D plot and the GIF."""
    xlim, ylim = world_limits(log)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def _discs(ax: Axes, centres: np.ndarray, radii: np.ndarray, **kw) -> EllipseCollection:
    """Discs of true radius (m, data units) at ``centres`` (k, 2)."""
    d = 2 * np.asarray(radii, float)
    coll = EllipseCollection(
        d, d, np.zeros(len(d)), units="xy", offsets=np.asarray(centres), offset_transform=ax.transData, **kw
    )
    ax.add_collection(coll)
    return coll


def marker_points(log: Log) -> dict[str, np.ndarray]:
    """Per-step markers: legend label -> (k, 2) int array of (step, agent) where it is True.

    ``marker_shield_intervened`` becomes ``"shield intervened"``. Step ``s`` refers to the
    action ``actions[s]`` taken at state ``positions[s]``, where the point is drawn.
    """
    n_states = len(log["times"])
    out = {}
    for key in sorted(k for k in log if k.startswith("marker_")):
        m = np.asarray(log[key], bool)[:n_states]
        out[key[len("marker_") :].replace("_", " ")] = np.argwhere(m)
    return out


# ----------------------------------------------------------------------------- trajectories
def plot_trajectories(log: Log, path: PathLike, title: str | None = None) -> Path:
    """2-D trajectories (paper Fig. 5(a)).

    Solid lines: true paths per agent; dotted: references; ``o`` starts, ``x`` goals; discs
    of the true radius at start (light) and end (solid) and faintly every ~1 s; obstacles in
    grey; ``marker_*`` arrays as coloured dots at the (step, agent) states.
    """
    pos, ref = np.asarray(log["positions"]), np.asarray(log["references"])
    goals, radii = np.asarray(log["goals"]), np.asarray(log["radii"])
    obs, obs_r = np.asarray(log["obstacle_positions"]), np.asarray(log["obstacle_radii"])
    n, m = pos.shape[1], obs.shape[1]
    colors = agent_colors(n)
    fig, ax = _figure()
    _world_axes(ax, log)

    ticks = _every_second(log)
    if len(ticks):
        _discs(
            ax,
            pos[ticks].reshape(-1, 2),
            np.tile(radii, len(ticks)),
            facecolors="none",
            edgecolors=np.tile(colors, (len(ticks), 1)),
            linewidths=0.5,
            alpha=0.25,
        )
    _discs(ax, pos[0], radii, facecolors=colors, edgecolors=colors, alpha=0.25)
    _discs(ax, pos[-1], radii, facecolors=colors, edgecolors="k", linewidths=0.5, alpha=0.8)
    for i in range(n):
        ax.plot(ref[:, i, 0], ref[:, i, 1], ":", color=colors[i], lw=1.0)
        ax.plot(pos[:, i, 0], pos[:, i, 1], "-", color=colors[i], lw=1.5)
    ax.scatter(pos[0, :, 0], pos[0, :, 1], marker="o", s=18, c=colors, edgecolors="k", zorder=3)
    ax.scatter(goals[:, 0], goals[:, 1], marker="x", s=40, c=colors, zorder=3)

    handles = [
        Line2D([], [], color="k", lw=1.5, label="trajectory"),
        Line2D([], [], color="k", ls=":", label="reference"),
        Line2D([], [], color="k", marker="o", ls="", mfc="none", label="start"),
        Line2D([], [], color="k", marker="x", ls="", label="goal"),
    ]
    if m:
        for j in range(m):
            ax.plot(obs[:, j, 0], obs[:, j, 1], "-", color=_OBSTACLE_COLOR, lw=1.0)
        _discs(ax, obs[0], obs_r, facecolors=_OBSTACLE_COLOR, alpha=0.25)
        _discs(ax, obs[-1], obs_r, facecolors=_OBSTACLE_COLOR, alpha=0.7)
        handles.append(Line2D([], [], color=_OBSTACLE_COLOR, marker="o", label="obstacle"))
    for (label, pts), (c, mk) in zip(marker_points(log).items(), _MARKER_STYLES, strict=False):
        if len(pts):
            xy = pos[pts[:, 0], pts[:, 1]]
            ax.scatter(xy[:, 0], xy[:, 1], s=10, c=c, marker=mk, zorder=4, linewidths=0)
        handles.append(Line2D([], [], color=c, marker=mk, ls="", label=f"{label} ({len(pts)})"))
    ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.8)
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)
    return _save(fig, path)


def plot_trajectories_3d(log: Log, path: PathLike, title: str | None = None) -> Path:
    """x-y-time lines per agent (paper Fig. 5(b)), with disc outlines every ~1 s.

    Obstacles are grey lines; ``marker_*`` points are drawn at their (x, y, t).
    """
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    pos, t = np.asarray(log["positions"]), np.asarray(log["times"])
    radii = np.asarray(log["radii"])
    obs = np.asarray(log["obstacle_positions"])
    n = pos.shape[1]
    colors = agent_colors(n)
    fig, ax = _figure((7.0, 6.0), projection="3d", layout=None)
    xlim, ylim = world_limits(log)

    for i in range(n):
        ax.plot(pos[:, i, 0], pos[:, i, 1], t, color=colors[i], lw=1.5)
    for j in range(obs.shape[1]):
        ax.plot(obs[:, j, 0], obs[:, j, 1], t, color=_OBSTACLE_COLOR, lw=1.0)
    ax.scatter(pos[0, :, 0], pos[0, :, 1], t[0], marker="o", c=colors, s=15, depthshade=False)
    ax.scatter(log["goals"][:, 0], log["goals"][:, 1], t[-1], marker="x", c=colors, s=30, depthshade=False)

    ticks = np.concatenate([[0], _every_second(log), [len(t) - 1]])
    phi = np.linspace(0, 2 * np.pi, 25)
    ring = np.stack([np.cos(phi), np.sin(phi)], axis=-1)  # (25, 2)
    xy = pos[ticks][:, :, None, :] + radii[None, :, None, None] * ring  # (k, n, 25, 2)
    z = np.broadcast_to(t[ticks][:, None, None, None], (*xy.shape[:3], 1))
    rings = np.concatenate([xy, z], axis=-1).reshape(-1, len(phi), 3)
    ring_colors = np.tile(colors, (len(ticks), 1))
    ax.add_collection3d(Line3DCollection(rings, colors=ring_colors, linewidths=0.6, alpha=0.5))
    for (label, pts), (c, mk) in zip(marker_points(log).items(), _MARKER_STYLES, strict=False):
        if len(pts):
            p = pos[pts[:, 0], pts[:, 1]]
            ax.scatter(p[:, 0], p[:, 1], t[pts[:, 0]], c=c, marker=mk, s=6, label=label, depthshade=False)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_zlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("time [s]")
    ax.view_init(elev=22, azim=-60)
    if marker_points(log):
        ax.legend(loc="upper left", fontsize=7)
    if title:
        ax.set_title(title)
    return _save(fig, path, bbox_inches="tight", pad_inches=0.3)


# ----------------------------------------------------------------------------- distances
@dataclass(frozen=True)
class PairwiseSeries:
    """Distances of every agent-agent and agent-obstacle pair over time.

    ``values`` (P, T+1) m is the centre distance if all radii are equal (``kind ==
    "distance"``, ``threshold`` = 2r) and the clearance d - r_i - r_j otherwise (``kind ==
    "clearance"``, ``threshold`` = 0). ``labels`` (P,) name the pairs (``"a0-a3"``,
    ``"a1-o0"``); ``is_obstacle`` (P,) marks agent-obstacle pairs.
    """

    times: np.ndarray
    values: np.ndarray
    labels: list[str]
    is_obstacle: np.ndarray
    kind: str
    threshold: float

    @property
    def min_value(self) -> float:
        """Smallest plotted value in m (NaN if there are no pairs)."""
        return float(np.nanmin(self.values)) if self.values.size else float("nan")

    @property
    def argmin(self) -> tuple[int, int]:
        """(pair index, state index) of :attr:`min_value`."""
        p, k = np.unravel_index(np.nanargmin(self.values), self.values.shape)
        return int(p), int(k)


def pairwise_series(log: Log) -> PairwiseSeries:
    """The pair distances plotted by :func:`plot_pairwise_distances` (pure, no plotting)."""
    pos, obs = np.asarray(log["positions"], float), np.asarray(log["obstacle_positions"], float)
    radii, obs_r = np.asarray(log["radii"], float), np.asarray(log["obstacle_radii"], float)
    n, m = pos.shape[1], obs.shape[1]
    i, j = np.triu_indices(n, 1)
    d_aa = np.linalg.norm(pos[:, i] - pos[:, j], axis=-1)  # (T+1, n(n-1)/2)
    d_ao = np.linalg.norm(pos[:, :, None] - obs[:, None], axis=-1).reshape(len(pos), n * m)
    ia, jo = np.repeat(np.arange(n), m), np.tile(np.arange(m), n)
    d = np.concatenate([d_aa, d_ao], axis=1).T  # (P, T+1)
    rsum = np.concatenate([radii[i] + radii[j], radii[ia] + obs_r[jo]])
    labels = [f"a{a}-a{b}" for a, b in zip(i, j, strict=True)]
    labels += [f"a{a}-o{b}" for a, b in zip(ia, jo, strict=True)]
    is_obstacle = np.r_[np.zeros(len(i), bool), np.ones(len(ia), bool)]
    all_r = np.concatenate([radii, obs_r])
    if len(all_r) and np.allclose(all_r, all_r[0]):
        return PairwiseSeries(
            np.asarray(log["times"]), d, labels, is_obstacle, "distance", float(2 * all_r[0])
        )
    return PairwiseSeries(np.asarray(log["times"]), d - rsum[:, None], labels, is_obstacle, "clearance", 0.0)


def plot_closest_approach(log: Log, path: PathLike, title: str | None = None) -> Path:
    """The scene at the moment of closest approach: paths so far, every disc at that instant.

    The closest pair (:func:`pairwise_series`) is outlined in red and joined by a line labelled
    with its centre distance and clearance; goals are crosses, obstacles grey.
    """
    s = pairwise_series(log)
    pos = np.asarray(log["positions"], float)
    obs = np.asarray(log["obstacle_positions"], float)
    radii, obs_r = np.asarray(log["radii"], float), np.asarray(log["obstacle_radii"], float)
    n = pos.shape[1]
    colors = agent_colors(n)
    fig, ax = _figure()
    _world_axes(ax, log)
    if not s.values.size:
        return _save(fig, path)
    pair, k = s.argmin
    a, b = s.labels[pair].split("-")
    ia = int(a[1:])
    pb = obs[k, int(b[1:])] if b[0] == "o" else pos[k, int(b[1:])]
    rb = obs_r[int(b[1:])] if b[0] == "o" else radii[int(b[1:])]
    for i in range(n):
        ax.plot(pos[: k + 1, i, 0], pos[: k + 1, i, 1], "-", color=colors[i], lw=1.0, alpha=0.7)
    for j in range(obs.shape[1]):
        ax.plot(obs[: k + 1, j, 0], obs[: k + 1, j, 1], "-", color=_OBSTACLE_COLOR, lw=0.8)
    _discs(ax, pos[k], radii, facecolors=colors, edgecolors="k", linewidths=0.4, alpha=0.6)
    if obs.shape[1]:
        _discs(ax, obs[k], obs_r, facecolors=_OBSTACLE_COLOR, alpha=0.6)
    ax.scatter(log["goals"][:, 0], log["goals"][:, 1], marker="x", s=30, c=colors, zorder=3)
    _discs(ax, np.vstack([pos[k, ia], pb]), np.array([radii[ia], rb]), facecolors="none",
           edgecolors="r", linewidths=1.5)  # fmt: skip
    d = float(np.hypot(*(pos[k, ia] - pb)))
    ax.plot([pos[k, ia, 0], pb[0]], [pos[k, ia, 1], pb[1]], "r-", lw=1.0)
    ax.annotate(f"{s.labels[pair]}: d = {d:.3f} m, clearance {d - radii[ia] - rb:+.3f} m\nt = "
                f"{float(np.asarray(log['times'])[k]):.2f} s", xy=(0.02, 0.02), xycoords="axes fraction",
                fontsize=8, color="r", va="bottom")  # fmt: skip
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title, fontsize=9)
    return _save(fig, path)


def plot_pairwise_distances(log: Log, path: PathLike, title: str | None = None) -> Path:
    """Distance of every pair over time (paper Fig. 6), minimum over pairs in bold.

    Uniform radii: centre distance with a dashed line at 2r. Mixed radii: clearance
    d - r_i - r_j with a dashed line at 0 (see :func:`pairwise_series`). The overall minimum
    is marked and annotated.
    """
    s = pairwise_series(log)
    colors = agent_colors(np.asarray(log["positions"]).shape[1])
    fig, ax = _figure((7.0, 4.0))
    for p, label in enumerate(s.labels):
        c = _OBSTACLE_COLOR if s.is_obstacle[p] else colors[int(label.split("-")[0][1:])]
        ax.plot(s.times, s.values[p], color=c, lw=0.6, alpha=0.6)
    line_label = f"2r = {s.threshold:.3g} m" if s.kind == "distance" else "contact (clearance 0)"
    ax.axhline(s.threshold, color="r", ls="--", lw=1.2, label=line_label)
    if s.values.size:
        ax.plot(s.times, np.nanmin(s.values, axis=0), color="k", lw=2.0, label="minimum over pairs")
        p, k = s.argmin
        ax.plot(s.times[k], s.min_value, "o", color="k", mfc="yellow", ms=7, zorder=5)
        left = k > 0.7 * (len(s.times) - 1)  # keep the label inside the axes
        ax.annotate(
            f"min {s.min_value:.3f} m\n({s.labels[p]}, t = {s.times[k]:.2f} s)",
            (s.times[k], s.min_value),
            xytext=(-12 if left else 12, 18),
            textcoords="offset points",
            ha="right" if left else "left",
            fontsize=8,
            arrowprops={"arrowstyle": "->", "lw": 0.8},
            bbox={"boxstyle": "round", "fc": "w", "alpha": 0.8},
        )
    else:
        ax.text(0.5, 0.5, "no pairs", transform=ax.transAxes, ha="center")
    if s.values.size:  # keep the dashed line off the bottom edge
        lo, hi = min(0.0, s.min_value, s.threshold), float(np.nanmax(s.values))
        ax.set_ylim(lo - 0.03 * (hi - lo), None)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(
        "centre distance [m]" if s.kind == "distance" else "clearance d - r_i - r_j [m] (mixed radii)"
    )
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)
    return _save(fig, path)


# ----------------------------------------------------------------------------- animation
def frame_indices(n_states: int, max_frames: int) -> np.ndarray:
    """At most ``max_frames`` state indices spread evenly over 0 .. n_states-1 (both kept)."""
    k = max(1, min(int(max_frames), n_states))
    return np.unique(np.round(np.linspace(0, n_states - 1, k)).astype(int))


def animate(
    log: Log,
    path: PathLike,
    fps: int = 20,
    max_frames: int = 200,
    trail: bool = True,
    trail_seconds: float = 1.0,
    size_px: int = 360,
) -> Path:
    """Write a looping GIF of the episode: agent discs with fading trails, goals, obstacles.

    Frames are :func:`frame_indices` (at most ``max_frames``), shown at ``fps`` frames/s;
    frames are ``size_px`` x ``size_px`` pixels. One figure is reused for every frame.
    """
    pos, t = np.asarray(log["positions"]), np.asarray(log["times"])
    obs = np.asarray(log["obstacle_positions"])
    n = pos.shape[1]
    colors = agent_colors(n)
    dpi = 80
    fig = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.15, 0.11, 0.8, 0.8))
    _world_axes(ax, log)
    ax.tick_params(labelsize=7)
    ax.xaxis.label.set_size(8)
    ax.yaxis.label.set_size(8)
    ax.scatter(log["goals"][:, 0], log["goals"][:, 1], marker="x", c=colors, s=25)
    agents = _discs(ax, pos[0], log["radii"], facecolors=colors, edgecolors="k", linewidths=0.4)
    obstacles = (
        _discs(ax, obs[0], log["obstacle_radii"], facecolors=_OBSTACLE_COLOR) if obs.shape[1] else None
    )
    trails = ax.add_collection(LineCollection([], linewidths=1.5)) if trail else None
    title = ax.set_title("", fontsize=9)
    moving = [a for a in (trails, obstacles, agents, title) if a is not None]
    for a in moving:
        a.set_animated(True)  # left out of the static background, blitted per frame
    fig.canvas.draw()
    background = fig.canvas.copy_from_bbox(fig.bbox)
    n_trail = max(1, round(trail_seconds / _dt(log)))
    stride = max(1, n_trail // 12)  # at most ~12 segments per agent

    frames = []
    for k in frame_indices(len(t), max_frames):
        agents.set_offsets(pos[k])
        if obstacles is not None:
            obstacles.set_offsets(obs[k])
        if trails is not None:
            idx = np.arange(k, max(k - n_trail, 0) - 1, -stride)[::-1]  # ascending, ends at k
            p = pos[idx]  # (L, n, 2)
            segs = np.stack([p[:-1], p[1:]], axis=2).transpose(1, 0, 2, 3)  # (n, L-1, 2, 2)
            rgba = np.repeat(colors[:, None, :], len(idx) - 1, axis=1)  # (n, L-1, 4)
            rgba[..., 3] = np.linspace(0.1, 0.9, len(idx) - 1)
            trails.set_segments(segs.reshape(-1, 2, 2))
            trails.set_color(rgba.reshape(-1, 4))
        title.set_text(f"t = {t[k]:5.2f} s")
        fig.canvas.restore_region(background)
        for a in moving:
            fig.draw_artist(a)
        frames.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())

    return _write_gif(frames, path, fps)


def _write_gif(frames: list[np.ndarray], path: PathLike, fps: float) -> Path:
    """Write (H, W, 3) uint8 frames as a looping GIF at ``fps`` (duration in ms per frame).

    One palette (median cut of up to 8 sample frames) is shared by all frames and mapped
    without dithering: this is ~30x faster than the per-frame quantisation imageio's Pillow
    plugin does, and keeps the file small. Pillow (imageio's GIF backend) writes the file.
    """
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pick = np.linspace(0, len(frames) - 1, min(8, len(frames))).astype(int)
    sample = Image.fromarray(np.concatenate([frames[i] for i in pick], axis=0))
    palette = sample.quantize(255, method=Image.Quantize.MEDIANCUT)
    images = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    images[0].save(
        path, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0
    )
    return path


# ----------------------------------------------------------------------------- generic
def plot_lines(
    x: np.ndarray,
    series: Mapping[str, tuple[np.ndarray, np.ndarray | None]],
    path: PathLike,
    xlabel: str,
    ylabel: str,
    title: str | None = None,
    hline: float | tuple[float, str] | None = None,
    logy: bool = False,
) -> Path:
    """Lines (with error bars where ``yerr`` is given) of several series over shared ``x``.

    ``series``: label -> ``(y, yerr)``, each (len(x),) (``yerr`` may be None, or (2, len(x))
    for asymmetric bars). ``hline``: a dashed reference line, a value or ``(value, label)``
    (e.g. ``(50, "dt = 50 ms")``). ``logy``: logarithmic y axis.
    """
    fig, ax = _figure((6.0, 4.0))
    handles = []  # in the order given (matplotlib would put error bars last)
    for label, (y, yerr) in series.items():
        if yerr is None:
            handles += ax.plot(x, y, marker="o", ms=4, label=label)
        else:
            handles.append(ax.errorbar(x, y, yerr=yerr, marker="o", ms=4, capsize=3, label=label))
    if hline is not None:
        value, hlabel = hline if isinstance(hline, tuple) else (hline, None)
        line = ax.axhline(value, color="k", ls="--", lw=1.0, label=hlabel)
        handles += [line] if hlabel else []
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if handles:
        ax.legend(handles=handles, fontsize=8)
    ax.grid(alpha=0.3, which="both" if logy else "major")
    if title:
        ax.set_title(title)
    return _save(fig, path)


def plot_tradeoff(
    points: Mapping[str, tuple[float, float, float | None]],
    path: PathLike,
    xlabel: str = "episodes with a collision",
    ylabel: str = "episodes with every agent home",
    title: str | None = None,
) -> Path:
    """One labelled point per policy: ``label -> (x, y, cost)``, rates in [0, 1].

    The marker's area grows with ``cost`` (ms per agent-step; None: the smallest marker), so the
    cheap-and-safe corner (left, top, small) reads at a glance.
    """
    fig, ax = _figure((6.5, 5.0))
    costs = [c for _, _, c in points.values() if c is not None]
    top = max(costs) if costs else 1.0
    for (label, (x, y, cost)), colour in zip(points.items(), agent_colors(len(points)), strict=True):
        area = 30.0 + 400.0 * (cost / top if cost is not None and top > 0 else 0.0)
        rgb = tuple(colour[:3])
        ax.scatter([x], [y], s=area, facecolors=[(*rgb, 0.45)], edgecolors=[rgb], linewidths=2.0)
        text = label if cost is None else f"{label} ({cost:.2g} ms)"
        ax.annotate(text, (x, y), xytext=(5, 5), textcoords="offset points", fontsize=7)
    ax.set_xlim(-0.03, 1.03)
    ax.set_ylim(-0.03, 1.03)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)
    return _save(fig, path)
