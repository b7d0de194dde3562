"""Per-segment orchestration of the core's cross-trip aggregation (CRH, Sec. 4.3).

A segment's estimate is a pure function of its stored passes (and the trips' offsets), so a
recompute is idempotent: two overlapping jobs or two beat instances cannot double count. Each
segment is aggregated in its own transaction under a per-segment lock, and skipped without any
write when the digest of its inputs has not changed since the stored estimate.
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import timedelta
from typing import Literal

from app.processing.context import ProcessingContext
from app.processing.jobs import (
    AGGREGATE_CHUNK,
    AGGREGATE_DIRTY_CHUNK,
    AGGREGATE_SEGMENTS,
    Sender,
    send_quietly,
)
from app.store import Database, JobStatus, utcnow
from app.store import features as store_features
from app.store import jobs as store_jobs
from app.store import segments as store_segments
from app.store.models import AggregationJobRow
from app.version import ALGORITHM_VERSION

log = logging.getLogger(__name__)

SegmentOutcome = Literal["updated", "unchanged", "empty", "locked", "missing"]


@dataclass
class AggregationStats:
    done: int = 0
    updated: int = 0
    unchanged: int = 0
    empty: int = 0
    locked: int = 0
    missing: int = 0

    def add(self, outcome: SegmentOutcome) -> None:
        self.done += 1
        setattr(self, outcome, getattr(self, outcome) + 1)


def _digest(ctx: ProcessingContext, inp: store_segments.AggregationInput) -> str:
    h = hashlib.sha256()
    h.update(f"{ALGORITHM_VERSION}|{ctx.config.params_fingerprint}".encode())
    for pass_id in inp.pass_ids:
        h.update(f"|{pass_id}".encode())
    # Pass rows are rewritten (new ids) whenever a trip is reprocessed; the offsets are stored
    # with the passes, but a trip-level offset change is folded in too.
    for offset in inp.pass_offsets_deg:
        h.update(f"|{offset:.9g}".encode())
    for trip_id in sorted(inp.offsets_deg):
        h.update(f"|{trip_id}={inp.offsets_deg[trip_id]:.9g}".encode())
    return h.hexdigest()


def aggregate_one(ctx: ProcessingContext, segment_id: str) -> SegmentOutcome:
    """Re-aggregate one segment (CRH over its passes) and store the estimate.

    Few statements per segment, each reading only what is used: the segment's columns with
    its lock taken (one statement), the stored estimate's digest with its features', the
    passes' ids and offsets (skipped when there is no estimate to compare with), their arrays
    when the digest changed, then the estimate and its features written from the values in
    hand (no re-read), and the dirty flag cleared unless it already was.
    """
    from app.aggregation.segment import aggregate_segment

    with ctx.db.unit_of_work() as session:
        target = store_segments.lock_for_aggregation(session, segment_id)
        if isinstance(target, str):
            return target  # "missing", or "locked": another worker is aggregating it now
        stored = store_segments.estimate_state(session, segment_id)
        # without a stored estimate there is no digest to compare: read the arrays at once
        inp = store_segments.aggregation_input(
            session, segment_id, ALGORITHM_VERSION, with_arrays=stored is None
        )
        digest = _digest(ctx, inp)
        if stored is not None and stored.input_digest == digest:
            if not stored.features_fresh:
                # the published feature is rebuilt with the estimate; one missing (a database
                # migrated while this ran) is rebuilt here
                store_features.refresh(session, [segment_id])
            store_segments.settle(session, target)
            return "unchanged"
        estimate = None
        if inp.pass_ids:
            if not inp.passes:
                inp = store_segments.aggregation_input(session, segment_id, ALGORITHM_VERSION)
            # offsets_deg=None: each pass carries its own Sec. 4.2 offset (per pass for the
            # paper's method, the trip's for the DEM method).
            result = aggregate_segment(segment_id, target.length_m, inp.passes, None, ctx.params)
            assert not isinstance(result, tuple)
            estimate = result
        if estimate is None:
            if stored is not None:
                store_segments.delete_estimate(session, segment_id)
            store_segments.settle(session, target)
            return "empty"
        store_segments.write_estimate(
            session,
            target,
            estimate,
            stored=stored,
            n_devices=len(inp.devices),
            version=ALGORITHM_VERSION,
            digest=digest,
            now=utcnow(),
        )
        store_segments.settle(session, target)
        return "updated"


def aggregate_segments(
    ctx: ProcessingContext,
    segment_ids: Sequence[str],
    *,
    on_progress: Callable[[AggregationStats], None] | None = None,
    progress_every_s: float = 2.0,
) -> AggregationStats:
    stats = AggregationStats()
    last = time.monotonic()
    for segment_id in segment_ids:
        stats.add(aggregate_one(ctx, segment_id))
        if on_progress is not None and time.monotonic() - last >= progress_every_s:
            on_progress(stats)
            last = time.monotonic()
    return stats


def aggregate_dirty(ctx: ProcessingContext, *, batch: int = 500) -> AggregationStats:
    """Aggregate every segment marked dirty (the periodic job); each at most once per call."""
    stats = AggregationStats()
    seen: set[str] = set()
    while True:
        with ctx.db.unit_of_work(write=False) as session:
            ids = [
                i
                for i in store_segments.dirty_ids(session, limit=batch + len(seen))
                if i not in seen
            ]
        if not ids:
            break
        for segment_id in ids[:batch]:
            seen.add(segment_id)
            stats.add(aggregate_one(ctx, segment_id))
    if stats.done:
        log.info("aggregated dirty segments: %s", stats)
    return stats


JobOutcome = Literal["succeeded", "failed", "missing", "busy", "running"]
ChunkOutcome = Literal["succeeded", "failed", "done"]


class UnknownSegmentsError(ValueError):
    """An aggregation was asked for segments that do not exist."""

    def __init__(self, unknown: Sequence[str]) -> None:
        self.unknown = list(unknown)
        super().__init__(f"{len(unknown)} unknown segment ids, e.g. {', '.join(unknown[:5])}")


def request_job(
    db: Database, queue: Sender, segment_ids: Sequence[str] | None
) -> AggregationJobRow:
    """An operator's aggregation of all segments (None) or some: the job already queued or
    running for the same segments, or a new one, sent to the workers after its commit."""
    ids = None if segment_ids is None else sorted(set(segment_ids))
    with db.unit_of_work() as session:
        if ids is None:
            n = store_segments.count(session)
        else:
            unknown = sorted(set(ids) - set(store_segments.existing_ids(session, ids)))
            if unknown:
                raise UnknownSegmentsError(unknown)
            n = len(ids)
        key = store_jobs.scope_key(ids)
        # one request at a time per scope: two identical requests make one job
        store_jobs.lock_scope(session, key)
        job = store_jobs.find_active(session, key)
        created = job is None
        if job is None:
            job = store_jobs.create(session, ids, n, utcnow())
    if created:
        send_quietly(queue, AGGREGATE_SEGMENTS, job_id=job.job_id)
    return job


def _chunks(segment_ids: Sequence[str], size: int) -> list[list[str]]:
    return [list(segment_ids[i : i + size]) for i in range(0, len(segment_ids), size)]


def _plan(ctx: ProcessingContext, job_id: str, chunk_segments: int) -> list[int] | JobOutcome:
    """Start the job (queued, or running with an expired lease) and split it into chunks of
    `chunk_segments` segments, unless an earlier run split it already: the indices of its
    chunks still to do, or why it cannot run."""
    now = utcnow()
    with ctx.db.unit_of_work() as session:
        job = store_jobs.get(session, job_id)
        if job is None:
            return "missing"
        if not store_jobs.start(session, job_id, now, now + timedelta(seconds=ctx.config.lease_s)):
            return "busy"  # running elsewhere, or already finished
        if not store_jobs.has_chunks(session, job_id):
            if job.segment_ids is None:
                segment_ids = store_segments.all_ids(session)
            else:
                segment_ids = store_segments.existing_ids(session, job.segment_ids)
            store_jobs.add_chunks(session, job_id, _chunks(segment_ids, chunk_segments), now)
        return store_jobs.open_chunks(session, job_id)


def _finish_if_complete(ctx: ProcessingContext, job_id: str) -> bool:
    """Succeed the job when none of its chunks is left (whoever sees that first; finishing
    twice writes the same)."""
    with ctx.db.unit_of_work() as session:
        n_open, n_done, n_updated = store_jobs.chunk_totals(session, job_id)
        if n_open:
            return False
        t = utcnow()
        store_jobs.progress(session, job_id, n_done, n_updated, t, t)
        store_jobs.finish(session, job_id, JobStatus.SUCCEEDED, t)
    log.info("aggregation job %s succeeded: %d segments, %d updated", job_id, n_done, n_updated)
    return True


def run_chunk(ctx: ProcessingContext, job_id: str, chunk_index: int) -> ChunkOutcome:
    """Aggregate one chunk of a running job, add its counts to the job's progress, and finish
    the job if it was the last chunk."""
    with ctx.db.unit_of_work(write=False) as session:
        job = store_jobs.get(session, job_id)
        running = job is not None and job.status == JobStatus.RUNNING
        segment_ids = store_jobs.chunk_segments(session, job_id, chunk_index) if running else None
    if segment_ids is None:
        return "done"  # done by an earlier delivery, or its job is finished or gone
    try:
        stats = aggregate_segments(ctx, segment_ids)
    except Exception as exc:
        log.exception("aggregation job %s failed in chunk %d", job_id, chunk_index)
        with ctx.db.unit_of_work() as session:
            store_jobs.finish(
                session, job_id, JobStatus.FAILED, utcnow(), error=f"{type(exc).__name__}"
            )
        return "failed"
    with ctx.db.unit_of_work() as session:
        t = utcnow()
        store_jobs.finish_chunk(session, job_id, chunk_index, stats.done, stats.updated, t)
    with ctx.db.unit_of_work() as session:
        # progress and a renewed lease, from the chunks committed so far
        _, n_done, n_updated = store_jobs.chunk_totals(session, job_id)
        t = utcnow()
        lease = t + timedelta(seconds=ctx.config.lease_s)
        store_jobs.progress(session, job_id, n_done, n_updated, t, lease)
    _finish_if_complete(ctx, job_id)
    return "succeeded"


def fan_out_job(ctx: ProcessingContext, queue: Sender, job_id: str) -> JobOutcome:
    """An operator's aggregation job, split into chunk tasks sent to the workers (the job
    table's handler): the Celery workers, or the in-process worker's threads, take them in
    parallel, and the last chunk to finish succeeds the job. Sent again (the sweeper, for a
    job whose lease expired), it sends the chunks not done yet."""
    plan = _plan(ctx, job_id, ctx.config.chunk_segments)
    if isinstance(plan, str):
        return plan
    for chunk_index in plan:
        send_quietly(queue, AGGREGATE_CHUNK, job_id=job_id, chunk_index=chunk_index)
    return "running" if plan or not _finish_if_complete(ctx, job_id) else "succeeded"


def run_job(
    ctx: ProcessingContext, job_id: str, *, chunk_segments: int | None = None
) -> JobOutcome:
    """An operator's aggregation job run whole in this thread, chunk after chunk: the same
    chunks, counts and estimates as `fan_out_job` gives with any number of workers."""
    size = ctx.config.chunk_segments if chunk_segments is None else chunk_segments
    plan = _plan(ctx, job_id, size)
    if isinstance(plan, str):
        return plan
    for chunk_index in plan:
        if run_chunk(ctx, job_id, chunk_index) == "failed":
            return "failed"
    _finish_if_complete(ctx, job_id)
    return "succeeded"


def fan_out_dirty(ctx: ProcessingContext, queue: Sender) -> int:
    """The periodic aggregation of dirty segments, split into chunk tasks (no job row: the
    dirty flags are the state, and a chunk lost with its message leaves its segments dirty
    for the next period). Returns the number of chunks sent."""
    with ctx.db.unit_of_work(write=False) as session:
        dirty = store_segments.dirty_ids(session)
    chunks = _chunks(dirty, ctx.config.chunk_segments)
    for segment_ids in chunks:
        send_quietly(queue, AGGREGATE_DIRTY_CHUNK, segment_ids=segment_ids)
    return len(chunks)


def aggregate_listed(ctx: ProcessingContext, segment_ids: list[str]) -> AggregationStats:
    """One chunk of the dirty segments (`fan_out_dirty`)."""
    return aggregate_segments(ctx, segment_ids)
