"""A figure of a recorded run: :func:`plot_recording`."""

from __future__ import annotations

import os

from .errors import RecordingError
from .reader import Recording


def plot_recording(path: str, out_png: str, ns: str = "", title: str | None = None, log=None) -> str:
    """A figure of a recorded run: the path, the odometry trail coloured by time, the virtual
    targets, and wind arrows (truth and estimate) along the trail. Of an unfinished recording it
    draws what was read and passes :attr:`Recording.note` to ``log``."""
    import math  # noqa: PLC0415

    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    p = ns.rstrip("/")
    odom, path_xy, targets, wind, est, cmds = [], None, [], [], [], []
    rec = Recording(path)
    for topic, msg, _ in rec.messages():
        if topic == f"{p}/odom":
            q = msg.pose.pose.orientation
            t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            odom.append((t, msg.pose.pose.position.x, msg.pose.pose.position.y, 2.0 * math.atan2(q.z, q.w)))
        elif topic == f"{p}/path":
            path_xy = [(ps.pose.position.x, ps.pose.position.y) for ps in msg.poses]
        elif topic == f"{p}/virtual_target":
            targets.append((msg.point.x, msg.point.y))
        elif topic == f"{p}/wind/true":
            wind.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, msg.vector.x, msg.vector.y))
        elif topic == f"{p}/wind/estimate":
            est.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, msg.vector.x, msg.vector.y))
        elif topic == f"{p}/cmd/lateral_accel":
            cmds.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, msg.accel.linear.y))
    if not odom:
        raise RecordingError(f"{path}: no {p}/odom messages"
                             + (f" ({rec.note.split(': ', 1)[1]})" if rec.note else ""))
    if rec.note and log is not None:
        log(rec.note)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5.2), gridspec_kw={"width_ratios": [1.25, 1]})
    if path_xy:
        ax.plot(*zip(*path_xy), "k--", lw=1.2, label="path (/path, latched)")
    t, x, y, _ = zip(*odom)
    sc = ax.scatter(x, y, c=t, s=3, cmap="viridis", label="odometry (/odom)")
    fig.colorbar(sc, ax=ax, label="t [s]")
    if targets:
        tx, ty = zip(*targets[::10])
        ax.plot(tx, ty, ".", ms=3, color="tab:orange", label="virtual target (every 10th)")
    by_t = {round(a, 6): (b, c) for a, b, c, _ in odom}
    span = max(max(x) - min(x), max(y) - min(y), 1.0)
    scale = 0.04 * span
    # truth: wide, light; estimate: narrow, on top (they overlap once the NDO has converged)
    for series, color, width, alpha, label in ((wind, "tab:blue", 0.014, 0.35, "wind truth (1 s apart)"),
                                                (est, "darkred", 0.004, 0.9, "wind estimate (NDO)")):
        step = max(1, int(round(1.0 / max(1e-9, (series[1][0] - series[0][0]) if len(series) > 1 else 1.0))))
        pts = [(by_t[round(tt, 6)], wx, wy) for tt, wx, wy in series[::step] if round(tt, 6) in by_t]
        for i, ((px, py), wx, wy) in enumerate(pts):
            ax.arrow(px, py, scale * wx, scale * wy, width=width * span, color=color, alpha=alpha,
                     length_includes_head=True, label=label if i == 0 else None)
    ax.set_aspect("equal")
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.legend(loc="best", fontsize=8)
    ax.set_title("trajectory (map frame, ENU)", fontsize=10)
    fig.suptitle(title or f"recorded run: {os.path.basename(path)}", fontsize=11)
    if wind:
        tw, wx, wy = zip(*wind)
        ax2.plot(tw, wx, color="tab:blue", label="wind truth x")
        ax2.plot(tw, wy, color="tab:blue", ls=":", label="wind truth y")
    if est:
        te, ex, ey = zip(*est)
        ax2.plot(te, ex, color="tab:red", label="estimate x")
        ax2.plot(te, ey, color="tab:red", ls=":", label="estimate y")
    if cmds:
        tc, ac = zip(*cmds)
        ax3 = ax2.twinx()
        ax3.plot(tc, ac, color="0.5", lw=0.8, label="cmd/lateral_accel")
        ax3.set_ylabel("lateral acceleration [m/s^2]")
        ax3.legend(loc="lower left", fontsize=8)
    ax2.set_xlabel("t [s] (header stamps)")
    ax2.set_ylabel("wind [m/s]")
    ax2.legend(loc="upper left", fontsize=8)
    ax2.set_title("wind truth vs estimate, command")
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
