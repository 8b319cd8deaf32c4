"""Plot coverage: a plan, a room's schedule, a driven run: the room, its obstacles, the swept and
the missed area, the paths."""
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


def _room_axes(ax, room, cov, paths, title: str) -> None:
    """The room map: swept (blue), missed (orange), collision (red), obstacles, walls, and the
    paths [(x, y, style, label)], the first one's start and end marked."""
    _fill(ax, cov.swept.intersection(room.free), facecolor="#9ecae1", edgecolor="none", label="swept")
    _fill(ax, cov.missed, facecolor="#fdae6b", edgecolor="#e6550d", lw=0.4, label="missed")
    outside = cov.swept.difference(room.free)
    if not outside.is_empty and outside.area > 1e-3:
        _fill(ax, outside, facecolor="#de2d26", edgecolor="#a50f15", lw=0.6, label="collision")
    for o in room.obstacles:
        _fill(ax, o, facecolor="0.45", edgecolor="k", lw=1.0)
    ox, oy = room.outline.exterior.xy
    ax.plot(ox, oy, "k-", lw=1.5)
    for x, y, style, label in paths:
        ax.plot(x, y, **style, label=label)
    x, y = paths[0][0], paths[0][1]
    ax.plot(x[0], y[0], "go", ms=6, label="start")
    ax.plot(x[-1], y[-1], "rs", ms=6, label="end")
    x0, y0, x1, y1 = room.outline.bounds
    ax.set_aspect("equal")
    pad = 0.03 * max(x1 - x0, y1 - y0)
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=7, frameon=False)


def _png(fig) -> bytes:
    import io

    import matplotlib.pyplot as plt
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def _figure(room, rows: int = 1):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    x0, y0, x1, y1 = room.outline.bounds
    w = 8.0
    h_map = w * (y1 - y0) / (x1 - x0) + 1.2
    if rows == 1:
        fig, ax = plt.subplots(figsize=(w, h_map))
        return fig, [ax]
    fig, axes = plt.subplots(rows, 1, figsize=(w, h_map + 2.2 * (rows - 1)),
                             gridspec_kw={"height_ratios": [h_map] + [2.2] * (rows - 1)})
    return fig, list(axes)


def plan_png(room, plan, title: str | None = None) -> bytes:
    """A PNG of one plan (CoveragePlan with its coverage evaluated): the room, the swept and the
    missed area, the path of the chassis centre A."""
    c = plan.coverage
    fig, (ax,) = _figure(room)
    t = plan.trajectory
    _room_axes(ax, room, c, [(t.x_mm, t.y_mm, {"color": "#08306b", "lw": 0.6}, "path of A")],
               title or (f"{plan.strategy} in {room.name}: {c.coverage_pct:.1f} % covered, "
                         f"collision {c.collision_mm2:.0f} mm², {plan.length_mm / 1000:.1f} m, "
                         f"{plan.time_s:.0f} s, {plan.cusps} cusps"))
    return _png(fig)


def plot_plan(room, plan, out_path: str, title: str | None = None) -> None:
    """Write plan_png to a file."""
    with open(out_path, "wb") as f:
        f.write(plan_png(room, plan, title))


def _steering_axes(ax, t_s, speed_mm_s, steer, label_t: str) -> None:
    """Speed (signed: < 0 backwards) and the steering (curvature in 1/m, or the crab angle in
    degrees) over time: the cusps are where the speed comes to rest."""
    ax.plot(t_s, speed_mm_s, color="tab:blue", lw=0.8, label="speed at A, mm/s (< 0 backwards)")
    ax.set_ylabel("speed (mm/s)")
    ax.set_xlabel(label_t)
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    kappa, phi = steer
    ax2.plot(t_s, kappa * 1000, color="tab:green", lw=0.8, label="curvature (1/m)")
    ax2.plot(t_s, phi, color="tab:purple", lw=0.8, label="crab angle (deg)")
    ax2.set_ylabel("curvature (1/m), crab angle (deg)")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper center", bbox_to_anchor=(0.5, -0.28), ncol=3, fontsize=7,
              frameon=False)


def schedule_png(cs) -> bytes:
    """`omnigen schedule --room… --plot`: the room with the plan's swept and missed area, the
    planned path and the schedule's bit-exact replay; below, per tick, the speed and the steering."""
    import numpy as np

    from . import sched
    room, c, rep = cs.room, cs.cover.coverage, cs.replay
    r = cs.report()
    fig, (ax, axs) = _figure(room, 2)
    ref = cs.reference
    paths = [(ref.x_mm, ref.y_mm, {"color": "#08306b", "lw": 0.7}, "planned path of A")]
    if hasattr(rep, "trajectory"):
        paths.append((rep.x_mm, rep.y_mm, {"color": "tab:red", "lw": 0.5, "ls": "--"},
                      f"schedule, bit-exact replay (max {r['max_deviation_mm']:.3f} mm from the plan)"))
    _room_axes(ax, room, c, paths,
               f"{cs.cover.strategy} in {room.name}: {c.coverage_pct:.2f} % covered, collision "
               f"{c.collision_mm2:.0f} mm², missed {c.missed.area / 1e6:.3f} m²\n{r['segments']} segments, "
               f"{r['bytes']} bytes, {r['length_mm'] / 1000:.1f} m, {r['duration_s']:.0f} s, {r['cusps']} cusps")
    flags = np.asarray(rep.flags)
    crab = (flags & sched.KIND_MASK) == sched.KIND_CRAB
    back = np.where(flags & sched.FLAG_REVERSE, -1.0, 1.0)
    t = np.arange(len(flags)) / 50.0
    speed = back * np.asarray(rep.ds_q16) / 65536.0 * 50.0
    value = np.asarray(rep.value, dtype=float)
    _steering_axes(axs, t, speed, (np.where(crab, np.nan, value / 2**32), np.where(crab, value / 100.0, np.nan)),
                   "time along the schedule (s), settles at the cusps included")
    fig.tight_layout()
    return _png(fig)


def run_png(cs, result) -> bytes:
    """`omnigen sim --room… --plot`: the room with what the driven run swept and missed, the
    planned and the driven path; below, the deviation from the plan along s and the heading."""
    room, d = cs.room, result.driven
    c = d.coverage
    rep = result.report()
    fig, (ax, axd) = _figure(room, 2)
    ref = cs.reference
    p = result.path
    _room_axes(ax, room, c, [(p.x_mm, p.y_mm, {"color": "tab:red", "lw": 0.6}, f"driven ({result.source})"),
                             (ref.x_mm, ref.y_mm, {"color": "#08306b", "lw": 1.6, "alpha": 0.3}, "planned")],
               f"{cs.cover.strategy} in {room.name}, driven by "
               f"{'the firmware in simavr' if result.source == 'firmware' else 'the firmware twin'}: "
               f"{c.coverage_pct:.2f} % covered, collision {c.collision_mm2:.0f} mm²\n"
               f"deviation from the plan (by arc length) max {rep['max_deviation_mm']:.3f} mm, RMS "
               f"{rep['rms_deviation_mm']:.3f} mm; {rep['duration_s']:.0f} s, {cs.cusps} cusps")
    axd.plot(d.s_mm / 1000, result.deviation_mm, color="tab:red", lw=0.6, label="deviation from the plan (mm)")
    axd.set_xlabel("s along the plan (m)")
    axd.set_ylabel("deviation (mm)")
    axd.grid(alpha=0.3)
    ax2 = axd.twinx()
    ax2.plot(d.s_mm / 1000, d.heading_deg, color="0.5", lw=0.6, label="heading (deg)")
    ax2.set_ylabel("heading (deg)")
    h1, l1 = axd.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    axd.legend(h1 + h2, l1 + l2, loc="upper center", bbox_to_anchor=(0.5, -0.28), ncol=2, fontsize=7,
               frameon=False)
    fig.tight_layout()
    return _png(fig)
