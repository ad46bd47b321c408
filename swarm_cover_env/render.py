"""Matplotlib drawings of read-only snapshots: formations, DNN layers, flights (lazy import).

Nothing in the numerical core imports this module; matplotlib is imported inside the functions
(with the non-interactive Agg backend unless a figure is shown) so that the core stays free of
it and headless machines work.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from swarm_cover_env.core.roles import ROLE_NAMES

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from swarm_cover_env.core.transport import TransportNetwork
    from swarm_cover_env.core.zones import TargetZone

__all__ = [
    "ROLE_COLORS",
    "draw_formation",
    "draw_layers",
    "plot_evaluation",
    "plot_network",
    "plot_snapshots",
    "save_gif",
]

ROLE_COLORS = {
    "boundary": "tab:blue",
    "core": "tab:orange",
    "cooperative": "tab:green",
    "uncooperative": "tab:red",
}


def _pyplot() -> Any:
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "ps", "cairo"):
        matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(plt: Any, fig: Any, path: str | Path, dpi: int) -> Path:
    """Write ``fig`` to ``path`` (parents created), close it, return the path."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return out


def _scatter_roles(ax: Any, xy: np.ndarray, roles: np.ndarray, size: float, width: float) -> None:
    """Scatter points coloured by role code, one legend entry per present role."""
    for code, name in enumerate(ROLE_NAMES):
        mask = roles == code
        if np.any(mask):
            ax.scatter(
                *xy[mask].T,
                s=size,
                c=ROLE_COLORS[name],
                label=name,
                zorder=3,
                edgecolors="k",
                linewidths=width,
            )


def _draw_zone(ax: Axes, zone: TargetZone | None, targets: np.ndarray, margin: float) -> None:
    if targets is not None and len(targets):
        ax.scatter(targets[:, 0], targets[:, 1], s=1, c="0.75", zorder=0, label="target samples")
    if zone is not None and zone.dim == 2:
        outline = zone.outline()
        ax.plot(outline[:, 0], outline[:, 1], "k-", lw=1.0, label="target zone")
        if margin > 0:
            outer = zone.outline(margin=margin)
            ax.plot(outer[:, 0], outer[:, 1], "k--", lw=0.8, label=f"zone + {margin:.0%} margin")


def draw_formation(
    ax: Axes,
    net: TransportNetwork,
    positions: np.ndarray | None = None,
    *,
    zone: TargetZone | None = None,
    margin: float = 0.1,
    edges: bool = True,
    fan: bool = True,
    labels: bool = False,
    faulty: Sequence[int] = (),
    title: str | None = None,
) -> None:
    """Draw agents coloured by role, mentor edges, the initial fan and the target zone (2D).

    Parameters
    ----------
    ax
        A 2D matplotlib axes.
    net
        The transport network (roles, mentors, targets).
    positions
        ``(N, 2)`` positions to draw (default: the initial positions).
    zone, margin
        Target zone to outline, with its convergence margin.
    edges, fan, labels
        Draw mentor edges, the initial fan simplices, agent ids.
    faulty
        Agents to mark with a black ring (fault injection).
    title
        Axes title.
    """
    pos = net.positions if positions is None else np.asarray(positions)[:, :2]
    _draw_zone(ax, zone, net.targets, margin)
    if fan:
        for simplex in net.graph.initial_simplices:
            loop = net.positions[np.append(simplex, simplex[0])]
            ax.plot(loop[:, 0], loop[:, 1], color="tab:red", lw=0.6, alpha=0.5, zorder=1)
    if edges:
        from matplotlib.collections import LineCollection

        pairs = net.graph.edges()
        segments = np.stack([pos[pairs[:, 0]], pos[pairs[:, 1]]], axis=1)
        ax.add_collection(
            LineCollection(segments, colors="0.2", linewidths=0.4, alpha=0.5, zorder=2)
        )
    _scatter_roles(ax, pos[:, :2], net.graph.roles, 22, 0.3)
    if len(faulty):
        idx = np.asarray(faulty)
        ax.scatter(
            pos[idx, 0],
            pos[idx, 1],
            s=90,
            facecolors="none",
            edgecolors="k",
            linewidths=1.2,
            zorder=4,
            label="faulty",
        )
    if labels:
        for i, (x, y) in enumerate(pos):
            ax.annotate(str(i), (x, y), fontsize=5, xytext=(2, 2), textcoords="offset points")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title)


def draw_layers(ax: Axes, net: TransportNetwork) -> None:
    """Draw the DNN by layers (paper Figs. 2 and 4): one column per layer, edges mentor→mentee."""
    from matplotlib.collections import LineCollection

    layer = net.layer
    roles = net.graph.roles
    order = np.lexsort((net.positions[:, 1], layer))
    y = np.zeros(net.n_agents)
    for level in range(net.depth + 1):
        members = order[layer[order] == level]
        y[members] = np.linspace(-1, 1, len(members)) if len(members) > 1 else 0.0
    xy = np.stack([layer.astype(float), y], axis=1)
    pairs = net.graph.edges()
    segments = np.stack([xy[pairs[:, 0]], xy[pairs[:, 1]]], axis=1)
    ax.add_collection(LineCollection(segments, colors="0.3", linewidths=0.3, alpha=0.4))
    _scatter_roles(ax, xy, roles, 14, 0.2)
    ax.set_xticks(range(net.depth + 1))
    ax.set_xticklabels([f"layer {k}\n({n})" for k, n in enumerate(net.graph.layer_sizes)])
    ax.set_yticks([])
    ax.set_title(f"Feed-forward DNN: depth {net.depth}, {len(pairs)} edges")


def plot_network(
    net: TransportNetwork,
    path: str | Path,
    *,
    zone: TargetZone | None = None,
    title: str = "",
    labels: bool = True,
) -> Path:
    """Write the formation (Figs. 1/3 analogue) and the layered DNN (Figs. 2/4) to ``path``.

    3D networks are drawn with a 3D scatter of the formation and the same layered graph.
    """
    plt = _pyplot()
    fig = plt.figure(figsize=(14, 6.5))
    if net.dim == 2:
        ax = fig.add_subplot(1, 2, 1)
        draw_formation(
            ax, net, zone=zone, labels=labels, title=f"{title} initial formation, N={net.n_agents}"
        )
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=4, fontsize=7)
    else:
        ax = fig.add_subplot(1, 2, 1, projection="3d")
        _draw_formation_3d(ax, net, net.positions, legend=True)
        ax.set_title(f"{title} initial formation, N={net.n_agents}")
    draw_layers(fig.add_subplot(1, 2, 2), net)
    fig.tight_layout()
    return _save(plt, fig, path, 130)


def _draw_zone_3d(ax: Any, targets: np.ndarray) -> None:
    """The target zone as the translucent hull of its samples D (any zone shape)."""
    from scipy.spatial import ConvexHull, QhullError

    if targets is None or len(targets) < 4:
        return
    try:
        hull = ConvexHull(targets)
    except QhullError:  # flat or degenerate samples: the points alone
        return
    ax.plot_trisurf(
        *targets.T, triangles=hull.simplices, color="tab:green", alpha=0.12, linewidth=0
    )


def _draw_formation_3d(
    ax: Any,
    net: TransportNetwork,
    positions: np.ndarray,
    *,
    converged: np.ndarray | None = None,
    legend: bool = False,
) -> None:
    roles = net.graph.roles
    pairs = net.graph.edges()
    for a, b in pairs:
        ax.plot(*positions[[a, b]].T, color="0.3", lw=0.3, alpha=0.4)
    _draw_zone_3d(ax, net.targets)
    ax.scatter(*net.targets.T, s=0.5, c="0.6", alpha=0.3, label="target samples")
    _scatter_roles(ax, positions, roles, 14, 0.2)
    if converged is not None:
        miss = np.flatnonzero(~np.asarray(converged))
        if len(miss):
            ax.scatter(*positions[miss].T, marker="x", c="k", s=30, label="not converged")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    if legend:
        from matplotlib.patches import Patch

        # plot_trisurf makes no legend entry: a proxy patch names the zone
        handles, labels = ax.get_legend_handles_labels()
        handles.append(Patch(color="tab:green", alpha=0.3))
        labels.append("target zone (hull of D)")
        ax.legend(handles, labels, loc="upper left", fontsize=7)


def plot_snapshots(
    net: TransportNetwork,
    times: Sequence[float],
    frames: Sequence[np.ndarray],
    path: str | Path,
    *,
    zone: TargetZone | None = None,
    margin: float = 0.1,
    converged: Sequence[np.ndarray] | None = None,
    faulty: Sequence[int] = (),
    title: str = "",
) -> Path:
    """Snapshots of a flight side by side (paper Figs. 5-8 analogues).

    Parameters
    ----------
    frames
        One ``(N, n)`` position array per time in ``times``.
    converged
        Optional per-frame bool ``(N,)`` marking agents inside the zone with margin.
    """
    plt = _pyplot()
    fig = plt.figure(figsize=(6.5 * len(times), 6.5))
    for k, (t, pos) in enumerate(zip(times, frames, strict=True)):
        if net.dim == 2:
            ax = fig.add_subplot(1, len(times), k + 1)
            draw_formation(
                ax,
                net,
                pos,
                zone=zone,
                margin=margin,
                fan=False,
                faulty=faulty,
                labels=False,
                title=f"{title} t = {t:.1f} s",
            )
            if converged is not None:
                miss = np.flatnonzero(~np.asarray(converged[k]))
                if len(miss):
                    ax.scatter(
                        pos[miss, 0],
                        pos[miss, 1],
                        marker="x",
                        c="k",
                        s=40,
                        zorder=5,
                        label="not converged",
                    )
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=4, fontsize=7)
        else:
            ax = fig.add_subplot(1, len(times), k + 1, projection="3d")
            _draw_formation_3d(
                ax,
                net,
                pos,
                converged=None if converged is None else converged[k],
                legend=True,
            )
            ax.set_title(f"{title} t = {t:.1f} s")
    fig.tight_layout()
    return _save(plt, fig, path, 110)


def save_gif(
    net: TransportNetwork,
    times: np.ndarray,
    frames: np.ndarray,
    path: str | Path,
    *,
    zone: TargetZone | None = None,
    margin: float = 0.1,
    rate: np.ndarray | None = None,
    fps: int = 10,
    title: str = "",
) -> Path:
    """An animated GIF of a flight: agents by role, mentor edges, zone, time and rate.

    Parameters
    ----------
    times
        ``(F,)`` frame times (s).
    frames
        ``(F, N, n)`` positions; only x-y are drawn.
    rate
        Optional ``(F,)`` convergence rate to print in each frame.
    """
    plt = _pyplot()
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.collections import LineCollection

    fig, ax = plt.subplots(figsize=(6, 6))
    _draw_zone(ax, zone, net.targets, margin)
    roles = net.graph.roles
    colors = np.array([ROLE_COLORS[ROLE_NAMES[r]] for r in roles])
    pairs = net.graph.edges()
    pos0 = frames[0][:, :2]
    lines = LineCollection(
        np.stack([pos0[pairs[:, 0]], pos0[pairs[:, 1]]], axis=1),
        colors="0.3",
        linewidths=0.3,
        alpha=0.4,
    )
    ax.add_collection(lines)
    dots = ax.scatter(
        pos0[:, 0], pos0[:, 1], s=18, c=colors, edgecolors="k", linewidths=0.3, zorder=3
    )
    all_xy = frames[..., :2].reshape(-1, 2)
    pad = 3.0
    ax.set_xlim(all_xy[:, 0].min() - pad, all_xy[:, 0].max() + pad)
    ax.set_ylim(all_xy[:, 1].min() - pad, all_xy[:, 1].max() + pad)
    ax.set_aspect("equal")
    label = ax.set_title("")

    def update(k: int) -> tuple[Any, ...]:
        xy = frames[k][:, :2]
        dots.set_offsets(xy)
        lines.set_segments(np.stack([xy[pairs[:, 0]], xy[pairs[:, 1]]], axis=1))
        extra = f", converged {rate[k]:.1%}" if rate is not None else ""
        label.set_text(f"{title} t = {times[k]:.1f} s{extra}")
        return dots, lines, label

    animation = FuncAnimation(fig, update, frames=len(times), blit=False)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    animation.save(out, writer=PillowWriter(fps=fps), dpi=72)
    plt.close(fig)
    return out


def plot_evaluation(
    rows: Sequence[dict[str, Any]],
    summary: dict[str, dict[str, dict[str, float]]],
    path: str | Path,
    *,
    title: str = "",
) -> Path:
    """Convergence rate against time per policy (mean over seeds) and final-metric bars."""
    plt = _pyplot()
    fig, (left, *bars) = plt.subplots(1, 4, figsize=(18, 4.5))
    for policy in summary:
        sub = [r for r in rows if r["policy"] == policy]
        length = min(len(r["times"]) for r in sub)
        times = np.asarray(sub[0]["times"][:length])
        mean = np.mean([r["rates"][:length] for r in sub], axis=0)
        left.plot(times, mean, label=policy)
    left.set_xlabel("t [s]")
    left.set_ylabel("convergence rate (mean over seeds)")
    left.set_ylim(0, 1.05)
    left.legend(fontsize=8)
    left.set_title(title, fontsize=9)
    names = list(summary)
    for ax, metric, label in zip(
        bars,
        ("rate", "coverage", "w2"),
        ("final convergence rate", "coverage cost H_T/H_0", "W2 to targets [m]"),
        strict=True,
    ):
        means = [summary[p][metric]["mean"] for p in names]
        err = [
            [m - summary[p][metric]["low"] for p, m in zip(names, means, strict=True)],
            [summary[p][metric]["high"] - m for p, m in zip(names, means, strict=True)],
        ]
        ax.bar(names, means, yerr=err, capsize=4, color="tab:blue", alpha=0.8)
        ax.set_title(label)
        ax.tick_params(axis="x", rotation=30)
    fig.tight_layout()
    return _save(plt, fig, path, 110)


def figure_to_rgb(fig: Figure) -> np.ndarray:
    """Rasterize a matplotlib figure to an ``(H, W, 3)`` uint8 array."""
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
