"""The segment graph: roads split at intersections, in a local metric plane.

A road is split at every vertex that is an intersection (shared by two or more roads, or used
twice by one road) and at its ends. OSM roads are connected by shared node ids, other roads by
identical coordinates. Each piece between split points is a `Segment` with the id
``f"{road_id}:{k}"``, k the index of its first vertex in the road's vertex list, so ids are stable
across re-imports of the same data. Lengths are measured in the network's `LocalProjection`
(transverse Mercator centred on the bounding box centre; see its docstring for the scale error).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike
from scipy import sparse

from app.geodesy import GeodesyError, LocalProjection
from app.roads.errors import RoadsError
from app.roads.features import RoadFeature, clean_coords

# Pieces shorter than this carry no geometry (two OSM nodes at one place); they are dropped.
MIN_SEGMENT_LENGTH_M = 1e-3


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Segment:
    """A road piece between two nodes of the graph.

    Attributes
    ----------
    segment_id : str
        ``f"{road_id}:{k}"``, k the index of the first vertex in the road's vertex list.
    road_id : str
    coords_lonlat : (n, 2) float64, WGS84 degrees.
    xy_m : (n, 2) float64, metres in the network's `LocalProjection`.
    cum_m : (n,) float64, distance along the polyline from its first vertex, metres.
    length_m : float, ``cum_m[-1]``.
    oneway : int
        0 both ways, 1 only in this segment's geometry direction, -1 only against it.
    start_node, end_node : int
        Indices into `RoadNetwork.node_xy` of the first and last vertex.
    properties : dict
        The road's properties (name, highway, ...).
    """

    segment_id: str
    road_id: str
    coords_lonlat: np.ndarray
    xy_m: np.ndarray
    cum_m: np.ndarray
    length_m: float
    oneway: int
    start_node: int
    end_node: int
    properties: dict[str, Any]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Segment):
            return NotImplemented
        return (
            self.segment_id == other.segment_id
            and self.road_id == other.road_id
            and self.length_m == other.length_m
            and self.oneway == other.oneway
            and self.start_node == other.start_node
            and self.end_node == other.end_node
            and self.properties == other.properties
            and np.array_equal(self.coords_lonlat, other.coords_lonlat)
            and np.array_equal(self.xy_m, other.xy_m)
            and np.array_equal(self.cum_m, other.cum_m)
        )

    __hash__ = None  # type: ignore[assignment]  # holds arrays


@dataclass(frozen=True)
class NodeGraph:
    """Directed graph of the network's nodes, one edge per drivable segment direction.

    Parallel segments between the same two nodes keep only the shortest; loops (a segment that
    starts and ends at one node) are not edges, since they never shorten a route.

    Attributes
    ----------
    matrix : scipy.sparse.csr_matrix, (k, k)
        Edge lengths in metres, rows = from-node, sorted column indices per row.
    edge_segment : (m,) int64
        Segment index of each stored edge, aligned with ``matrix.data``.
    edge_direction : (m,) int8
        +1 when the edge runs along the segment geometry, -1 against it.
    """

    matrix: sparse.csr_matrix
    edge_segment: np.ndarray
    edge_direction: np.ndarray

    def edge(self, from_node: int, to_node: int) -> tuple[int, int]:
        """(segment index, direction) of the edge from_node -> to_node; KeyError if none."""
        lo, hi = self.matrix.indptr[from_node], self.matrix.indptr[from_node + 1]
        cols = self.matrix.indices[lo:hi]
        j = int(np.searchsorted(cols, to_node))
        if j >= cols.size or cols[j] != to_node:
            raise KeyError(f"no edge from node {from_node} to node {to_node}")
        return int(self.edge_segment[lo + j]), int(self.edge_direction[lo + j])


@dataclass(frozen=True)
class TurnGraph:
    """The segment (line) graph: directed segments and the turns between them.

    State ``2 * s`` is segment s driven along its geometry, ``2 * s + 1`` against it. A turn
    a -> b exists where a's exit node is b's entry node and b is allowed by its oneway flag;
    turning back onto the same segment (a U-turn) only at a dead end (a node with one segment
    end). Routing on this graph rather than on nodes keeps routes from doubling back on short
    segments, which a node graph allows for free.

    Attributes
    ----------
    matrix : scipy.sparse.csr_matrix, (2 n_segments, 2 n_segments)
        Turn weights: the length of the segment being left, metres. The route distance from the
        exit of a to the entry of b is therefore ``dist(a, b) - length(a)``.
    allowed : (2 n_segments,) bool, the direction may be driven.
    """

    matrix: sparse.csr_matrix
    allowed: np.ndarray

    @staticmethod
    def state(seg_index: ArrayLike, direction: ArrayLike) -> np.ndarray:
        """State id of (segment, direction +1 / -1)."""
        return 2 * np.asarray(seg_index, dtype=np.int64) + (np.asarray(direction) < 0)

    @staticmethod
    def segment_direction(state: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(segment index, direction) of state ids."""
        st = np.asarray(state, dtype=np.int64)
        return st // 2, np.where(st % 2 == 0, 1, -1).astype(np.int8)


class RoadNetwork:
    """Segments, their nodes and a spatial index, all in one `LocalProjection`.

    Build it with `build_network` (from roads) or `RoadNetwork.from_segments` (from stored
    segments). Segment geometry is immutable (read-only arrays).

    Attributes
    ----------
    segments : list of Segment
    projection : LocalProjection
    node_xy : (k, 2) float64, node positions in metres.
    length_m, oneway, start_node, end_node : (n_segments,) arrays of the segment fields.
    vertex_offset : (n_segments + 1,) int64, segment s owns vertices
        ``vertex_offset[s]:vertex_offset[s + 1]`` of `vertex_xy_m` / `vertex_cum_m`.
    """

    def __init__(
        self, segments: Sequence[Segment], projection: LocalProjection, node_xy: np.ndarray
    ) -> None:
        self.segments = list(segments)
        self.projection = projection
        self.node_xy = _readonly(np.asarray(node_xy, dtype=np.float64).reshape(-1, 2))
        self._index: dict[str, int] = {}
        for i, seg in enumerate(self.segments):
            if seg.segment_id in self._index:
                raise RoadsError(f"duplicate segment id {seg.segment_id!r}")
            self._index[seg.segment_id] = i
        n_seg = len(self.segments)
        counts = np.array([len(s.cum_m) for s in self.segments], dtype=np.int64)
        self.vertex_offset = np.zeros(n_seg + 1, dtype=np.int64)
        np.cumsum(counts, out=self.vertex_offset[1:])
        self.length_m = np.array([s.length_m for s in self.segments], dtype=np.float64)
        self.oneway = np.array([s.oneway for s in self.segments], dtype=np.int8)
        self.start_node = np.array([s.start_node for s in self.segments], dtype=np.int64)
        self.end_node = np.array([s.end_node for s in self.segments], dtype=np.int64)
        if n_seg:
            self._xy = _readonly(np.concatenate([s.xy_m for s in self.segments]))
            self._cum = _readonly(np.concatenate([s.cum_m for s in self.segments]))
            lonlat = np.concatenate([s.coords_lonlat for s in self.segments])
        else:
            self._xy = np.zeros((0, 2))
            self._cum = np.zeros(0)
            lonlat = np.zeros((0, 2))
        # Vertex distances on one axis for all segments (segment s starts at the total length
        # of segments < s), so one searchsorted finds pieces for any mix of segments.
        self._seg_base = np.zeros(n_seg + 1)
        np.cumsum(self.length_m, out=self._seg_base[1:])
        self._seg_of_vertex = np.repeat(np.arange(n_seg), counts)
        self._global_cum = self._cum + self._seg_base[self._seg_of_vertex]
        # Heading of each piece (vertex i -> i+1): grid azimuth plus the meridian convergence at
        # the piece middle, so that it is a true azimuth (clockwise from true north).
        d = np.diff(self._xy, axis=0)
        grid_deg = np.degrees(np.arctan2(d[:, 0], d[:, 1])) if len(d) else np.zeros(0)
        mid = 0.5 * (lonlat[1:] + lonlat[:-1]) if len(lonlat) else np.zeros((0, 2))
        conv = self.projection.convergence_deg(mid[:, 0], mid[:, 1]) if len(mid) else mid[:, 0]
        self._piece_heading_deg = np.mod(grid_deg + conv, 360.0)
        self._tree: shapely.STRtree | None = None
        self._lines: np.ndarray | None = None
        self._graph: NodeGraph | None = None
        self._turn_graph: TurnGraph | None = None

    # ------------------------------------------------------------------ lookup
    def __len__(self) -> int:
        return len(self.segments)

    def __repr__(self) -> str:
        return (
            f"RoadNetwork({len(self.segments)} segments, {len(self.node_xy)} nodes, "
            f"{self.length_m.sum() / 1000.0:.1f} km, {self.projection!r})"
        )

    def index_of(self, segment_id: str) -> int:
        """Index of a segment by id; KeyError naming the id when unknown."""
        try:
            return self._index[segment_id]
        except KeyError:
            raise KeyError(f"unknown segment id {segment_id!r}") from None

    def segment(self, segment_id: str) -> Segment:
        """The segment with this id; KeyError naming the id when unknown."""
        return self.segments[self.index_of(segment_id)]

    @property
    def vertex_xy_m(self) -> np.ndarray:
        """(V, 2) all segment vertices in segment order; segment s holds rows
        ``vertex_offset[s]:vertex_offset[s + 1]``."""
        return self._xy

    @property
    def vertex_cum_m(self) -> np.ndarray:
        """(V,) distance of each vertex from its segment's first vertex (`Segment.cum_m`)."""
        return self._cum

    # ------------------------------------------------------------------ geometry
    def _piece(self, seg_index: ArrayLike, distance_m: ArrayLike) -> tuple[np.ndarray, ...]:
        seg = np.asarray(seg_index, dtype=np.int64)
        dist = np.asarray(distance_m, dtype=np.float64)
        seg, dist = np.broadcast_arrays(seg, dist)
        if seg.size and (seg.min() < 0 or seg.max() >= len(self.segments)):
            raise IndexError(f"segment index out of range 0..{len(self.segments) - 1}")
        d = np.clip(dist, 0.0, self.length_m[seg])
        first = self.vertex_offset[seg]
        last_piece = self.vertex_offset[seg + 1] - 2
        i = np.searchsorted(self._global_cum, self._seg_base[seg] + d, side="right") - 1
        i = np.clip(i, first, last_piece)
        return seg, d, i

    def xy_at(self, seg_index: ArrayLike, distance_m: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Points at distances along segment geometry.

        Parameters
        ----------
        seg_index : int or int array
            Segment index (or one per distance).
        distance_m : array_like
            Distance from the segment's first vertex, metres; clipped to [0, length_m].

        Returns
        -------
        x_m, y_m : np.ndarray, float64, broadcast shape of the inputs.
        """
        _, d, i = self._piece(seg_index, distance_m)
        c0 = self._cum[i]
        span = self._cum[i + 1] - c0
        f = np.where(span > 0, (d - c0) / np.where(span > 0, span, 1.0), 0.0)
        p0 = self._xy[i]
        p1 = self._xy[i + 1]
        return p0[..., 0] + f * (p1[..., 0] - p0[..., 0]), p0[..., 1] + f * (
            p1[..., 1] - p0[..., 1]
        )

    def direction_xy_at(
        self, seg_index: ArrayLike, distance_m: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray]:
        """Unit tangent of the geometry in the plane (east, north components), geometry
        direction; at a vertex the tangent of the following piece (see `xy_at` for inputs)."""
        _, _, i = self._piece(seg_index, distance_m)
        d = self._xy[i + 1] - self._xy[i]
        norm = np.hypot(d[..., 0], d[..., 1])
        return d[..., 0] / norm, d[..., 1] / norm

    def lonlat_at(
        self, seg_index: ArrayLike, distance_m: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray]:
        """WGS84 (lon_deg, lat_deg) at distances along segment geometry (see `xy_at`)."""
        x, y = self.xy_at(seg_index, distance_m)
        return self.projection.to_lonlat(x, y)

    def heading_at(self, seg_index: ArrayLike, distance_m: ArrayLike) -> np.ndarray:
        """Heading of the geometry at distances along segments.

        Parameters
        ----------
        seg_index : int or int array
        distance_m : array_like, metres from the first vertex, clipped to [0, length_m].

        Returns
        -------
        np.ndarray : degrees clockwise from true north in [0, 360), in the geometry direction
            (add 180 for travel against it). At a vertex the heading of the following piece.
        """
        _, _, i = self._piece(seg_index, distance_m)
        return self._piece_heading_deg[i]

    @property
    def lines(self) -> np.ndarray:
        """(n_segments,) shapely LineStrings in ``xy_m``, in segment order."""
        if self._lines is None:
            if len(self.segments):
                self._lines = shapely.linestrings(self._xy, indices=self._seg_of_vertex)
            else:
                self._lines = np.empty(0, dtype=object)
        return self._lines

    @property
    def tree(self) -> shapely.STRtree:
        """STRtree of the segment LineStrings in ``xy_m`` (tree index = segment index)."""
        if self._tree is None:
            self._tree = shapely.STRtree(self.lines)
        return self._tree

    @property
    def graph(self) -> NodeGraph:
        """Directed node graph respecting oneway (built on first use)."""
        if self._graph is None:
            self._graph = _build_graph(self)
        return self._graph

    @property
    def turn_graph(self) -> TurnGraph:
        """Directed segment graph with turns, respecting oneway (built on first use)."""
        if self._turn_graph is None:
            self._turn_graph = _build_turn_graph(self)
        return self._turn_graph

    def bbox_lonlat(self) -> tuple[float, float, float, float]:
        """(min_lon, min_lat, max_lon, max_lat) of all segment vertices, degrees."""
        if not self.segments:
            raise RoadsError("the network has no segments")
        lonlat = np.concatenate([s.coords_lonlat for s in self.segments])
        lo = lonlat.min(axis=0)
        hi = lonlat.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    def to_geojson(self) -> dict[str, Any]:
        """FeatureCollection with one LineString per segment.

        Properties: segment_id, road_id, length_m, oneway, name, highway (None when absent).
        """
        features = []
        for seg in self.segments:
            features.append(
                {
                    "type": "Feature",
                    "id": seg.segment_id,
                    "geometry": {"type": "LineString", "coordinates": seg.coords_lonlat.tolist()},
                    "properties": {
                        "segment_id": seg.segment_id,
                        "road_id": seg.road_id,
                        "length_m": seg.length_m,
                        "oneway": seg.oneway,
                        "name": seg.properties.get("name"),
                        "highway": seg.properties.get("highway"),
                    },
                }
            )
        return {"type": "FeatureCollection", "features": features}

    def rows(self) -> list[tuple[str, str, np.ndarray, int, dict[str, Any]]]:
        """(segment_id, road_id, coords_lonlat, oneway, properties) per segment, the input of
        `from_segments`."""
        return [
            (s.segment_id, s.road_id, s.coords_lonlat, s.oneway, s.properties)
            for s in self.segments
        ]

    @classmethod
    def from_segments(
        cls,
        rows: Iterable[tuple[str, str, np.ndarray, int, dict[str, Any]]],
        projection: LocalProjection | None = None,
    ) -> RoadNetwork:
        """Rebuild a network from stored segments without splitting them again.

        Parameters
        ----------
        rows : iterable of (segment_id, road_id, coords_lonlat, oneway, properties)
            coords_lonlat (n, 2) WGS84 degrees, n >= 2. Segments are connected where their end
            points have identical coordinates.
        projection : LocalProjection, optional
            Defaults to the bounding-box centre, as in `build_network`.

        Returns
        -------
        RoadNetwork, equal to the network the rows came from (same node numbering when the
        rows keep their order).
        """
        items = []
        for i, row in enumerate(rows):
            try:
                segment_id, road_id, coords, oneway, props = row
            except (TypeError, ValueError):
                raise RoadsError(
                    f"segment row {i}: expected (segment_id, road_id, coords_lonlat, oneway, "
                    "properties)"
                ) from None
            where = f"segment row {i} (id {segment_id!r})"
            arr = _check_coords(coords, where)
            if oneway not in (-1, 0, 1):
                raise RoadsError(f"{where}: oneway {oneway!r} is not -1, 0 or 1")
            items.append((str(segment_id), str(road_id), arr, int(oneway), dict(props or {})))
        if not items:
            raise RoadsError("no segments to build a network from")
        if projection is None:
            projection = _centre_projection([it[2] for it in items])
        all_coords = np.concatenate([it[2] for it in items])
        x, y = projection.to_xy(all_coords[:, 0], all_coords[:, 1])
        xy_all = np.column_stack([x, y])
        counts = np.array([len(it[2]) for it in items])
        offsets = np.concatenate(([0], np.cumsum(counts)))
        ends = np.empty((2 * len(items), 2))
        ends[0::2] = all_coords[offsets[:-1]]
        ends[1::2] = all_coords[offsets[1:] - 1]
        node_of_end, node_pos = _number_nodes(np.column_stack([np.ones(len(ends)), ends + 0.0]))
        ends_xy = np.empty((2 * len(items), 2))
        ends_xy[0::2] = xy_all[offsets[:-1]]
        ends_xy[1::2] = xy_all[offsets[1:] - 1]
        segments = []
        for k, (segment_id, road_id, coords, oneway, props) in enumerate(items):
            xy = xy_all[offsets[k] : offsets[k + 1]]
            segments.append(
                _make_segment(
                    segment_id,
                    road_id,
                    coords,
                    xy,
                    oneway,
                    int(node_of_end[2 * k]),
                    int(node_of_end[2 * k + 1]),
                    props,
                )
            )
        return cls(segments, projection, ends_xy[node_pos])


def _make_segment(
    segment_id: str,
    road_id: str,
    coords: np.ndarray,
    xy: np.ndarray,
    oneway: int,
    start_node: int,
    end_node: int,
    props: dict[str, Any],
) -> Segment:
    cum = np.zeros(len(xy))
    np.cumsum(np.hypot(*np.diff(xy, axis=0).T), out=cum[1:])
    return Segment(
        segment_id=segment_id,
        road_id=road_id,
        coords_lonlat=_readonly(coords),
        xy_m=_readonly(xy),
        cum_m=_readonly(cum),
        length_m=float(cum[-1]),
        oneway=oneway,
        start_node=start_node,
        end_node=end_node,
        properties=props,
    )


def _check_coords(coords: Any, where: str) -> np.ndarray:
    try:
        arr = np.asarray(coords, dtype=np.float64)
    except (TypeError, ValueError):
        raise RoadsError(f"{where}: coordinates are not numeric") from None
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 2:
        raise RoadsError(f"{where}: coordinates must be (n >= 2, 2) lon, lat; got {arr.shape}")
    if (
        not np.isfinite(arr).all()
        or (np.abs(arr[:, 0]) > 180).any()
        or (np.abs(arr[:, 1]) > 90).any()
    ):
        raise RoadsError(f"{where}: coordinates outside lon [-180, 180], lat [-90, 90]")
    return arr


def _centre_projection(coord_arrays: Sequence[np.ndarray]) -> LocalProjection:
    lo = np.min([c.min(axis=0) for c in coord_arrays], axis=0)
    hi = np.max([c.max(axis=0) for c in coord_arrays], axis=0)
    try:
        return LocalProjection(float(0.5 * (lo[0] + hi[0])), float(0.5 * (lo[1] + hi[1])))
    except GeodesyError as exc:  # e.g. every road at a pole: bad road data, not a bug
        raise RoadsError(f"roads cannot be projected: {exc}") from None


def _number_nodes(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Node number of each key row, numbered by first appearance.

    Returns the node index per row and, per node, the row of its first appearance.
    """
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return rank[inverse], first[order]


def build_network(
    features: Sequence[RoadFeature], projection: LocalProjection | None = None
) -> RoadNetwork:
    """Split roads at intersections into a segment graph.

    Parameters
    ----------
    features : sequence of RoadFeature
        Road ids must be unique. Roads with ``node_ids`` (OSM) connect at shared node ids,
        others at identical coordinates (an OSM road and a GeoJSON road therefore never
        connect).
    projection : LocalProjection, optional
        Defaults to the centre of the roads' bounding box.

    Returns
    -------
    RoadNetwork
        Nodes are numbered in order of first appearance as segment ends (segments in road
        order), so `RoadNetwork.from_segments` on its rows numbers them the same way.

    Raises
    ------
    RoadsError
        No roads, duplicate road ids, or a road with fewer than two distinct points.
    """
    feats = list(features)
    if not feats:
        raise RoadsError("no road features to build a network from")
    coords_list = []
    ids_list: list[tuple[int, ...] | None] = []
    seen: dict[str, int] = {}
    for i, f in enumerate(feats):
        where = f"road {i} (id {f.road_id!r})"
        if f.road_id in seen:
            raise RoadsError(f"{where}: duplicate road id, also road {seen[f.road_id]}")
        seen[f.road_id] = i
        if f.oneway not in (-1, 0, 1):
            raise RoadsError(f"{where}: oneway {f.oneway!r} is not -1, 0 or 1")
        coords = _check_coords(f.coords_lonlat, where)
        if f.node_ids is not None and len(f.node_ids) != len(coords):
            raise RoadsError(f"{where}: {len(f.node_ids)} node ids for {len(coords)} vertices")
        coords, node_ids = clean_coords(coords, f.node_ids)
        if len(coords) < 2:
            raise RoadsError(f"{where}: fewer than 2 distinct points")
        coords_list.append(coords)
        ids_list.append(node_ids)
    if projection is None:
        projection = _centre_projection(coords_list)

    counts = np.array([len(c) for c in coords_list])
    offsets = np.concatenate(([0], np.cumsum(counts)))
    all_coords = np.concatenate(coords_list)
    x, y = projection.to_xy(all_coords[:, 0], all_coords[:, 1])
    xy_all = np.column_stack([x, y])
    # One key row per vertex: (0, node id, 0) for OSM vertices, (1, lon, lat) otherwise;
    # "+ 0.0" turns -0.0 into 0.0 so that the byte-wise unique below sees them as equal.
    keys = np.empty((len(all_coords), 3))
    keys[:, 0] = 1.0
    keys[:, 1:] = all_coords + 0.0
    for k, node_ids in enumerate(ids_list):
        if node_ids is not None:
            sl = slice(offsets[k], offsets[k + 1])
            keys[sl, 0] = 0.0
            keys[sl, 1] = np.asarray(node_ids, dtype=np.float64)
            keys[sl, 2] = 0.0
    _, key_id, key_count = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    key_id = key_id.reshape(-1)
    is_split = key_count[key_id] >= 2
    is_split[offsets[:-1]] = True
    is_split[offsets[1:] - 1] = True

    # (feature index, first vertex, last vertex) in the feature's vertex list
    pieces: list[tuple[int, int, int]] = []
    for k in range(len(feats)):
        local = np.flatnonzero(is_split[offsets[k] : offsets[k + 1]]).tolist()
        pieces.extend((k, first, last) for first, last in itertools.pairwise(local))
    starts = np.array([offsets[k] + a for k, a, _ in pieces], dtype=np.int64)
    stops = np.array([offsets[k] + b for k, _, b in pieces], dtype=np.int64)
    step_m = np.zeros(len(all_coords))
    step_m[1:] = np.hypot(*np.diff(xy_all, axis=0).T)
    cum_all = np.cumsum(step_m)
    keep = (cum_all[stops] - cum_all[starts]) >= MIN_SEGMENT_LENGTH_M
    pieces = [p for p, ok in zip(pieces, keep.tolist(), strict=True) if ok]
    if not pieces:
        raise RoadsError("every road piece is shorter than 1 mm; nothing to build")
    end_vertex = np.column_stack([starts[keep], stops[keep]]).reshape(-1)
    end_keys = key_id[end_vertex]
    node_of_end, node_first = _number_nodes(end_keys[:, None])
    node_xy = xy_all[end_vertex[node_first]]

    segments = []
    for j, (k, a, b) in enumerate(pieces):
        f = feats[k]
        sl = slice(offsets[k] + a, offsets[k] + b + 1)
        segments.append(
            _make_segment(
                f"{f.road_id}:{a}",
                f.road_id,
                all_coords[sl].copy(),
                xy_all[sl].copy(),
                f.oneway,
                int(node_of_end[2 * j]),
                int(node_of_end[2 * j + 1]),
                dict(f.properties),
            )
        )
    return RoadNetwork(segments, projection, node_xy)


def _build_graph(network: RoadNetwork) -> NodeGraph:
    n_nodes = len(network.node_xy)
    s = np.arange(len(network.segments))
    u = network.start_node
    v = network.end_node
    fwd = (network.oneway >= 0) & (u != v)
    bwd = (network.oneway <= 0) & (u != v)
    src = np.concatenate([u[fwd], v[bwd]])
    dst = np.concatenate([v[fwd], u[bwd]])
    seg = np.concatenate([s[fwd], s[bwd]])
    direction = np.concatenate(
        [np.ones(int(fwd.sum()), np.int8), -np.ones(int(bwd.sum()), np.int8)]
    )
    length = network.length_m[seg]
    # Sort by (src, dst, length) and keep the first of each (src, dst): the shortest parallel
    # edge (csr_matrix would otherwise add parallel lengths together).
    order = np.lexsort((length, dst, src))
    src, dst, seg, direction, length = (a[order] for a in (src, dst, seg, direction, length))
    keep = np.ones(src.size, dtype=bool)
    keep[1:] = (src[1:] != src[:-1]) | (dst[1:] != dst[:-1])
    src, dst, seg, direction, length = (a[keep] for a in (src, dst, seg, direction, length))
    indptr = np.searchsorted(src, np.arange(n_nodes + 1))
    matrix = sparse.csr_matrix((length, dst, indptr), shape=(n_nodes, n_nodes))
    return NodeGraph(matrix=matrix, edge_segment=seg, edge_direction=direction)


def _build_turn_graph(network: RoadNetwork) -> TurnGraph:
    n_seg = len(network.segments)
    states = np.arange(2 * n_seg)
    seg = states // 2
    forward = states % 2 == 0
    allowed = np.where(forward, network.oneway[seg] >= 0, network.oneway[seg] <= 0)
    entry = np.where(forward, network.start_node[seg], network.end_node[seg])
    exit_ = np.where(forward, network.end_node[seg], network.start_node[seg])
    degree = np.bincount(
        np.concatenate([network.start_node, network.end_node]), minlength=len(network.node_xy)
    )
    # Join every allowed state a with every allowed state b entering a's exit node.
    b_states = states[allowed]
    b_sorted = b_states[np.argsort(entry[b_states], kind="stable")]
    b_entry = entry[b_sorted]
    a_states = states[allowed]
    lo = np.searchsorted(b_entry, exit_[a_states], side="left")
    hi = np.searchsorted(b_entry, exit_[a_states], side="right")
    count = hi - lo
    src = np.repeat(a_states, count)
    offsets = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
    dst = b_sorted[np.repeat(lo, count) + offsets]
    u_turn = seg[dst] == seg[src]
    keep = (src != dst) & (~u_turn | (degree[exit_[src]] == 1))
    src, dst = src[keep], dst[keep]
    order = np.lexsort((dst, src))
    src, dst = src[order], dst[order]
    indptr = np.searchsorted(src, np.arange(2 * n_seg + 1))
    weights = network.length_m[seg[src]]
    matrix = sparse.csr_matrix((weights, dst, indptr), shape=(2 * n_seg, 2 * n_seg))
    return TurnGraph(matrix=matrix, allowed=allowed)
