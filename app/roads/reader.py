"""Read road files of any supported type, chosen by the file name."""

from __future__ import annotations

import bz2
import gzip
from pathlib import Path

import orjson

from app.roads.errors import RoadsError
from app.roads.features import RoadFeature, roads_from_geojson
from app.roads.osm import roads_from_osm

GEOJSON_SUFFIXES = (".geojson", ".json", ".geojson.gz", ".json.gz")
OSM_SUFFIXES = (".osm", ".osm.gz", ".osm.bz2", ".osm.pbf", ".pbf")


def _read_bytes(path: Path) -> bytes:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise RoadsError(f"road file not found: {path}") from None
    except OSError as exc:
        raise RoadsError(f"cannot read road file {path}: {exc.strerror}") from None
    name = path.name.lower()
    try:
        if name.endswith(".gz"):
            return gzip.decompress(data)
        if name.endswith(".bz2"):
            return bz2.decompress(data)
    except (OSError, EOFError, ValueError) as exc:
        raise RoadsError(f"road file {path} is not valid compressed data: {exc}") from None
    return data


def read_roads(path: str | Path) -> list[RoadFeature]:
    """Read roads from a file, choosing the reader by the file name.

    Parameters
    ----------
    path : str or Path
        ``.geojson`` / ``.json`` (optionally ``.gz``), or OSM ``.osm``, ``.osm.gz``,
        ``.osm.bz2`` (XML) and ``.osm.pbf`` / ``.pbf``.

    Returns
    -------
    list of RoadFeature

    Raises
    ------
    RoadsError
        Unknown file type, unreadable file or bad content.
    """
    p = Path(path)
    name = p.name.lower()
    if name.endswith(GEOJSON_SUFFIXES):
        data = _read_bytes(p)
        try:
            doc = orjson.loads(data)
        except orjson.JSONDecodeError as exc:
            raise RoadsError(f"road file {p} is not valid JSON: {exc}") from None
        return roads_from_geojson(doc)
    if name.endswith(OSM_SUFFIXES):
        return roads_from_osm(p)
    raise RoadsError(
        f"road file {p.name!r}: unknown type; expected one of "
        f"{', '.join(GEOJSON_SUFFIXES + OSM_SUFFIXES)}"
    )
