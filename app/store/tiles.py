"""Vector tiles encoded by PostGIS (ST_AsMVT / ST_AsMVTGeom): the SQL lives here."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sqlalchemy import text
from sqlalchemy.orm import Session

_POSTGIS_MVT = text(
    """
    WITH f AS (
        SELECT * FROM unnest(
            CAST(:ids AS text[]), CAST(:wkb AS bytea[]), CAST(:n_trips AS integer[]),
            CAST(:n_devices AS integer[]), CAST(:length_m AS float8[]),
            CAST(:grade_deg AS float8[]), CAST(:grade_pct AS float8[])
        ) AS t(segment_id, wkb, n_trips, n_devices, length_m, grade_deg, grade_pct)
    ), q AS (
        SELECT segment_id, n_trips, n_devices, length_m, grade_deg, grade_pct,
               ST_AsMVTGeom(
                   ST_Transform(ST_SetSRID(ST_GeomFromWKB(wkb), 4326), 3857),
                   ST_TileEnvelope(:z, :x, :y), :extent, :buffer, true
               ) AS geom
        FROM f
    )
    SELECT ST_AsMVT(q, :layer, :extent, 'geom') FROM q WHERE geom IS NOT NULL
    """
)


def postgis_tile(
    session: Session,
    props: Sequence[dict[str, Any]],
    wkb: Sequence[bytes],
    z: int,
    x: int,
    y: int,
    *,
    extent: int,
    buffer: int,
    layer: str,
) -> bytes:
    """One Mapbox vector tile of the given features (WKB in WGS84, their properties)."""
    if not props:
        return b""
    result = session.execute(
        _POSTGIS_MVT,
        {
            "ids": [p["segment_id"] for p in props],
            "wkb": list(wkb),
            "n_trips": [p["n_trips"] for p in props],
            "n_devices": [p["n_devices"] for p in props],
            "length_m": [p["length_m"] for p in props],
            "grade_deg": [p.get("grade_deg") for p in props],
            "grade_pct": [p.get("grade_pct") for p in props],
            "z": z,
            "x": x,
            "y": y,
            "extent": extent,
            "buffer": buffer,
            "layer": layer,
        },
    ).scalar()
    return bytes(result or b"")
