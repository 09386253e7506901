#!/usr/bin/env python3
"""Render the node's ``~/visualization`` MarkerArray with matplotlib (the README's picture).

    .venv/bin/python scripts/render_visualization.py [--bag bags/vigorous] [--at 6.0] [--out docs/visualization.png]

Replays the bag offline through the node's Estimator up to ``--at`` seconds, takes the estimate with
the largest bending q in the last second, builds the MarkerArray with the node's own
:class:`flexmanip_estimator.ros.outputs.LinkView` and draws its markers (body, link centreline,
measured markers, contact point, λ and the input force): the same message RViz would show.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from builtin_interfaces.msg import Time  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from flexmanip_estimator.contact import contact_state, unit_normal  # noqa: E402
from flexmanip_estimator.io import convert  # noqa: E402
from flexmanip_estimator.model.rotations import quat_to_matrix  # noqa: E402

NS = 1_000_000_000


def _rgba(m: Marker) -> tuple[float, float, float, float]:
    return (m.color.r, m.color.g, m.color.b, m.color.a)


def _xyz(points: Any) -> np.ndarray:
    return np.array([[p.x, p.y, p.z] for p in points]).reshape(-1, 3)


def _box_edges(m: Marker) -> list[np.ndarray]:
    o = m.pose.orientation
    R = quat_to_matrix([o.x, o.y, o.z, o.w])
    c = np.array([m.pose.position.x, m.pose.position.y, m.pose.position.z])
    h = 0.5 * np.array([m.scale.x, m.scale.y, m.scale.z])
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h @ R.T + c
    return [corners[[i, j]] for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]


def draw(ax: Any, arr: MarkerArray, view: str) -> None:
    """Draw the markers of ``arr`` on a 3-D axes (``view`` "3d") or a 2-D x-z axes ("xz")."""
    def plot(P: np.ndarray, **kw: Any) -> None:
        if view == "3d":
            ax.plot(P[:, 0], P[:, 1], P[:, 2], **kw)
        else:
            ax.plot(P[:, 0], P[:, 2], **kw)

    for m in arr.markers:
        col = _rgba(m)
        if m.type == Marker.CUBE:
            for e in _box_edges(m):
                plot(e, color=col[:3], lw=1.0, alpha=0.8)
        elif m.type == Marker.LINE_STRIP:
            plot(_xyz(m.points), color=col, lw=4.0, label="link centreline (estimated a, b)", zorder=3)
        elif m.type in (Marker.SPHERE_LIST, Marker.SPHERE):
            P = _xyz(m.points) if m.type == Marker.SPHERE_LIST else _xyz([m.pose.position])
            label = "measured markers" if m.type == Marker.SPHERE_LIST else "contact point P_C"
            plot(P, color=col, marker="o", ms=8 if m.type == Marker.SPHERE_LIST else 11, ls="none", label=label,
                 zorder=4 if m.type == Marker.SPHERE_LIST else 2, mfc="none" if m.type == Marker.SPHERE else col,
                 mew=2)
        elif m.type == Marker.ARROW:
            a, b = _xyz(m.points)
            label = {4: "lambda (end-effector on stand)", 5: "input force at the handle F/T"}.get(m.id, "")
            plot(np.array([a, b]), color=col, lw=1.6, alpha=0.75, label=label, zorder=5)
            plot(b[None], color=col, marker="v" if b[2] < a[2] else "^", ms=7, ls="none", alpha=0.75, zorder=5)


def render(arr: MarkerArray, out: Path, title: str = "") -> None:
    """Write a PNG with a 3-D view and the x-z side view of the MarkerArray."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(10.0, 5.0), dpi=90)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    draw(ax3, arr, "3d")
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.view_init(elev=18, azim=-60)
    pts = np.vstack([_xyz(m.points) for m in arr.markers if m.points] + [
        _xyz([m.pose.position]) for m in arr.markers])
    mid, span = 0.5 * (pts.max(0) + pts.min(0)), 0.55 * float((pts.max(0) - pts.min(0)).max())
    for setter, k in ((ax3.set_xlim, 0), (ax3.set_ylim, 1), (ax3.set_zlim, 2)):
        setter(mid[k] - span, mid[k] + span)
    ax2 = fig.add_subplot(1, 2, 2)
    draw(ax2, arr, "xz")
    ax2.set_aspect("equal")
    ax2.set_xlabel("x (m, world)")
    ax2.set_ylabel("z (m, world)")
    ax2.grid(alpha=0.3)
    ax2.legend(loc="center left", bbox_to_anchor=(1.02, 0.5), fontsize=8, framealpha=0.8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Replay, build the MarkerArray as the node does, render it."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bag", default=str(ROOT / "bags" / "vigorous"))
    ap.add_argument("--at", type=float, default=6.0, help="bag time (s) up to which to replay")
    ap.add_argument("--out", default=str(ROOT / "docs" / "visualization.png"))
    a = ap.parse_args(argv)

    from flexmanip_estimator.estimation.estimator import Estimator
    from flexmanip_estimator.params import load_params_file
    from flexmanip_estimator.replay.bag import INPUT_ROLES, BagReader, role_topics
    from flexmanip_estimator.rig import RigParams
    from flexmanip_estimator.ros.outputs import FORCE_SCALE, LinkView

    bag = Path(a.bag)
    values = load_params_file(bag.parent / f"{bag.name}.params.yaml")
    rig = RigParams.from_params(values)
    est = Estimator(rig, values)
    best: tuple[float, Any, Any, Any] | None = None
    pose = markers = None
    with BagReader(bag, role_topics(values)) as reader:
        info = reader.info()
        start = info.start_ns
        stop = start + int(a.at * NS)
        est_started = False
        for role, _, msg in reader.messages(INPUT_ROLES, stop_ns=stop, check_counts=False):
            if role == "pose":
                pose = convert.pose_from_msg(msg)
                est.on_pose(*pose, msg.header.frame_id)
            elif role == "twist":
                est.on_twist(*convert.twist_from_msg(msg))
            elif role == "markers":
                markers = convert.markers_from_msg(msg)
                est.on_markers(*markers, msg.header.frame_id)
            elif role == "input_wrench":
                w = convert.wrench_from_msg(msg)
                if not est_started:
                    est.tare(0.5)  # the bundled bags start hands-off, as the replay's default tare
                    est_started = True
                e = est.on_wrench(*w)
                if getattr(e, "lam", None) is not None and w[0] > stop - NS and (best is None or e.q > best[0]):
                    best = (e.q, e, pose, markers)
    if best is None:
        print("no estimate in the window", file=sys.stderr)
        return 1
    _, e, (_, p, quat), (_, pts) = best
    view = LinkView(rig, values)
    stamp = Time(sec=e.stamp_ns // NS, nanosec=e.stamp_ns % NS)
    arr = view.update(stamp, ab=e.ab, position=p, quat=quat, markers_world=pts, contact_point=est.contact_point,
                      lam=e.lam, force_body=e.tau[:3])
    fn, ft, _ = contact_state(e.lam.tolist(), unit_normal(values["contact.normal"]), 0.0)
    t = (e.stamp_ns - start) / NS
    title = (f"~/visualization, bag {bag.name} at t = {t:.2f} s (arrows {FORCE_SCALE * 100:g} cm/N): "
             f"q = {e.q * 1e3:.1f} mm\nlambda = [{', '.join(f'{x:.2f}' for x in e.lam)}] N; ~/contact_state with "
             f"n = {values['contact.normal']}: F_n = {fn:.2f} N, |F_t| = {ft:.2f} N")
    render(arr, Path(a.out), title)
    print(f"{a.out}: {title}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
