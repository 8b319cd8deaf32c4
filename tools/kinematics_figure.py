"""Draw docs/figures/kinematics.png: the paper robot turning left about B at R = 500 mm.

Every point comes from omnigen.kinematics (no hand-placed geometry): A, each pivot C, each
contact point D, the wheel planes, and each axle line meeting at B. Run by `make figures`.
"""
from __future__ import annotations

import math
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from omnigen import kinematics as k  # noqa: E402
from omnigen.robot import load  # noqa: E402


def main(robot_path: str, out_path: str, radius_mm: float = 500.0) -> None:
    robot = load(robot_path)
    g = robot.geometry
    st = k.inverse(g, [1.0 / radius_mm])
    fig, ax = plt.subplots(figsize=(7.5, 8.5))
    ax.plot(0, 0, "ko")
    ax.annotate("A", (0, 0), textcoords="offset points", xytext=(-12, -12))
    ax.plot(0, radius_mm, "r*", ms=12)
    ax.annotate(f"B (0, R = {radius_mm:g})", (0, radius_mm), textcoords="offset points", xytext=(8, 4), color="r")
    half_wheel = g.wheel_radius_mm
    for i, m in enumerate(k.MODULES):
        servo = st.servo_deg[i, 0]
        cx, cy = k.pivot_xy_mm(g, m)
        dx, dy = k.contact_xy_mm(g, m, servo)
        psi = math.radians(st.heading_deg[i, 0])
        ax.plot([0, cx], [0, cy], "0.6", lw=1)                     # AC (servo zero direction)
        ax.plot([cx, dx], [cy, dy], "b-", lw=3)                     # link CD
        ax.plot(cx, cy, "bs")
        u = np.array([math.cos(psi), math.sin(psi)])
        ax.plot([dx - half_wheel * u[0], dx + half_wheel * u[0]],
                [dy - half_wheel * u[1], dy + half_wheel * u[1]], "k-", lw=6, solid_capstyle="butt")
        ax.plot([dx, 0], [dy, radius_mm], "r--", lw=0.8)            # axle line through B
        ax.annotate(f"{m}\nservo {servo:+.1f}°\nheading {st.heading_deg[i, 0]:+.1f}°\n"
                    f"speed ×{st.speed_ratio[i, 0]:.3f}", (dx, dy), fontsize=8,
                    textcoords="offset points", xytext=(12 if dx > 0 else -90, -30 if dy < 0 else 8))
        ax.annotate("C", (cx, cy), textcoords="offset points", xytext=(4, -12), color="b", fontsize=8)
        ax.annotate("D", (dx, dy), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.annotate("", xy=(60, 0), xytext=(0, 0), arrowprops=dict(arrowstyle="->"))
    ax.annotate("x (forward)", (60, 0), textcoords="offset points", xytext=(2, -12), fontsize=8)
    ax.annotate("", xy=(0, 60), xytext=(0, 0), arrowprops=dict(arrowstyle="->"))
    ax.annotate("y (left)", (0, 60), textcoords="offset points", xytext=(-40, 2), fontsize=8)
    ax.set_aspect("equal")
    ax.set_xlim(-230, 230)
    ax.set_ylim(-200, radius_mm + 40)
    ax.set_xlabel("x, mm")
    ax.set_ylabel("y, mm")
    ax.set_title(f"{robot.name}: left turn at R = {radius_mm:g} mm — every axle line meets B\n"
                 "servo angle: link CD from AC, counter-clockwise positive")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out_path, dpi=110, metadata={"Software": None})


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
