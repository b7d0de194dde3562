"""Putting every stream on one clock: epoch seconds from nanoseconds, local times and uptimes.

The contract wants float UNIX-epoch seconds shared by all streams. Loggers give integer epoch
nanoseconds (Sensor Logger), seconds since the phone booted (SensorLog's motion stamps), local
wall-clock text with or without a UTC offset (SensorLog, Torque, CAN loggers) or seconds since an
experiment started (phyphox). The helpers here convert each of those.
"""

from __future__ import annotations

import calendar
import re
from datetime import datetime

import numpy as np

from app.importers.result import LoggerFormatError

NS_PER_S = 1_000_000_000
# Time-zone offsets are whole quarter hours (UTC+05:45 Nepal is the finest in use).
_TZ_STEP_S = 900.0


def epoch_s_from_ns(t_ns: np.ndarray) -> np.ndarray:
    """Integer epoch nanoseconds -> float64 epoch seconds.

    The whole seconds are split off in integer arithmetic first, so the only rounding is the
    final float64 (about 0.2 us at today's epoch), not the 256 ns steps of a float detour.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    whole = t_ns // NS_PER_S
    frac = (t_ns - whole * NS_PER_S).astype(np.float64) * 1e-9
    return whole.astype(np.float64) + frac


def round_utc_offset_s(offset_s: float) -> float:
    """Round a measured local-minus-UTC difference to the nearest quarter hour."""
    return float(np.round(offset_s / _TZ_STEP_S) * _TZ_STEP_S)


def infer_utc_offset_s(naive_as_utc_s: np.ndarray, epoch_s: np.ndarray, what: str) -> float:
    """The local clock's offset from UTC, from rows that carry both a naive and an epoch time.

    An epoch stamp (a GPS fix, say) is never later than the row that logs it, so the smallest
    difference is the offset plus the freshest fix's age; rounding to a quarter hour removes the
    age as long as some fix is younger than 7.5 minutes.
    """
    ok = np.isfinite(naive_as_utc_s) & np.isfinite(epoch_s) & (epoch_s > 0)
    if not ok.any():
        raise LoggerFormatError(
            f"{what}: local times without a UTC offset and no epoch time stamp to infer it from; "
            "pass utc_offset_s"
        )
    diff = naive_as_utc_s[ok] - epoch_s[ok]
    return round_utc_offset_s(float(np.min(diff)))


_ISO_TAIL = re.compile(r"\s([+-]\d{2}):?(\d{2})$")


def parse_local_times(cells: list[str], what: str) -> tuple[np.ndarray, np.ndarray]:
    """Parse wall-clock time stamps.

    Returns
    -------
    seconds : (n,) the time read as if it were UTC (NaN where a cell is empty or unparsable).
    offset_s : (n,) the UTC offset the cell states, NaN where it states none.

    Accepts ISO 8601 with ``T`` or a blank, fractional seconds, and an optional offset
    (``-04:00``, ``-0400``, `` -0500``, ``Z``).
    """
    n = len(cells)
    seconds = np.full(n, np.nan)
    offsets = np.full(n, np.nan)
    n_bad = 0
    for i, cell in enumerate(cells):
        s = cell.strip()
        if not s:
            continue
        m = _ISO_TAIL.search(s)
        if m:  # " -0500" style suffix that fromisoformat does not take
            s = f"{s[: m.start()]}{m.group(1)}:{m.group(2)}"
        try:
            d = datetime.fromisoformat(s.replace("Z", "+00:00"))
        except ValueError:
            n_bad += 1
            continue
        naive = d.replace(tzinfo=None)
        seconds[i] = calendar.timegm(naive.timetuple()) + naive.microsecond * 1e-6
        off = d.utcoffset()
        if off is not None:
            offsets[i] = off.total_seconds()
    if n_bad > max(5, 0.01 * n):
        raise LoggerFormatError(f"{what}: {n_bad} of {n} time stamps are not dates")
    return seconds, offsets


def sort_unique(
    t_s: np.ndarray, cols: list[np.ndarray], label: str, notes: list[str]
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Drop samples without a time, sort by time and keep the first of repeated time stamps.

    Counts of what was dropped or reordered go to `notes` under `label`.
    """
    ok = np.isfinite(t_s)
    if not ok.all():
        notes.append(f"{label}: dropped {int((~ok).sum())} samples without a time stamp")
        t_s = t_s[ok]
        cols = [c[ok] for c in cols]
    if t_s.size > 1 and (np.diff(t_s) < 0).any():
        order = np.argsort(t_s, kind="stable")
        notes.append(f"{label}: sorted {int((np.diff(t_s) < 0).sum())} out-of-order samples")
        t_s = t_s[order]
        cols = [c[order] for c in cols]
    if t_s.size > 1:
        dup = np.concatenate(([False], np.diff(t_s) == 0))
        if dup.any():
            notes.append(f"{label}: dropped {int(dup.sum())} samples repeating a time stamp")
            keep = ~dup
            t_s = t_s[keep]
            cols = [c[keep] for c in cols]
    return t_s, cols


def note_gaps(t_s: np.ndarray, label: str, notes: list[str], min_gap_s: float = 2.0) -> None:
    """Tell the user about stretches without samples (a sensor that paused mid-recording)."""
    if t_s.size < 2:
        return
    dt = np.diff(t_s)
    big = np.flatnonzero(dt > min_gap_s)
    if big.size:
        worst = int(big[np.argmax(dt[big])])
        notes.append(
            f"{label}: {big.size} gap{'s' if big.size > 1 else ''} longer than {min_gap_s:.0f} s "
            f"without samples, the longest {dt[worst]:.1f} s from {t_s[worst] - t_s[0]:.1f} s "
            "into the stream"
        )
