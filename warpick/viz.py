"""Pictures: previews of a part's mesh with its collision proxy (matplotlib, Agg; imported lazily)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

PREVIEW_VIEWS = (("top", 90.0, -90.0), ("front", 0.0, -90.0), ("iso", 25.0, -55.0))
"""(name, elevation [deg], azimuth [deg]) of the preview's columns."""


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_preview(path: str | Path, items, *, dpi: int = 110) -> Path:
    """Draw each part's exact mesh (grey) with its proxy shapes (coloured) and their phantom volume
    (red dots: proxy outside the part, :func:`~warpick.approximation.phantom_points`) from a few views.

    Args:
        path: PNG to write (its folder is created).
        items: sequence of ``(name, mesh, approximation)``; one row per part, one column per view
            in :data:`PREVIEW_VIEWS`.
    """
    plt = _pyplot()
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from .approximation import phantom_points

    items = list(items)
    fig = plt.figure(figsize=(3.2 * len(PREVIEW_VIEWS), 3.0 * len(items)))
    colours = plt.get_cmap("tab10")
    for row, (name, mesh, approx) in enumerate(items):
        shapes = approx.box_meshes() if approx.method.collides_boxes else [
            _hull_mesh(v, f) for v, f in approx.hulls
        ]
        lo, hi = mesh.bounds
        for shape in shapes:
            lo, hi = np.minimum(lo, shape.bounds[0]), np.maximum(hi, shape.bounds[1])
        centre, radius = (lo + hi) / 2.0, float((hi - lo).max()) / 2.0
        phantom = phantom_points(mesh, approx, count=3000)
        for col, (view, elev, azim) in enumerate(PREVIEW_VIEWS):
            ax = fig.add_subplot(len(items), len(PREVIEW_VIEWS), row * len(PREVIEW_VIEWS) + col + 1, projection="3d")
            ax.add_collection3d(
                Poly3DCollection(mesh.vertices[mesh.faces], facecolor=(0.6, 0.6, 0.6, 0.55), edgecolor="none")
            )
            for k, shape in enumerate(shapes):
                rgb = colours(k % 10)[:3]
                ax.add_collection3d(
                    Poly3DCollection(
                        shape.vertices[shape.faces], facecolor=(*rgb, 0.12), edgecolor=(*rgb, 0.9), linewidth=0.4
                    )
                )
            if len(phantom):
                ax.scatter(*phantom.T, s=0.6, c="red", alpha=0.6, depthshade=False, linewidths=0)
            for axis, c in zip("xyz", centre):
                getattr(ax, f"set_{axis}lim")(c - radius, c + radius)
            ax.set_box_aspect((1, 1, 1))
            ax.view_init(elev=elev, azim=azim)
            ax.set_axis_off()
            title = (f"{name}: {approx.shape_count} {approx.method.value}, excess {approx.excess:.2f}" if col == 0
                     else view)
            ax.set_title(title, fontsize=9)
    fig.suptitle("exact mesh (grey), collision proxy (coloured), phantom volume: proxy outside the part (red)",
                 fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _hull_mesh(vertices: np.ndarray, faces: np.ndarray):
    import trimesh

    return trimesh.Trimesh(vertices, faces, process=False)


def save_trials_picture(path: str | Path, depth_m: np.ndarray, info: dict, trials, *, title: str = "") -> Path:
    """A pile's depth image with every trial's gripper segment: green success, red failure."""
    plt = _pyplot()

    from .camera import camera_from_dict

    camera = camera_from_dict(info["camera"])
    fig, ax = plt.subplots(figsize=(6.4, 6))
    image = ax.imshow(depth_m, cmap="viridis_r")
    fig.colorbar(image, ax=ax, label="depth [m]")
    for t in trials:
        half = t["opening_m"] / 2
        c, s = np.cos(t["yaw_rad"]), np.sin(t["yaw_rad"])
        z = t.get("z_stop_m", 0.0) + t.get("descent_depth_m", 0.0)
        ends = np.array([[t["x_m"] - half * c, t["y_m"] - half * s, z], [t["x_m"] + half * c, t["y_m"] + half * s, z]])
        uv = camera.world_to_pixel(ends)
        colour = "lime" if t["success"] else "red"
        ax.plot(uv[:, 0], uv[:, 1], color=colour, linewidth=1.5, alpha=0.8)
        ax.plot(uv[:, 0], uv[:, 1], "s", color=colour, markersize=3)
    ax.set_title(title or info.get("pile_id", ""), fontsize=9)
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def save_confusion_picture(path: str | Path, ours: dict, paper: dict) -> Path:
    """The confusion matrix in the paper's Table II layout, ours beside the paper's."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.6))
    for ax, (name, t) in zip(axes, (("warpick", ours), ("paper", paper))):
        grid = np.array([[t["TP"], t["FP"]], [t["FN"], t["TN"]]], dtype=float)
        ax.imshow(grid, cmap="Blues")
        for (i, j), label in zip([(0, 0), (0, 1), (1, 0), (1, 1)], ["TP", "FP", "FN", "TN"]):
            ax.text(j, i, f"{label}\n{int(grid[i, j])}", ha="center", va="center", fontsize=11)
        ax.set_xticks([0, 1], ["actual success", "actual failure"])
        ax.set_yticks([0, 1], ["predicted\nsuccess", "predicted\nfailure"])
        ax.set_title(f"{name}: P {t['precision']:.3f}  R {t['recall']:.3f}  F {t['F']:.3f}", fontsize=10)
    return _save(fig, path)


def save_plan_picture(path: str | Path, depth_m: np.ndarray, grasps: np.ndarray, *, opening_px: float,
                      filled: np.ndarray | None = None, best: int | None = None) -> Path:
    """Depth with every candidate's segment coloured by p(success): above 0.9 yellow, the best
    (``best``, a row of ``grasps``; default the most probable) red; ``filled`` (bool, the image's
    shape): cells the camera did not see, tinted blue."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 6))
    image = ax.imshow(depth_m, cmap="gray_r")
    fig.colorbar(image, ax=ax, label="depth [m]")
    if filled is not None and filled.any():
        overlay = np.zeros((*filled.shape, 4))
        overlay[filled] = (0.2, 0.4, 1.0, 0.45)
        ax.imshow(overlay, interpolation="nearest")
    cmap = plt.get_cmap("cool")
    best = int(np.argmax(grasps[:, 3])) if best is None else int(best)
    for k in [*(k for k in np.argsort(grasps[:, 3]) if k != best), best]:  # the best drawn last
        u, v, yaw, p = grasps[k]
        du, dv = np.cos(-yaw) * opening_px / 2, np.sin(-yaw) * opening_px / 2  # image angle = -yaw
        colour = "red" if k == best else ("yellow" if p > 0.9 else cmap(float(p)))
        ax.plot([u - du, u + du], [v - dv, v + dv], color=colour, linewidth=3 if k == best else 1, alpha=0.9)
    ax.set_title(f"{len(grasps)} candidates; best p = {grasps[best, 3]:.3f} (red), > 0.9 yellow", fontsize=9)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def save_bars_picture(path: str | Path, groups: dict[str, dict[str, float]], *, title: str = "",
                      ylabel: str = "", intervals: dict[str, dict[str, tuple[float, float]]] | None = None) -> Path:
    """Grouped bars: one group per key of ``groups`` (a policy, say), one bar per metric; with
    ``intervals`` (the same keys, ``(low, high)``) each bar carries its interval as an error bar."""
    plt = _pyplot()
    names = list(groups)
    metrics = list(next(iter(groups.values()))) if groups else []
    fig, ax = plt.subplots(figsize=(1.6 + 1.3 * len(names), 3.8))
    width = 0.8 / max(len(metrics), 1)
    for j, metric in enumerate(metrics):
        values = [float(groups[n][metric]) for n in names]
        x = np.arange(len(names)) + (j - (len(metrics) - 1) / 2) * width
        yerr = None
        if intervals is not None:
            lo = [values[i] - float(intervals[n][metric][0]) for i, n in enumerate(names)]
            hi = [float(intervals[n][metric][1]) - values[i] for i, n in enumerate(names)]
            yerr = [np.maximum(lo, 0.0), np.maximum(hi, 0.0)]
        bars = ax.bar(x, values, width, label=metric.replace("_", " "), yerr=yerr, capsize=2,
                      error_kw={"elinewidth": 0.8})
        for b, value in zip(bars, values):
            ax.text(b.get_x() + b.get_width() / 2, b.get_height(), f"{value:.2f}", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(np.arange(len(names)), names, fontsize=8)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    return _save(fig, path)


def save_tradeoff_picture(path: str | Path, groups: dict[str, list[dict]], *, xlabel: str, title: str = "") -> Path:
    """Wall time per trial and success rate against a model-accuracy axis (the paper's trade-off
    figure): one line per group, points ``{"label", "x", "seconds", "success"}``."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    other = ax.twinx()
    for k, (group, points) in enumerate(groups.items()):
        x = [p["x"] for p in points]
        colour = plt.get_cmap("tab10")(k)
        ax.plot(x, [p["seconds"] for p in points], "o-", color=colour, label=f"{group}: time")
        other.plot(x, [p["success"] for p in points], "s:", color=colour, alpha=0.6, label=f"{group}: success")
        for p in points:
            ax.annotate(p["label"], (p["x"], p["seconds"]), textcoords="offset points", xytext=(4, 4), fontsize=7)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("wall time per trial [s] (solid)")
    other.set_ylabel("success rate (dotted)")
    other.set_ylim(0, 1)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(title, fontsize=9)
    return _save(fig, path)


def save_curve_picture(path: str | Path, curves: dict[str, tuple[list[float], list[float]]], *, xlabel: str,
                       ylabel: str, title: str = "", threshold: float | None = None,
                       intervals: dict[str, list[tuple[float, float]]] | None = None,
                       hollow: dict[str, list[bool]] | None = None, dashed: Sequence[str] = ()) -> Path:
    """One line per curve name: (x, y), each its own colour; with ``intervals``, each point's (low,
    high) as an error bar; with ``hollow``, the points marked True drawn unfilled (say, a model that
    did not learn); the curves named in ``dashed`` drawn dashed (say, held-out parts)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    palette = plt.get_cmap("tab10" if len(curves) <= 10 else "tab20").colors
    for k, (name, (x, y)) in enumerate(curves.items()):
        colour = palette[k % len(palette)]
        ax.plot(x, y, "--" if name in dashed else "-", color=colour, label=name)
        if intervals and name in intervals:
            low, high = np.array(intervals[name], dtype=float).reshape(-1, 2).T
            ax.errorbar(x, y, yerr=[np.asarray(y) - low, high - np.asarray(y)], fmt="none", ecolor=colour, capsize=3)
        empty = (hollow or {}).get(name, [False] * len(x))
        for xi, yi, e in zip(x, y, empty):
            ax.plot([xi], [yi], "o", color=colour, markerfacecolor="white" if e else colour)
    if threshold is not None:
        ax.axhline(threshold, color="grey", linestyle=":", linewidth=1)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    return _save(fig, path)


def _save(fig, path: str | Path) -> Path:
    plt = _pyplot()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
