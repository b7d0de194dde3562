"""Shortest routes on the turn graph between the directed segments that candidates touch.

Only the candidates' directed segments are Dijkstra sources, each searched once per batch with
a distance limit (the longest route any of its transitions could still use), so the cost scales
with the trip, not with the network.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from scipy.sparse.csgraph import dijkstra

from app.roads.network import TurnGraph

# Sources per Dijkstra call: bounds the (sources, nodes) result matrix on big networks.
_CHUNK = 128


def _by_limit_chunks(
    src: np.ndarray, limit: np.ndarray
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, float]]:
    """Unique sources, each with the largest limit asked of it, in chunks of similar limit."""
    uniq, inverse = np.unique(src, return_inverse=True)
    need = np.zeros(uniq.size)
    np.maximum.at(need, inverse, limit)
    order = np.argsort(need, kind="stable")
    for lo in range(0, uniq.size, _CHUNK):
        chunk = order[lo : lo + _CHUNK]
        yield uniq, inverse, chunk, float(need[chunk].max())


def route_distances(
    graph: TurnGraph, src: np.ndarray, dst: np.ndarray, limit_m: np.ndarray
) -> np.ndarray:
    """Turn-graph distance for each (src, dst) pair of directed-segment states.

    Parameters
    ----------
    graph : TurnGraph
    src, dst : (P,) int, state ids.
    limit_m : (P,) float, distances beyond this may be reported as inf.

    Returns
    -------
    (P,) float64, metres: the length of ``src``'s segment plus every segment driven in between
    (0 where src == dst); inf where there is no route within the limit.
    """
    out = np.full(src.size, np.inf)
    if src.size == 0:
        return out
    for uniq, inverse, chunk, limit in _by_limit_chunks(src, limit_m):
        dist = dijkstra(graph.matrix, directed=True, indices=uniq[chunk], limit=limit)
        row_of = np.full(uniq.size, -1)
        row_of[chunk] = np.arange(chunk.size)
        rows = row_of[inverse]
        sel = np.flatnonzero(rows >= 0)
        out[sel] = dist[rows[sel], dst[sel]]
    return out


def route_paths(
    graph: TurnGraph, src: np.ndarray, dst: np.ndarray, limit_m: np.ndarray
) -> list[list[tuple[int, int]]]:
    """Segments driven between src and dst on the shortest turn-graph route of each pair.

    Parameters
    ----------
    graph : TurnGraph
    src, dst : (P,) int, state ids (src != dst).
    limit_m : (P,) float, at least the turn-graph distance.

    Returns
    -------
    list of P lists of (segment index, direction) strictly between src and dst, in driving
    order.

    Raises
    ------
    ValueError
        When a pair has no route within its limit (the caller asked for a route it had not
        found with `route_distances`).
    """
    paths: list[list[tuple[int, int]]] = [[] for _ in range(src.size)]
    todo = np.flatnonzero(src != dst)
    if todo.size == 0:
        return paths
    for uniq, inverse, chunk, limit in _by_limit_chunks(src[todo], limit_m[todo]):
        _, pred = dijkstra(
            graph.matrix,
            directed=True,
            indices=uniq[chunk],
            limit=limit,
            return_predecessors=True,
        )
        row_of = np.full(uniq.size, -1)
        row_of[chunk] = np.arange(chunk.size)
        for p in np.flatnonzero(row_of[inverse] >= 0):
            k = int(todo[p])
            row = pred[row_of[inverse[p]]]
            node = int(dst[k])
            nodes = [node]
            while node != int(src[k]):
                node = int(row[node])
                if node < 0:
                    raise ValueError(f"no route from node {src[k]} to node {dst[k]}")
                nodes.append(node)
            between = np.asarray(nodes[-2:0:-1], dtype=np.int64)
            segs, dirs = TurnGraph.segment_direction(between)
            paths[k] = list(zip(segs.tolist(), dirs.tolist(), strict=True))
    return paths
