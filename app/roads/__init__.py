"""Road network import (GeoJSON, OSM XML/PBF) and the segment graph used by map matching.

See `app.roads.features` for the GeoJSON contract, `app.roads.osm` for OSM rules and
`app.roads.network` for splitting at intersections and segment ids; the metric plane is
`app.geodesy.LocalProjection`.
"""

from app.roads.errors import RoadsError
from app.roads.features import RoadFeature, roads_from_geojson
from app.roads.network import NodeGraph, RoadNetwork, Segment, TurnGraph, build_network
from app.roads.osm import DRIVABLE_HIGHWAYS, roads_from_osm, roads_from_osm_bytes
from app.roads.reader import read_roads

__all__ = [
    "DRIVABLE_HIGHWAYS",
    "NodeGraph",
    "RoadFeature",
    "RoadNetwork",
    "RoadsError",
    "Segment",
    "TurnGraph",
    "build_network",
    "read_roads",
    "roads_from_geojson",
    "roads_from_osm",
    "roads_from_osm_bytes",
]
