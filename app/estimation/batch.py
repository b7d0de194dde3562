"""The offline batch run behind `roadgrade estimate`: the same two stages as the service."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from app.aggregation.segment import aggregate_segment
from app.estimation.params import EstimationParams
from app.estimation.passes import DemSegmentCache
from app.estimation.pipeline import estimate_trip
from app.estimation.preprocess import Timeline
from app.estimation.products import PassProduct, SegmentEstimate, TripResult
from app.trips import Trip, TripError, parse_trip_bytes
from app.trips.prefetch import TripPrefetch

if TYPE_CHECKING:
    from app.elevation import Dem
    from app.roads import RoadNetwork


@dataclass
class BatchResult:
    trips: list[TripResult] = field(default_factory=list)
    estimates: dict[str, SegmentEstimate] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)  # file -> reason (unreadable/invalid)


def run_batch(
    trip_paths: Sequence[str | Path],
    network: RoadNetwork | None,
    dem: Dem | None,
    params: EstimationParams,
    on_trip: Callable[[str, TripResult | None, str | None], None] | None = None,
    prefetch: TripPrefetch | None = None,
) -> BatchResult:
    """Process every trip file, then aggregate every segment that got passes.

    The files are read ahead in a thread (`TripPrefetch`): pass one started earlier (over the
    same `trip_paths`) to overlap the first file's reading with the caller's own work. A
    reader process may send each trip's timeline along with it, as ``(PreprocessParams,
    Timeline)`` (`build_timeline`'s inputs and product, app.entry): used where its
    parameters are `params.preprocess`, else computed here.
    """
    out = BatchResult()
    cache = DemSegmentCache.for_params(dem, params) if dem is not None else None
    with prefetch or TripPrefetch(trip_paths) as files:
        for name, data in files:
            try:
                if isinstance(data, TripError):
                    raise data
                trip = data if isinstance(data, Trip) else parse_trip_bytes(data)
            except TripError as exc:
                out.failed[name] = str(exc)
                if on_trip:
                    on_trip(name, None, str(exc))
                continue
            del data  # the document's bytes, before the estimation's arrays
            timeline = _given_timeline(files.take_prepared(), params)
            res = estimate_trip(trip, network, dem, params, dem_cache=cache, timeline=timeline)
            out.trips.append(res)
            if on_trip:
                on_trip(name, res, res.reason)
    if network is not None:
        by_seg: dict[str, list[PassProduct]] = {}
        for r in out.trips:
            for p in r.passes:
                by_seg.setdefault(p.segment_id, []).append(p)
        for sid, passes in sorted(by_seg.items()):
            seg = network.segment(sid)
            est = aggregate_segment(sid, seg.length_m, passes, params=params)
            if est is not None and est.coverage > 0:
                out.estimates[sid] = est
    return out


def _given_timeline(prepared: object, params: EstimationParams) -> Timeline | None:
    if (
        isinstance(prepared, tuple)
        and len(prepared) == 2
        and prepared[0] == params.preprocess
        and isinstance(prepared[1], Timeline)
    ):
        return prepared[1]
    return None
