"""Trip parsing and validation: every malformed input gets a clear, named error or a
reported, unambiguous fix; never a traceback."""

from __future__ import annotations

import copy
import gzip

import numpy as np
import orjson
import pytest

from app.trips import TripError, parse_trip, parse_trip_bytes, trip_to_bytes
from app.trips.model import GRAVITY_MPS2


def make_doc(n: int = 4000, rate: float = 100.0, gps_n: int = 40) -> dict:
    """A minimal valid trip: a phone lying flat in a car driving a 40 m radius circle."""
    t = 1_700_000_000.0 + np.arange(n) / rate
    w = 0.2
    acc = np.column_stack([np.zeros(n), np.full(n, 0.8), np.full(n, GRAVITY_MPS2)])
    gyro = np.column_stack([np.zeros(n), np.zeros(n), np.full(n, w)])
    tg = 1_700_000_000.0 + np.arange(gps_n) * (n / rate / gps_n)
    ang = w * (tg - tg[0])
    lat = 43.0 + 40.0 * np.sin(ang) / 111_320.0
    lon = 7.0 + 40.0 * (1 - np.cos(ang)) / (111_320.0 * np.cos(np.radians(43.0)))
    return {
        "schema": "roadgrade.trip/v1",
        "trip_id": "t-1",
        "device_id": "d-1",
        "streams": {
            "accelerometer": {
                "t": t.tolist(),
                "x": acc[:, 0].tolist(),
                "y": acc[:, 1].tolist(),
                "z": acc[:, 2].tolist(),
            },
            "gyroscope": {
                "t": t.tolist(),
                "x": gyro[:, 0].tolist(),
                "y": gyro[:, 1].tolist(),
                "z": gyro[:, 2].tolist(),
            },
            "gps": {
                "t": tg.tolist(),
                "lat": lat.tolist(),
                "lon": lon.tolist(),
                "speed": [8.0] * gps_n,
            },
        },
    }


def test_valid_trip_parses_without_notes() -> None:
    trip = parse_trip(make_doc())
    assert trip.trip_id == "t-1"
    assert trip.notes == ()
    assert trip.accelerometer.xyz.shape == (4000, 3)
    assert abs(trip.accelerometer.rate_hz - 100.0) < 1e-3


def test_round_trip_bytes_and_gzip() -> None:
    doc = make_doc()
    for compress in (False, True):
        trip = parse_trip_bytes(trip_to_bytes(doc, compress=compress))
        assert len(trip.gyroscope) == 4000


@pytest.mark.parametrize(
    ("mutate", "field", "words"),
    [
        (lambda d: d.pop("schema"), "schema", "roadgrade.trip/v1"),
        (lambda d: d.update(schema="other/v2"), "schema", "roadgrade.trip/v1"),
        (lambda d: d.pop("trip_id"), "trip_id", "missing"),
        (lambda d: d.update(trip_id=""), "trip_id", "empty"),
        (lambda d: d.update(trip_id="x" * 500), "trip_id", "longer"),
        (lambda d: d.update(device_id=12.5), "device_id", "string"),
        (lambda d: d.pop("streams"), "streams", "missing"),
        (lambda d: d["streams"].pop("gyroscope"), "streams.gyroscope", "missing"),
        (lambda d: d["streams"].pop("gps"), "streams.gps", "missing"),
        (lambda d: d["streams"]["accelerometer"].pop("z"), "streams.accelerometer.z", "missing"),
        (lambda d: d["streams"]["gyroscope"]["x"].pop(), "streams.gyroscope.x", "values"),
        (lambda d: d["streams"]["gps"].update(lat="north"), "streams.gps.lat", "array"),
        (
            lambda d: d["streams"]["gps"]["lat"].__setitem__(3, [1, 2]),
            "streams.gps.lat",
            "flat array",
        ),
        (
            lambda d: d["streams"]["gps"]["lat"].__setitem__(3, 123.0),
            "streams.gps.lat",
            "out of range",
        ),
        (
            lambda d: d["streams"]["accelerometer"].update(
                t=d["streams"]["accelerometer"]["t"][:100],
                x=d["streams"]["accelerometer"]["x"][:100],
                y=d["streams"]["accelerometer"]["y"][:100],
                z=d["streams"]["accelerometer"]["z"][:100],
            ),
            "streams.accelerometer",
            "samples",
        ),
        (
            lambda d: d["streams"]["gps"].update(
                t=d["streams"]["gps"]["t"][:5],
                lat=d["streams"]["gps"]["lat"][:5],
                lon=d["streams"]["gps"]["lon"][:5],
                speed=d["streams"]["gps"]["speed"][:5],
            ),
            "streams.gps",
            "fixes",
        ),
        (
            lambda d: d["streams"]["gps"].update(t=[x + 1e6 for x in d["streams"]["gps"]["t"]]),
            "streams.gps.t",
            "one clock",
        ),
        (
            lambda d: d["streams"].update(streams=None) or d.update(streams=[1, 2]),
            "streams",
            "object",
        ),
    ],
)
def test_malformed_trip_names_the_field(mutate, field: str, words: str) -> None:
    doc = make_doc()
    mutate(doc)
    with pytest.raises(TripError) as exc:
        parse_trip(doc)
    assert exc.value.field == field, str(exc.value)
    assert words in str(exc.value)


def test_time_going_backwards_everywhere_is_rejected() -> None:
    doc = make_doc()
    doc["streams"]["gyroscope"]["t"] = doc["streams"]["gyroscope"]["t"][::-1]
    with pytest.raises(TripError, match="backwards"):
        parse_trip(doc)


def test_few_out_of_order_and_duplicate_samples_are_fixed_and_reported() -> None:
    doc = make_doc()
    acc = doc["streams"]["accelerometer"]
    acc["t"][10], acc["t"][11] = acc["t"][11], acc["t"][10]
    for k in "txyz":
        acc[k].insert(20, acc[k][20])
    trip = parse_trip(doc)
    assert np.all(np.diff(trip.accelerometer.t_s) > 0)
    assert any("sorted" in n for n in trip.notes)
    assert any("duplicated" in n for n in trip.notes)


def test_non_finite_values_dropped_when_few_rejected_when_many() -> None:
    doc = make_doc()
    doc["streams"]["gyroscope"]["x"][5] = None
    trip = parse_trip(doc)
    assert len(trip.gyroscope) == 3999 and any("NaN" in n for n in trip.notes)
    doc = make_doc()
    doc["streams"]["gyroscope"]["x"] = [None] * 4000
    with pytest.raises(TripError, match="NaN"):
        parse_trip(doc)


def test_nan_and_infinity_in_json_text_are_rejected_as_bad_json() -> None:
    raw = trip_to_bytes(make_doc()).replace(b"9.80665", b"NaN", 1)
    with pytest.raises(TripError) as exc:
        parse_trip_bytes(raw)
    assert exc.value.field == "body"


def test_accelerometer_in_g_is_converted() -> None:
    doc = make_doc()
    for k in "xyz":
        doc["streams"]["accelerometer"][k] = [
            v / GRAVITY_MPS2 for v in doc["streams"]["accelerometer"][k]
        ]
    trip = parse_trip(doc)
    assert abs(np.median(np.linalg.norm(trip.accelerometer.xyz, axis=1)) - 9.84) < 0.05
    assert any("g" in n and "m/s^2" in n for n in trip.notes)


def test_accelerometer_without_gravity_is_rejected() -> None:
    doc = make_doc()
    rng = np.random.default_rng(1)
    for k in "xyz":
        doc["streams"]["accelerometer"][k] = rng.normal(0.0, 0.05, 4000).tolist()
    doc["streams"]["accelerometer"]["y"][2000:2400] = (1.0 + rng.normal(0, 0.05, 400)).tolist()
    with pytest.raises(TripError, match="gravity"):
        parse_trip(doc)


def test_gyroscope_in_deg_per_s_is_detected_from_the_gnss_course() -> None:
    doc = make_doc()
    doc["streams"]["gyroscope"]["z"] = [np.degrees(v) for v in doc["streams"]["gyroscope"]["z"]]
    trip = parse_trip(doc)
    assert abs(np.median(trip.gyroscope.xyz[:, 2]) - 0.2) < 1e-6
    assert any("deg/s" in n for n in trip.notes)


def test_rad_per_s_gyroscope_is_left_alone() -> None:
    trip = parse_trip(make_doc())
    assert abs(np.median(trip.gyroscope.xyz[:, 2]) - 0.2) < 1e-9


@pytest.mark.parametrize(("factor", "unit"), [(1e3, "milli"), (1e9, "nano")])
def test_timestamps_in_ms_or_ns_are_converted(factor: float, unit: str) -> None:
    doc = make_doc()
    for s in doc["streams"].values():
        s["t"] = [v * factor for v in s["t"]]
    trip = parse_trip(doc)
    assert 1.6e9 < trip.accelerometer.t_s[0] < 1.8e9
    assert any(unit in n for n in trip.notes)


def test_bytes_errors_corrupt_truncated_gzip_and_json() -> None:
    raw = trip_to_bytes(make_doc())
    gz = gzip.compress(raw)
    with pytest.raises(TripError, match="truncated"):
        parse_trip_bytes(gz[: len(gz) // 2])
    with pytest.raises(TripError, match="gzip"):
        parse_trip_bytes(b"\x1f\x8b" + b"\x00" * 50)
    with pytest.raises(TripError, match="JSON"):
        parse_trip_bytes(raw[:-10])
    with pytest.raises(TripError, match="object"):
        parse_trip_bytes(b"[1, 2, 3]")


def test_gzip_bomb_stops_at_the_cap() -> None:
    from app.trips.parse import TripLimits

    bomb = gzip.compress(b"[" + b" " * 50_000_000 + b"]")
    with pytest.raises(TripError, match="exceeds"):
        parse_trip_bytes(bomb, TripLimits(max_decompressed_bytes=1_000_000))


def test_deeply_nested_json_is_a_clear_error() -> None:
    raw = b"[" * 100_000 + b"]" * 100_000
    with pytest.raises(TripError) as exc:
        parse_trip_bytes(raw)
    assert exc.value.field == "body"


def test_huge_stream_over_the_sample_limit() -> None:
    from app.trips.parse import TripLimits

    doc = make_doc()
    with pytest.raises(TripError, match="exceed"):
        parse_trip(copy.deepcopy(doc), TripLimits(max_samples_per_stream=1000))


def test_json_export_of_numpy_arrays_parses_the_same() -> None:
    doc = make_doc()
    raw = orjson.dumps(doc)
    a = parse_trip_bytes(raw)
    b = parse_trip(doc)
    assert np.array_equal(a.gyroscope.xyz, b.gyroscope.xyz)
