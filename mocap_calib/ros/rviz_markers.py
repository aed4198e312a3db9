"""RViz markers from world-frame geometry in the rig's unit (what the visualizer draws)."""

from __future__ import annotations

from typing import Any

from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker

from mocap_calib.core.geometry.camera import Array

__all__ = ['marker_msg']


def marker_msg(
    stamp: Any,
    frame_id: str,
    ns: str,
    mid: int,
    kind: str,
    color: tuple[float, float, float],
    *,
    scale: float,
    points: Array | None = None,
    segments: Array | None = None,
    lifetime_s: float = 0.0,
    alpha: float = 1.0,
    unit_mm: float = 1.0,
) -> Any:
    """One ``visualization_msgs/Marker`` of type ``kind`` in ``frame_id``.

    ``points`` (N, 3) or ``segments`` (S, 2, 3) are in the rig's unit, ``unit_mm`` mm
    long (mm by default: 10 for cm), and converted to m (REP 103); a TEXT_VIEW_FACING
    marker stands at the first point. ``scale`` is metres.
    """
    m = Marker()
    m.header.stamp = stamp
    m.header.frame_id = frame_id
    m.ns, m.id = ns, mid
    m.type = getattr(Marker, kind)
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = scale
    m.color.r, m.color.g, m.color.b, m.color.a = (*color, alpha)
    xyz = points if points is not None else segments.reshape(-1, 3)  # type: ignore[union-attr]
    to_m = unit_mm / 1000.0
    if kind == 'TEXT_VIEW_FACING':
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) * to_m for v in xyz[0])
    else:
        m.points = [Point(x=float(x) * to_m, y=float(y) * to_m, z=float(z) * to_m)
                    for x, y, z in xyz]  # fmt: skip
    sec = int(lifetime_s)
    m.lifetime.sec, m.lifetime.nanosec = sec, int(round((lifetime_s - sec) * 1e9))
    return m
