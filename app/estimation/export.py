"""GeoJSON output of `roadgrade estimate` (contract section 4) and of the trip-only mode."""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

from app.estimation.products import SegmentEstimate, TrackProfile, TripResult


def _nullable(values: np.ndarray, decimals: int = 4) -> list[float | None]:
    return [
        None if not math.isfinite(v) else round(float(v), decimals)
        for v in np.asarray(values, float)
    ]


def segment_feature(
    segment: Any, est: SegmentEstimate, extra: dict[str, Any] | None = None
) -> dict[str, Any]:
    """One Feature per segment: geometry in the segment's direction, profile at i * step_m."""
    props: dict[str, Any] = {
        "segment_id": segment.segment_id,
        "length_m": round(float(segment.length_m), 3),
        "n_trips": int(est.n_trips),
        "n_devices": int(est.n_devices),
        "profile": {
            "step_m": float(est.step_m),
            "grade_deg": _nullable(est.grade_deg),
            "spread_deg": _nullable(est.spread_deg),
        },
        "method": est.method,
        "coverage": round(est.coverage, 4),
    }
    if extra:
        props.update(extra)
    coords = np.asarray(segment.coords_lonlat)
    return {
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": np.round(coords, 8).tolist()},
        "properties": props,
    }


def pass_feature(
    segment: Any, grade_deg: np.ndarray, step_m: float, direction: int
) -> dict[str, Any]:
    """One trip's own profile (Indiv-Prof) on a segment, for `roadgrade estimate --individual`."""
    return {
        "type": "Feature",
        "geometry": {
            "type": "LineString",
            "coordinates": np.round(np.asarray(segment.coords_lonlat), 8).tolist(),
        },
        "properties": {
            "segment_id": segment.segment_id,
            "length_m": round(float(segment.length_m), 3),
            "n_trips": 1,
            "direction": int(direction),
            "profile": {"step_m": float(step_m), "grade_deg": _nullable(grade_deg)},
        },
    }


def individual_features(result: TripResult, network: Any, step_m: float) -> list[dict[str, Any]]:
    """Every pass of a trip as a segment Feature of its Indiv-Prof, at the output step."""
    from app.estimation.grid import profile_points

    feats = []
    for p in result.passes:
        seg = network.segment(p.segment_id)
        n = int(np.ceil(seg.length_m / p.profile_step_m))
        row = np.full(n, np.nan)
        hi = min(p.profile_i0 + p.indiv_deg.size, n)
        row[p.profile_i0 : hi] = p.indiv_deg[: hi - p.profile_i0]
        grade = profile_points(row, p.profile_step_m, step_m, seg.length_m)
        feats.append(pass_feature(seg, grade, step_m, p.direction))
    return feats


def track_feature(
    trip_id: str, track: TrackProfile, step_m: float = 1.0, level: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The trip-only profile: a LineString through the profile's points (one coordinate per
    profile value), distances measured along the trip by its speed (odometer). `level`: what
    set the profile's level (offset, its standard error, the sources' shares), added as is."""
    k = max(round(step_m / track.step_m), 1)
    n = track.grade_deg.size // k
    g = track.grade_deg[: n * k].reshape(n, k)
    cnt = np.isfinite(g).sum(axis=1)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN bins: NaN, as intended
        grade = np.where(cnt > 0, np.nanmean(g, axis=1), np.nan)
    lon = track.lon_deg[: n * k : k]
    lat = track.lat_deg[: n * k : k]
    return {
        "type": "Feature",
        "geometry": {
            "type": "LineString",
            "coordinates": np.round(np.column_stack([lon, lat]), 8).tolist(),
        },
        "properties": {
            "trip_id": trip_id,
            "length_m": round(float(n * step_m), 3),
            "n_trips": 1,
            "profile": {"step_m": float(step_m), "grade_deg": _nullable(grade)},
            "distance": "along the trip, from its speed",
            **({"level": level} if level is not None else {}),
        },
    }


def level_summary(result: TripResult) -> dict[str, Any]:
    """What set a trip's level: offset (deg, direction of travel), method, standard error and
    each height source's share of the weight."""
    return {
        "offset_deg": round(result.offset_deg, 4),
        "method": result.offset_method,
        "offset_se_deg": None if result.offset_se_deg is None else round(result.offset_se_deg, 4),
        "sources": {k: v["share"] for k, v in result.level_sources.items()},
    }


def feature_collection(features: list[dict[str, Any]], **meta: Any) -> dict[str, Any]:
    fc: dict[str, Any] = {"type": "FeatureCollection", "features": features}
    if meta:
        fc["roadgrade"] = meta
    return fc
