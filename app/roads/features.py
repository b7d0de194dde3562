"""Road features: one polyline per road, read from GeoJSON or OSM.

The GeoJSON contract: a FeatureCollection of LineString or MultiLineString features in WGS84
(lon, lat), each with an ``id`` (a property, or else the Feature's own ``id`` member; string or
number) and an optional ``oneway`` property (``yes``/``true``/``1``, ``-1``/``reverse``,
``no``/``false``/``0``, a boolean or an integer -1/0/1). A MultiLineString with several parts
becomes one road per part, ``<id>#<part>``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.roads.errors import RoadsError

# the oneway words of a GeoJSON road; OSM adds its own (app.roads.osm)
ONEWAY_WORDS = {
    "yes": 1,
    "true": 1,
    "1": 1,
    "-1": -1,
    "reverse": -1,
    "no": 0,
    "false": 0,
    "0": 0,
}


@dataclass(frozen=True, eq=False)
class RoadFeature:
    """One road polyline.

    Attributes
    ----------
    road_id : str
        Unique, stable id (``w<way id>`` for OSM ways).
    coords_lonlat : (n, 2) float64, WGS84 degrees (lon, lat), n >= 2, no consecutive duplicates.
    oneway : int
        0 both ways, 1 only in the geometry direction, -1 only against it.
    properties : dict
        JSON-serialisable attributes (name, highway, ...).
    node_ids : tuple of int or None
        OSM node id of each vertex, when the road came from OSM; roads are then connected by
        shared node ids rather than by identical coordinates.
    """

    road_id: str
    coords_lonlat: np.ndarray
    oneway: int
    properties: dict[str, Any]
    node_ids: tuple[int, ...] | None = None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, RoadFeature):
            return NotImplemented
        return (
            self.road_id == other.road_id
            and self.oneway == other.oneway
            and self.node_ids == other.node_ids
            and self.properties == other.properties
            and np.array_equal(self.coords_lonlat, other.coords_lonlat)
        )

    __hash__ = None  # type: ignore[assignment]  # holds an array and a dict


def parse_oneway(value: Any, where: str) -> int:
    """Oneway flag from a GeoJSON property or an OSM tag.

    Parameters
    ----------
    value : None, bool, int, float or str
    where : str
        Names the feature in the error message.

    Returns
    -------
    int : 0, 1 or -1
    """
    if value is None:
        return 0
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, int | float) and value in (-1, 0, 1):
        return int(value)
    if isinstance(value, str) and value.strip().lower() in ONEWAY_WORDS:
        return ONEWAY_WORDS[value.strip().lower()]
    raise RoadsError(
        f"{where}: oneway {value!r} is not understood; use yes/true/1, -1/reverse, no/false/0"
    )


def clean_coords(
    coords_lonlat: np.ndarray, node_ids: Sequence[int] | None = None
) -> tuple[np.ndarray, tuple[int, ...] | None]:
    """Drop consecutive duplicate vertices (same coordinates, or same OSM node id).

    Parameters
    ----------
    coords_lonlat : (n, 2) float64
    node_ids : sequence of n ints, optional

    Returns
    -------
    coords_lonlat : (m, 2) float64, read-only
    node_ids : tuple of m ints or None
    """
    coords = np.asarray(coords_lonlat, dtype=np.float64).reshape(-1, 2)
    keep = np.ones(len(coords), dtype=bool)
    if len(coords) > 1:
        same = np.all(coords[1:] == coords[:-1], axis=1)
        if node_ids is not None:
            ids = np.asarray(node_ids, dtype=np.int64)
            same |= ids[1:] == ids[:-1]
        keep[1:] = ~same
    out = np.ascontiguousarray(coords[keep])
    out.setflags(write=False)
    ids_out = (
        None
        if node_ids is None
        else tuple(int(n) for n, k in zip(node_ids, keep, strict=True) if k)
    )
    return out, ids_out


def _feature_id(feature: dict[str, Any], props: dict[str, Any], index: int) -> str:
    raw = props.get("id", feature.get("id"))
    if raw is None:
        raise RoadsError(f"feature {index}: no 'id' property (a string or a number is required)")
    if isinstance(raw, bool):
        raise RoadsError(f"feature {index}: id {raw!r} is a boolean, not a string or number")
    if isinstance(raw, int):
        return str(raw)
    if isinstance(raw, float):
        if not math.isfinite(raw):
            raise RoadsError(f"feature {index}: id {raw!r} is not a finite number")
        # 12.0 and 12 name the same road: JSON writers differ in how they print integers.
        return str(int(raw)) if raw.is_integer() else repr(raw)
    if isinstance(raw, str):
        if not raw.strip():
            raise RoadsError(f"feature {index}: id is an empty string")
        return raw
    raise RoadsError(f"feature {index}: id {raw!r} must be a string or a number")


def _line_coords(part: Any, where: str) -> np.ndarray:
    if not isinstance(part, list | tuple):
        raise RoadsError(f"{where}: coordinates must be a list of [lon, lat] positions")
    out = np.empty((len(part), 2), dtype=np.float64)
    for i, pos in enumerate(part):
        if (
            not isinstance(pos, list | tuple)
            or len(pos) < 2
            or not all(isinstance(c, int | float) and not isinstance(c, bool) for c in pos[:2])
        ):
            raise RoadsError(f"{where}: position {i} is {pos!r}, not [lon, lat]")
        out[i, 0] = pos[0]
        out[i, 1] = pos[1]
    bad = ~(
        np.isfinite(out).all(axis=1) & (np.abs(out[:, 0]) <= 180.0) & (np.abs(out[:, 1]) <= 90.0)
    )
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise RoadsError(
            f"{where}: position {i} ({out[i, 0]!r}, {out[i, 1]!r}) is outside lon [-180, 180], "
            "lat [-90, 90] (coordinates must be WGS84 lon, lat degrees)"
        )
    return out


def roads_from_geojson(doc: Any) -> list[RoadFeature]:
    """Roads from a parsed GeoJSON FeatureCollection.

    Parameters
    ----------
    doc : dict
        A GeoJSON FeatureCollection of LineString / MultiLineString features in WGS84.

    Returns
    -------
    list of RoadFeature, in feature order (parts of a MultiLineString in part order).

    Raises
    ------
    RoadsError
        Not a FeatureCollection; a feature without an id or with a duplicate id; geometry that
        is not a LineString or MultiLineString; coordinates out of range; a line with fewer
        than two distinct points; an oneway value that is not understood.
    """
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        kind = doc.get("type") if isinstance(doc, dict) else type(doc).__name__
        raise RoadsError(f"road GeoJSON must be a FeatureCollection, got {kind!r}")
    features = doc.get("features")
    if not isinstance(features, list):
        raise RoadsError("road GeoJSON FeatureCollection has no 'features' list")
    roads: list[RoadFeature] = []
    seen: dict[str, int] = {}
    for index, feature in enumerate(features):
        if not isinstance(feature, dict) or feature.get("type") != "Feature":
            raise RoadsError(f"feature {index}: not a GeoJSON Feature object")
        props = feature.get("properties") or {}
        if not isinstance(props, dict):
            raise RoadsError(f"feature {index}: properties must be an object")
        fid = _feature_id(feature, props, index)
        where = f"feature {index} (id {fid!r})"
        if fid in seen:
            raise RoadsError(f"{where}: duplicate id, also used by feature {seen[fid]}")
        seen[fid] = index
        geom = feature.get("geometry")
        if not isinstance(geom, dict):
            raise RoadsError(f"{where}: has no geometry")
        gtype = geom.get("type")
        parts: list[Any]
        if gtype == "LineString":
            parts = [geom.get("coordinates")]
        elif gtype == "MultiLineString":
            raw_parts = geom.get("coordinates")
            if not isinstance(raw_parts, list) or not raw_parts:
                raise RoadsError(f"{where}: MultiLineString has no parts")
            parts = raw_parts
        else:
            raise RoadsError(
                f"{where}: geometry is {gtype!r}; roads must be LineString or MultiLineString"
            )
        oneway = parse_oneway(props.get("oneway"), where)
        for p, part in enumerate(parts):
            pwhere = where if len(parts) == 1 else f"{where} part {p}"
            coords, _ = clean_coords(_line_coords(part, pwhere))
            if len(coords) < 2:
                raise RoadsError(f"{pwhere}: fewer than 2 distinct points")
            road_id = fid if len(parts) == 1 else f"{fid}#{p}"
            if len(parts) > 1:
                if road_id in seen:
                    raise RoadsError(
                        f"{pwhere}: road id {road_id!r} is already used by feature {seen[road_id]}"
                    )
                seen[road_id] = index
            properties = dict(props)
            if len(parts) > 1:
                properties["source_id"] = fid
                properties["part"] = p
            roads.append(RoadFeature(road_id, coords, oneway, properties))
    return roads
