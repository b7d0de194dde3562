"""The grade at a point for a direction of travel (GET /v1/grade)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime

import numpy as np
import shapely

from app.store.segments import PublishedSegment

EARTH_RADIUS_M = 6_371_008.8
# A candidate whose direction differs from the travel bearing by more than this is a crossing
# road, not the one being driven.
MAX_HEADING_DIFF_DEG = 60.0


@dataclass(frozen=True)
class GradeAtPoint:
    segment_id: str
    distance_along_m: float
    distance_to_segment_m: float
    direction: str  # "forward" (geometry direction) or "backward"
    segment_bearing_deg: float
    grade_deg: float | None
    spread_deg: float | None
    n_trips: int
    n_devices: int
    updated_at: datetime


def metres_per_degree(lat_deg: float) -> tuple[float, float]:
    """(metres per degree of longitude, of latitude) at `lat_deg` (equirectangular)."""
    m_lat = math.pi / 180.0 * EARTH_RADIUS_M
    return m_lat * max(math.cos(math.radians(lat_deg)), 1e-6), m_lat


def _value_near(values: np.ndarray, i: int, reach: int = 2) -> float | None:
    n = values.size
    for d in range(reach + 1):
        for j in (i - d, i + d):
            if 0 <= j < n and np.isfinite(values[j]):
                return float(values[j])
    return None


def grade_at(
    candidates: list[PublishedSegment],
    lon: float,
    lat: float,
    bearing_deg: float | None,
    radius_m: float,
) -> GradeAtPoint | None:
    """The nearest published segment within `radius_m` that runs along `bearing_deg`."""
    mx, my = metres_per_degree(lat)
    origin = shapely.Point(0.0, 0.0)
    best: tuple[float, GradeAtPoint] | None = None
    for cand in candidates:
        coords = shapely.get_coordinates(cand.segment.geom)
        xy = np.column_stack([(coords[:, 0] - lon) * mx, (coords[:, 1] - lat) * my])
        line = shapely.LineString(xy)
        dist = float(line.distance(origin))
        if dist > radius_m or line.length <= 0:
            continue
        s_local = float(line.project(origin))
        a = line.interpolate(max(s_local - 1.0, 0.0))
        b = line.interpolate(min(s_local + 1.0, line.length))
        heading = math.degrees(math.atan2(b.x - a.x, b.y - a.y)) % 360.0
        forward = True
        if bearing_deg is not None:
            diff = abs((bearing_deg - heading + 180.0) % 360.0 - 180.0)
            forward = diff <= 90.0
            if min(diff, 180.0 - diff) > MAX_HEADING_DIFF_DEG:
                continue
        # Distances on the stored profile are along the core's metric length.
        scale = cand.segment.length_m / line.length
        s_m = s_local * scale
        arrays = cand.arrays()
        step = cand.estimate.step_m
        i = min(int(s_m // step), max(arrays["grade_deg"].size - 1, 0))
        grade = _value_near(arrays["grade_deg"], i)
        spread = _value_near(arrays["spread_deg"], i)
        if grade is not None and not forward:
            grade = -grade
        answer = GradeAtPoint(
            segment_id=cand.segment.segment_id,
            distance_along_m=round(s_m, 2),
            distance_to_segment_m=round(dist, 2),
            direction="forward" if forward else "backward",
            segment_bearing_deg=round(heading if forward else (heading + 180.0) % 360.0, 1),
            grade_deg=None if grade is None else round(grade, 3),
            spread_deg=None if spread is None else round(spread, 3),
            n_trips=cand.estimate.n_trips,
            n_devices=cand.estimate.n_devices,
            updated_at=cand.estimate.updated_at,
        )
        if best is None or dist < best[0]:
            best = (dist, answer)
    return None if best is None else best[1]
