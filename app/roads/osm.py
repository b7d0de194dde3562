"""Drivable roads from OpenStreetMap XML (plain, .gz, .bz2) or PBF files, read with pyosmium.

A way is a road when its ``highway`` tag is a drivable class (`DRIVABLE_HIGHWAYS`) and it is
not an area. ``road_id`` is ``w<way id>``; roads are connected where they share an OSM node.
Oneway: ``oneway=yes/true/1`` -> 1, ``-1/reverse`` -> -1, ``no/false/0`` and the time-dependent
``reversible`` / ``alternating`` -> 0 (both directions are driven at some time); motorways and
roundabouts are one-way unless tagged otherwise.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from app.roads.errors import RoadsError
from app.roads.features import ONEWAY_WORDS, RoadFeature, clean_coords

DRIVABLE_HIGHWAYS = frozenset(
    {
        "motorway",
        "trunk",
        "primary",
        "secondary",
        "tertiary",
        "motorway_link",
        "trunk_link",
        "primary_link",
        "secondary_link",
        "tertiary_link",
        "unclassified",
        "residential",
        "living_street",
        "service",
    }
)

# Tags copied into RoadFeature.properties (all strings, so JSON-serialisable).
KEPT_TAGS = (
    "name",
    "ref",
    "highway",
    "oneway",
    "junction",
    "maxspeed",
    "lanes",
    "surface",
    "bridge",
    "tunnel",
    "layer",
    "incline",
    "access",
)

_ONEWAY_TAGS = {**ONEWAY_WORDS, "reversible": 0, "alternating": 0}


def osm_oneway(tags: dict[str, str]) -> int:
    """Oneway flag of an OSM way from its tags (see the module docstring)."""
    value = tags.get("oneway")
    if value is not None and value.strip().lower() in _ONEWAY_TAGS:
        return _ONEWAY_TAGS[value.strip().lower()]
    highway = tags.get("highway", "")
    if highway == "motorway" or tags.get("junction") in ("roundabout", "circular"):
        return 1
    return 0


def roads_from_osm(path: str | Path) -> list[RoadFeature]:
    """Drivable roads of an OSM file.

    Parameters
    ----------
    path : str or Path
        ``.osm`` / ``.osm.gz`` / ``.osm.bz2`` (XML) or ``.osm.pbf`` / ``.pbf``.

    Returns
    -------
    list of RoadFeature in file order, with ``node_ids`` set. A way whose node locations are
    partly missing (cut by an extract) keeps its longest run of located nodes and gets
    ``properties["truncated"] = True``; ways with fewer than two distinct located nodes are
    skipped.

    Raises
    ------
    RoadsError
        Missing file or a file that pyosmium cannot parse.
    """
    p = Path(path)
    if not p.is_file():
        raise RoadsError(f"OSM file not found: {p}")
    return _read_osm(p, f"OSM file {p.name}")


def _read_osm(p: Path, label: str) -> list[RoadFeature]:
    # imported here: a GeoJSON network (what `roadgrade estimate` is usually given) needs none
    import osmium

    roads: list[RoadFeature] = []
    try:
        processor = (
            osmium.FileProcessor(str(p), osmium.osm.NODE | osmium.osm.WAY)
            .with_locations()
            .with_filter(osmium.filter.KeyFilter("highway"))
        )
        for obj in processor:
            if not isinstance(obj, osmium.osm.Way):
                continue
            tags = {t.k: t.v for t in obj.tags}
            if tags.get("highway") not in DRIVABLE_HIGHWAYS or tags.get("area") == "yes":
                continue
            road = _way_to_road(obj, tags)
            if road is not None:
                roads.append(road)
    except RuntimeError as exc:
        raise RoadsError(f"cannot read {label}: {exc}") from None
    return roads


def _way_to_road(way: Any, tags: dict[str, str]) -> RoadFeature | None:
    n = len(way.nodes)
    ids = np.empty(n, dtype=np.int64)
    coords = np.full((n, 2), np.nan)
    for i, node in enumerate(way.nodes):
        ids[i] = node.ref
        loc = node.location
        if loc.valid():
            coords[i, 0] = loc.lon
            coords[i, 1] = loc.lat
    valid = np.isfinite(coords[:, 0])
    truncated = not bool(valid.all())
    if truncated:
        # Longest run of consecutive located nodes: joining runs across a gap would draw a
        # straight road through the missing part.
        edges = np.diff(np.concatenate(([0], valid.astype(np.int8), [0])))
        starts = np.flatnonzero(edges == 1)
        stops = np.flatnonzero(edges == -1)
        if starts.size == 0:
            return None
        k = int(np.argmax(stops - starts))
        coords = coords[starts[k] : stops[k]]
        ids = ids[starts[k] : stops[k]]
    clean, node_ids = clean_coords(coords, ids.tolist())
    if len(clean) < 2:
        return None
    properties: dict[str, Any] = {k: tags[k] for k in KEPT_TAGS if k in tags}
    properties["osm_way_id"] = int(way.id)
    if truncated:
        properties["truncated"] = True
    return RoadFeature(f"w{way.id}", clean, osm_oneway(tags), properties, node_ids)


def roads_from_osm_bytes(data: bytes, suffix: str) -> list[RoadFeature]:
    """Drivable roads from the bytes of an uploaded OSM file.

    Parameters
    ----------
    data : bytes
        File content.
    suffix : str
        The file type, as the file name would end: ``.osm``, ``.osm.gz``, ``.osm.bz2``,
        ``.osm.pbf`` or ``.pbf`` (pyosmium chooses its parser by the name).

    Returns
    -------
    list of RoadFeature (see `roads_from_osm`).
    """
    sfx = suffix.lower() if suffix.startswith(".") else "." + suffix.lower()
    if sfx not in (".osm", ".osm.gz", ".osm.bz2", ".osm.pbf", ".pbf"):
        raise RoadsError(
            f"OSM upload type {suffix!r} is not one of .osm, .osm.gz, .osm.bz2, .osm.pbf, .pbf"
        )
    if not data:
        raise RoadsError("OSM upload is empty")
    fd, name = tempfile.mkstemp(suffix=sfx, prefix="roadgrade-osm-")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        return _read_osm(Path(name), f"OSM upload ({sfx})")
    finally:
        os.unlink(name)
