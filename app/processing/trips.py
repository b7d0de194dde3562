"""The per-trip job: load a stored trip, run the core's per-trip stage on it, save the verdict.

The trip's lease, attempts and states are the trip manager's (app.processing.trip_manager);
this module is the work done under the lease, with no transaction open while the core computes:
decode the stored body, the plausibility checks and the replay check (before the core: a copy
of a trip already counted is rejected without running it), then the core
(`app.estimation.pipeline.estimate_trip`).
"""

from __future__ import annotations

from app.processing import plausibility
from app.processing.context import ProcessingContext
from app.processing.decode import (
    MalformedBodyError,
    UnsupportedBodyError,
    decode_trip,
    gunzip_capped,
)
from app.processing.trip_manager import Lease, TripManager, TripOutcome, TripVerdict
from app.store import TripStatus
from app.store import trips as store_trips
from app.trips import Trip, TripError

__all__ = ["TripOutcome", "process_stored_trip"]


def process_stored_trip(
    ctx: ProcessingContext, trip_id: str, *, force: bool = False
) -> TripOutcome:
    """Process one stored trip (the job ``roadgrade.process_trip``): load, core, save.

    Returns what happened; never raises for bad trip data (a database error is raised after
    the lease was handed back, for the caller to retry).
    """
    manager = TripManager(ctx)
    lease = manager.claim(trip_id, force=force)
    if not isinstance(lease, Lease):
        return lease
    try:
        verdict = _judge(ctx, manager, lease)
    except Exception:
        return manager.fail(lease)
    return manager.finish(lease, verdict)


def _decode(ctx: ProcessingContext, lease: Lease) -> tuple[Trip | None, str | None]:
    limits = ctx.config.trip_limits
    try:
        body = gunzip_capped(lease.raw_gzip, limits.max_decompressed_bytes)
        return decode_trip(body, lease.media_type, limits), None
    except TripError as exc:
        return None, f"{exc.field}: {exc.message}"
    except (MalformedBodyError, UnsupportedBodyError) as exc:
        return None, str(exc)


def _judge(ctx: ProcessingContext, manager: TripManager, lease: Lease) -> TripVerdict:
    from app.estimation.pipeline import estimate_trip

    trip, reason = _decode(ctx, lease)
    if trip is None:
        return TripVerdict.rejected(reason)
    checks = ctx.config.plausibility
    reason = plausibility.implausible_reason(trip, checks)
    if reason is not None:
        return TripVerdict.rejected(reason)
    network = ctx.network()
    near = plausibility.segments_near_track(network, trip, ctx.params.matching.search_radius_m)
    reason, replay = manager.check_replay(lease, plausibility.fingerprint_trip(trip, checks), near)
    if reason is not None:
        return TripVerdict.rejected(reason)
    result = estimate_trip(trip, network, ctx.dem(), ctx.params)
    fields = store_trips.ResultFields(
        status=result.status,
        reason=result.reason,
        source_id=result.source_id,
        offset_deg=float(result.offset_deg),
        offset_method=result.offset_method,
        summary=result.summary(),
    )
    passes = list(result.passes) if result.status == TripStatus.PROCESSED else []
    return TripVerdict(fields, passes, replay)
