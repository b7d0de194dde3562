"""The grade at a point for a direction of travel (GET /v1/grade).

The point is placed on the road network's own plane (`RoadNetwork.projection`), its nearby
segments come from the network's spatial index, and distances along a segment and headings are
the network's, so they are those of the profiles the core computed on the same geometry.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import TYPE_CHECKING

import numpy as np
import shapely
from sqlalchemy.orm import Session

from app.store import segments as store_segments

if TYPE_CHECKING:
    from app.roads import RoadNetwork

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


def _value_near(values: np.ndarray, i: int, reach: int = 2) -> float | None:
    n = values.size
    for d in range(reach + 1):
        for j in (i - d, i + d):
            if 0 <= j < n and np.isfinite(values[j]):
                return float(values[j])
    return None


def grade_at(
    session: Session,
    network: RoadNetwork | None,
    lon: float,
    lat: float,
    bearing_deg: float | None,
    *,
    radius_m: float,
    min_devices: int,
) -> GradeAtPoint | None:
    """The nearest published segment within `radius_m` that runs along `bearing_deg`."""
    if network is None or not len(network):
        return None
    x, y = network.projection.to_xy(lon, lat)
    point = shapely.Point(float(x), float(y))
    near = network.tree.query(point, predicate="dwithin", distance=radius_m)
    ids = [network.segments[int(i)].segment_id for i in near]
    published = {
        p.segment.segment_id: p
        for p in store_segments.published_by_ids(session, ids, min_devices=min_devices)
    }
    best: tuple[float, GradeAtPoint] | None = None
    for index in near:
        cand = published.get(network.segments[int(index)].segment_id)
        if cand is None:
            continue
        line = network.lines[int(index)]
        dist = float(line.distance(point))
        s_m = float(line.project(point))
        heading = float(network.heading_at(int(index), s_m))
        forward = True
        if bearing_deg is not None:
            diff = abs((bearing_deg - heading + 180.0) % 360.0 - 180.0)
            forward = diff <= 90.0
            if min(diff, 180.0 - diff) > MAX_HEADING_DIFF_DEG:
                continue
        arrays = cand.arrays()
        i = min(int(s_m // cand.estimate.step_m), max(arrays["grade_deg"].size - 1, 0))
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
