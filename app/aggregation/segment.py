"""Sec. 4.3 for one road segment: Agg-Anch, Agg-Anch-Prof, Agg-Prof-Final.

1. Anchor snapshots of all passes (offset-corrected, in the segment's direction) are binned at
   bin_acc = 2 m and aggregated by truth discovery (Agg-Anch, Sec. 4.3.1).
2. Every pass's gyroscope profile is drift-corrected against Agg-Anch (Sec. 4.1.2 with the
   aggregated anchors: denser and more accurate than its own).
3. The corrected profiles are aggregated per bin_corr-gyr = 20 cm bin (Agg-Prof-Final,
   Sec. 4.3.2) and published on `output_step_m`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from app.aggregation.truth_discovery import TruthResult, discover_truth
from app.estimation.grid import profile_points
from app.estimation.params import EstimationParams
from app.estimation.passes import drift_corrected_pass
from app.estimation.products import PassProduct, SegmentEstimate


@dataclass
class SegmentStages:
    """Intermediate results, for the evaluation (Fig. 14, 16, 17)."""

    anchors: TruthResult
    profiles: TruthResult
    claims_anchor: np.ndarray
    claims_profile: np.ndarray
    sources: list[str]


def _place(values: np.ndarray, i0: int, n: int) -> np.ndarray:
    row = np.full(n, np.nan)
    lo = max(i0, 0)
    hi = min(i0 + values.size, n)
    if hi > lo:
        row[lo:hi] = values[lo - i0 : hi - i0]
    return row


def _rows_by_source(rows: list[np.ndarray], keys: list[str]) -> tuple[np.ndarray, list[str]]:
    """Average the rows of passes that belong to one source (one trip driving a road twice)."""
    order: dict[str, list[int]] = {}
    for i, k in enumerate(keys):
        order.setdefault(k, []).append(i)
    out = []
    for idx in order.values():
        if len(idx) == 1:
            out.append(rows[idx[0]])
        else:
            stack = np.vstack([rows[i] for i in idx])
            ok = np.isfinite(stack)
            cnt = ok.sum(axis=0)
            tot = np.where(ok, stack, 0.0).sum(axis=0)
            out.append(np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan))
    return (np.vstack(out) if out else np.zeros((0, rows[0].size if rows else 0))), list(order)


def aggregate_segment(
    segment_id: str,
    length_m: float,
    passes: Sequence[PassProduct],
    offsets_deg: Mapping[str, float] | None = None,
    params: EstimationParams | None = None,
) -> SegmentEstimate | None:
    """Aggregate the passes of one segment into its grade profile (see the module doc).

    Parameters
    ----------
    offsets_deg : per-trip offsets overriding each pass's own `offset_deg`; None uses the
        passes' own.
    Returns None when no pass carries anything usable.
    """
    out = aggregate_segment_with_stages(segment_id, length_m, passes, offsets_deg, params)
    return None if out is None else out[0]


def aggregate_segment_with_stages(
    segment_id: str,
    length_m: float,
    passes: Sequence[PassProduct],
    offsets_deg: Mapping[str, float] | None = None,
    params: EstimationParams | None = None,
) -> tuple[SegmentEstimate, SegmentStages] | None:
    """`aggregate_segment` with its intermediate stages (Agg-Anch, the claims, the sources)."""
    params = params or EstimationParams()
    ag = params.aggregation
    passes = [p for p in passes if p.segment_id == segment_id]
    if not passes:
        return None
    a_step = passes[0].anchor_step_m
    p_step = passes[0].profile_step_m
    m = int(np.ceil(length_m / a_step))
    n = int(np.ceil(length_m / p_step))
    keys = [p.trip_id for p in passes]

    def off(p: PassProduct) -> float:
        # offsets are in the trip's own pitch (its direction of travel); the pass's grades are
        # in the segment's geometry direction, where a pitch offset changes sign with direction
        o = (
            offsets_deg[p.trip_id]
            if offsets_deg is not None and p.trip_id in offsets_deg
            else p.offset_deg
        )
        return float(p.direction) * float(o)

    # 1. Agg-Anch
    a_rows = [_place(p.anchor_deg.astype(float) - off(p), p.anchor_i0, m) for p in passes]
    claims_a, src = _rows_by_source(a_rows, keys)
    anch = discover_truth(
        claims_a, ag.method, ag.spread_floor_deg, ag.min_sources_for_weights, ag.max_iterations
    )
    agg_anchor = anch.truth
    # 2. Agg-Anch-Prof: each pass against the aggregated anchors
    # (Eq. 7's drift, linear in the pass's moving time between its knots: `drift.pass_clock`)
    p_rows = []
    for p in passes:
        j0, mm = p.anchor_i0, p.anchor_deg.size
        # the aggregated anchors over the pass's extent
        lo, hi = max(j0, 0), min(j0 + mm, m)
        fine = p.gyro_deg.astype(float)
        corr = drift_corrected_pass(
            fine,
            p.profile_i0,
            p_step,
            p.moving_time_s,
            p.direction,
            agg_anchor[lo:hi],
            lo,
            a_step,
            length_m,
            params,
        )
        if corr is None:
            corr = np.full(fine.size, np.nan)
        p_rows.append(_place(corr, p.profile_i0, n))
    claims_p, _ = _rows_by_source(p_rows, keys)
    prof = discover_truth(
        claims_p, ag.method, ag.spread_floor_deg, ag.min_sources_for_weights, ag.max_iterations
    )
    # 3. publish: the contract's profile holds the grade AT distances i * step_m
    out_step = ag.output_step_m
    grade = profile_points(prof.truth, p_step, out_step, length_m)
    spread = profile_points(prof.spread, p_step, out_step, length_m)
    idx = np.clip(
        np.rint(np.arange(grade.size) * out_step / p_step).astype(np.int64), 0, max(n - 1, 0)
    )
    n_obs = prof.n_obs[idx].astype(np.int32) if n else np.zeros(grade.size, np.int32)
    devices = {p.source_id.split("|", 1)[0] for p in passes}
    weights = {sid: float(w) for sid, w in zip(src, prof.weights, strict=True)}
    est = SegmentEstimate(
        segment_id=segment_id,
        length_m=float(length_m),
        step_m=out_step,
        grade_deg=grade,
        spread_deg=spread,
        n_obs=n_obs,
        anchors_deg=agg_anchor,
        n_trips=len({p.trip_id for p in passes}),
        n_sources=len({p.source_id for p in passes}),
        n_devices=len(devices),
        method=prof.method,
        source_weights=weights,
    )
    return est, SegmentStages(anch, prof, claims_a, claims_p, src)
