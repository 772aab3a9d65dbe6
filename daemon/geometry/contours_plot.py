"""Draw the Fig. 9 maps of :mod:`daemon.geometry.contours` (matplotlib, Agg: no display).

One PNG, one panel per Table I row, lettered as the paper's Fig. 9 ((a) = row 1 ... (n) =
row 14): the distance map filled (mm, one colour scale for all panels), contact (overlap)
grey, the boundaries between the cases the map passes through, a's disk, b's contours at
the Table I pose, the pose itself and the projections of the closest points (green on a,
blue on b, as in the paper). The legend and colour bar sit outside the panels.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from daemon.geometry.contours import DistanceMap, outline_b

_MM = 1e3


def _direction(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{x + 0.0:+.2f}" for x in np.round(v, 2)) + ")"  # + 0.0: no "-0.00"


def plot_maps(maps: list[DistanceMap], path: Path) -> None:
    """Write the grid of panels to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    n = len(maps)
    cols = min(4, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.3 * cols + 1.2, 4.3 * rows + 0.9), squeeze=False)
    vmax = max(float(np.max(m.distance_m)) for m in maps) * _MM
    line_step = 1.0 if vmax > 4.0 else 0.25
    levels = np.arange(0.0, math.ceil(vmax / line_step) * line_step + 1e-9, line_step / 2.0)
    mesh = None
    for k, dm in enumerate(maps):
        ax = axes[k // cols][k % cols]
        x, y = dm.x_m * _MM, dm.y_m * _MM
        dist = dm.distance_m * _MM
        mesh = ax.contourf(x, y, dist, levels=levels, cmap="viridis")
        lines = ax.contour(
            x, y, dist, levels=np.arange(line_step, vmax + 1e-9, line_step), colors="w", linewidths=0.4
        )
        ax.clabel(lines, lines.levels[::2], fmt="%g", fontsize=6, colors="w")
        contact = (dm.penetration_m > 0.0) | (dm.distance_m <= 0.0)
        if contact.any():
            ax.contourf(x, y, contact.astype(float), levels=[0.5, 1.5], colors=["0.6"])
        _case_boundaries(ax, x, y, dm.case)
        t = np.linspace(0.0, 2.0 * math.pi, 181)
        ra = dm.pose.a.radius * _MM
        ax.plot(ra * np.cos(t), ra * np.sin(t), color="k", lw=1.6)
        reach = 4.0 * float(dm.x_m[-1] - dm.x_m[0])
        for key, curve in outline_b(dm.pose, dm.frame, reach).items():
            style = "-" if key != "section" else ":"
            ax.plot(curve[:, 0] * _MM, curve[:, 1] * _MM, color="tab:red", lw=1.3, ls=style)
        px, py = (c * _MM for c in dm.pose_xy_m)
        ax.plot(px, py, marker="X", color="w", mec="k", ms=8, ls="none")
        ax.plot(*(c * _MM for c in dm.closest_a_xy_m), marker="o", color="lime", mec="k", ms=6, ls="none")
        ax.plot(*(c * _MM for c in dm.closest_b_xy_m), marker="o", color="tab:blue", mec="k", ms=6, ls="none")
        ax.set_xlim(x[0], x[-1])
        ax.set_ylim(y[0], y[-1])
        ax.set_aspect("equal")
        letter = chr(ord("a") + dm.pose.row - 1)
        ours = dm.pose_case
        ax.set_title(
            f"({letter}) row {dm.pose.row}: paper {dm.pose.paper_case}, ours {ours}\n"
            f"distance {dm.pose_distance_m * _MM:.2f} mm, h = {round(_height_mm(dm), 1) + 0.0:+.1f} mm",
            fontsize=9,
        )
        ax.set_xlabel(f"$x_p$ along {_direction(dm.frame.e1)} (mm)", fontsize=8)
        ax.set_ylabel(f"$y_p$ along {_direction(dm.frame.e2)} (mm)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_xticks(np.arange(math.ceil(x[0] / 5.0) * 5.0, x[-1] + 1e-9, 5.0))
        ax.set_yticks(np.arange(math.ceil(y[0] / 5.0) * 5.0, y[-1] + 1e-9, 5.0))
    for k in range(n, rows * cols):
        axes[k // cols][k % cols].set_axis_off()
    handles = [
        Line2D([], [], color="k", lw=1.6, label="a's disk (projection plane)"),
        Line2D([], [], color="tab:red", lw=1.3, label="b's contour at the Table I pose"),
        Line2D([], [], color="tab:red", lw=1.3, ls=":", label="b's section with the plane"),
        Line2D([], [], marker="X", color="w", mec="k", ms=8, ls="none", label="b's disk centre (Table I)"),
        Line2D([], [], marker="o", color="lime", mec="k", ls="none", label="closest point on a"),
        Line2D([], [], marker="o", color="tab:blue", mec="k", ls="none", label="closest point on b"),
        Line2D([], [], color="0.75", lw=0.8, label="distance contour (white, in mm)"),
        Line2D([], [], color="orange", lw=0.9, ls="--", label="case boundary"),
        Patch(color="0.6", label="contact (overlap)"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=5, fontsize=8, frameon=False)
    fig.suptitle(
        "Fig. 9 (Table I poses): distance from a to b as b's disk centre moves parallel to a's "
        "disk plane (height h and axes kept)",
        fontsize=11,
    )
    fig.tight_layout(rect=(0.0, 0.05, 0.93, 0.97))
    cax = fig.add_axes((0.94, 0.1, 0.012, 0.8))
    bar = fig.colorbar(mesh, cax=cax)
    bar.set_label("distance (mm)")
    bar.set_ticks(np.arange(0.0, levels[-1] + 1e-9, 2.0 * line_step if vmax > 4.0 else line_step))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _height_mm(dm: DistanceMap) -> float:
    return float((dm.pose.b.base - dm.frame.origin) @ dm.frame.normal) * _MM


def _case_boundaries(ax: object, x: np.ndarray, y: np.ndarray, case: np.ndarray) -> None:
    """Dashed lines where the case label changes (one indicator contour per label), each
    region named at its cell nearest to the region's centroid."""
    gx, gy = np.meshgrid(x, y)
    labels = sorted(set(case.ravel().tolist()))
    for label in labels:
        inside = case == label
        if len(labels) > 1:
            ax.contour(
                x, y, inside.astype(float), levels=[0.5], colors="orange", linewidths=0.9, linestyles="--"
            )
        if inside.mean() < 0.01 or label.startswith("P."):
            continue  # too small to name; contact is the grey fill
        cx, cy = gx[inside].mean(), gy[inside].mean()
        k = np.argmin(np.where(inside, (gx - cx) ** 2 + (gy - cy) ** 2, np.inf))
        ax.text(
            gx.flat[k], gy.flat[k], label, fontsize=7, color="w", ha="center", va="center",
            bbox={"boxstyle": "round,pad=0.15", "fc": "0.15", "ec": "none", "alpha": 0.7},
        )  # fmt: skip
