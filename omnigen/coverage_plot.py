"""Plot a coverage plan: the room, its obstacles, the swept and the missed area, the path."""
from __future__ import annotations

import numpy as np


def _polys(geom):
    if geom is None or geom.is_empty:
        return []
    if geom.geom_type == "Polygon":
        return [geom]
    return [g for g in getattr(geom, "geoms", []) if g.geom_type == "Polygon"] + \
        [p for g in getattr(geom, "geoms", []) if g.geom_type == "MultiPolygon" for p in g.geoms]


def _fill(ax, geom, **kw):
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MPath
    for i, p in enumerate(_polys(geom)):
        if i:
            kw.pop("label", None)
        verts, codes = [], []
        for ring in (p.exterior, *p.interiors):
            xy = np.asarray(ring.coords)
            verts.extend(xy.tolist())
            codes.extend([MPath.MOVETO] + [MPath.LINETO] * (len(xy) - 2) + [MPath.CLOSEPOLY])
        ax.add_patch(PathPatch(MPath(verts, codes), **kw))


def plot_plan(room, plan, out_path: str, title: str | None = None) -> None:
    """Write a PNG of one plan (CoveragePlan with its coverage evaluated)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = plan.coverage
    x0, y0, x1, y1 = room.outline.bounds
    w = 8.0
    fig, ax = plt.subplots(figsize=(w, w * (y1 - y0) / (x1 - x0) + 0.9))
    _fill(ax, c.swept.intersection(room.free), facecolor="#9ecae1", edgecolor="none", label="swept")
    _fill(ax, c.missed, facecolor="#fdae6b", edgecolor="#e6550d", lw=0.4, label="missed")
    outside = c.swept.difference(room.free)
    if not outside.is_empty and outside.area > 1e-3:
        _fill(ax, outside, facecolor="#de2d26", edgecolor="#a50f15", lw=0.6, label="collision")
    for o in room.obstacles:
        _fill(ax, o, facecolor="0.45", edgecolor="k", lw=1.0)
    ox, oy = room.outline.exterior.xy
    ax.plot(ox, oy, "k-", lw=1.5)
    t = plan.trajectory
    ax.plot(t.x_mm, t.y_mm, "-", color="#08306b", lw=0.6, label="path of A")
    ax.plot(t.x_mm[0], t.y_mm[0], "go", ms=6, label="start")
    ax.plot(t.x_mm[-1], t.y_mm[-1], "rs", ms=6, label="end")
    ax.set_aspect("equal")
    pad = 0.03 * max(x1 - x0, y1 - y0)
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(title or (f"{plan.strategy} in {room.name}: {c.coverage_pct:.1f} % covered, "
                           f"collision {c.collision_mm2:.0f} mm², {plan.length_mm / 1000:.1f} m, "
                           f"{plan.time_s:.0f} s, {plan.cusps} cusps"), fontsize=9)
    ax.legend(loc="upper right", fontsize=7, framealpha=0.85)
    fig.tight_layout()
    fig.savefig(out_path, dpi=110)
    plt.close(fig)
