"""Ground truth of a simulated world: the true grade of every road, by distance along it."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson


@dataclass
class RoadTruth:
    """True surface of one road: grade (deg) and elevation (m) every `step_m` from its start.

    `vertex_lonlat` are the road's vertices as written to roads.geojson, `vertex_s_m` their
    distances along the road.
    """

    road_id: str
    step_m: float
    grade_deg: np.ndarray
    z_m: np.ndarray
    vertex_lonlat: np.ndarray
    vertex_s_m: np.ndarray

    def grade_at(self, s_m: np.ndarray) -> np.ndarray:
        s = np.asarray(s_m, float)
        grid = np.arange(self.grade_deg.size) * self.step_m
        out = np.interp(s, grid, self.grade_deg)
        out[(s < -1e-6) | (s > grid[-1] + 1e-6)] = np.nan
        return out


@dataclass
class Truth:
    roads: dict[str, RoadTruth]
    meta: dict[str, Any] = field(default_factory=dict)

    def segment_grade(
        self, road_id: str, coords_lonlat: np.ndarray, distance_m: np.ndarray
    ) -> np.ndarray:
        """True grade (deg, in the segment's geometry direction) at distances along a segment.

        The segment is located on its road by its first and last vertex, so any splitting
        scheme works; returns NaN for a road the world does not know.
        """
        road = self.roads.get(road_id)
        if road is None:
            return np.full(np.shape(distance_m), np.nan)
        first = np.asarray(coords_lonlat[0])
        last = np.asarray(coords_lonlat[-1])
        d0 = np.hypot(*(road.vertex_lonlat - first).T)
        d1 = np.hypot(*(road.vertex_lonlat - last).T)
        s0 = road.vertex_s_m[int(np.argmin(d0))]
        s1 = road.vertex_s_m[int(np.argmin(d1))]
        sign = 1.0 if s1 >= s0 else -1.0
        return sign * road.grade_at(s0 + sign * np.asarray(distance_m, float))

    def to_json_bytes(self) -> bytes:
        roads = {
            rid: {
                "step_m": r.step_m,
                "grade_deg": np.round(r.grade_deg, 5),
                "z_m": np.round(r.z_m, 4),
                "vertex_lonlat": r.vertex_lonlat,
                "vertex_s_m": np.round(r.vertex_s_m, 4),
            }
            for rid, r in self.roads.items()
        }
        return orjson.dumps(
            {"schema": "roadgrade.truth/v1", "roads": roads, "meta": self.meta},
            option=orjson.OPT_SERIALIZE_NUMPY,
        )


def load_truth(path: str | Path) -> Truth:
    """Read a truth.json written by `roadgrade simulate`."""
    doc = orjson.loads(Path(path).read_bytes())
    roads = {
        rid: RoadTruth(
            rid,
            float(r["step_m"]),
            np.asarray(r["grade_deg"], float),
            np.asarray(r["z_m"], float),
            np.asarray(r["vertex_lonlat"], float),
            np.asarray(r["vertex_s_m"], float),
        )
        for rid, r in doc["roads"].items()
    }
    return Truth(roads, doc.get("meta", {}))
