"""Property tests: the estimate does not depend on how the phone is mounted, and reversing
the direction of travel flips the sign of the travel-direction grade."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from synthetic import straight_path, synthetic_doc

from app.estimation.pipeline import estimate_trip
from app.trips import parse_trip

_BASE = {}


def _base():
    if not _BASE:
        path = straight_path(2.5, length_m=1200.0, stops_m=(450.0, 800.0))
        doc, truth = synthetic_doc(path, mount=Rotation.identity(), seed=11)
        _BASE["doc"], _BASE["truth"] = doc, truth
        _BASE["ref"] = estimate_trip(parse_trip(doc))
    return _BASE


def _rotated(doc: dict, rot: Rotation) -> dict:
    """The same drive recorded by a phone turned by `rot` inside its holder."""
    out = {**doc, "streams": dict(doc["streams"])}
    m = rot.as_matrix().T  # phone-axis values transform with the inverse rotation
    for name in ("accelerometer", "gyroscope"):
        s = doc["streams"][name]
        v = np.column_stack([s["x"], s["y"], s["z"]]) @ m.T
        out["streams"][name] = {"t": s["t"], "x": v[:, 0], "y": v[:, 1], "z": v[:, 2]}
    return out


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1)
)
def test_profile_does_not_depend_on_mount_orientation(q: list[float]) -> None:
    base = _base()
    rot = Rotation.from_quat(np.asarray(q) / np.linalg.norm(q))
    res = estimate_trip(parse_trip(_rotated(base["doc"], rot)))
    ref = base["ref"]
    assert res.status == "processed"
    a, b = ref.track.grade_deg, res.track.grade_deg
    ok = np.isfinite(a) & np.isfinite(b)
    assert ok.mean() > 0.9
    assert np.percentile(np.abs(a[ok] - b[ok]), 95) < 0.05


def test_reversing_the_direction_flips_the_sign() -> None:
    fwd_doc, _ = synthetic_doc(straight_path(3.0, length_m=1200.0, stops_m=(450.0, 800.0)), seed=5)
    rev_doc, _ = synthetic_doc(
        straight_path(3.0, length_m=1200.0, stops_m=(450.0, 800.0), reverse=True), seed=5
    )
    f = estimate_trip(parse_trip(fwd_doc)).track
    r = estimate_trip(parse_trip(rev_doc)).track
    # the same road: forward distance x is reverse distance L - x
    length = 1200.0
    x = np.arange(150.0, 1050.0, 1.0)
    gf = np.interp(x, f.distance_m, f.grade_deg)
    gr = np.interp(length - x, r.distance_m, r.grade_deg)
    ok = np.isfinite(gf) & np.isfinite(gr)
    assert np.median(gf[ok]) > 2.5
    assert np.median(np.abs(gf[ok] + gr[ok])) < 0.2
