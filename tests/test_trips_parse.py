"""Trip parsing and validation: every malformed input gets a clear, named error or a
reported, unambiguous fix; never a traceback."""

from __future__ import annotations

import copy
import gzip

import numpy as np
import orjson
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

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


# ------------------------------------------------------------------ the optional barometer

BARO_DROPPED = "the optional barometer stream is dropped"


def moving_doc(seconds: float = 160.0) -> dict:
    """`make_doc` long enough for the barometer's stuck-sensor test (8 m/s on the circle)."""
    return make_doc(n=int(seconds * 100), gps_n=int(seconds))


def pressure_series(
    doc: dict, rate_hz: float = 5.0, seed: int = 0
) -> tuple[list[float], list[float]]:
    """Barometer samples over the IMU's span: 1000 hPa, a slow climb (-0.12 hPa/min, ~1 m/min)
    and 0.01 hPa of noise, as a phone barometer reads in a car."""
    acc_t = doc["streams"]["accelerometer"]["t"]
    t = np.arange(acc_t[0], acc_t[-1], 1.0 / rate_hz)
    noise = np.random.default_rng(seed).normal(0.0, 0.01, t.size)
    p = 1000.0 - 0.002 * (t - t[0]) + noise
    return t.tolist(), p.tolist()


def with_barometer(doc: dict, t: list, p: list) -> dict:
    doc["streams"]["barometer"] = {"t": t, "pressure": p}
    return doc


def baro_notes(trip) -> list[str]:
    return [n for n in trip.notes if n.startswith("streams.barometer")]


def test_clean_barometer_is_kept_as_sent_without_notes() -> None:
    doc = moving_doc()
    t, p = pressure_series(doc)
    trip = parse_trip(with_barometer(doc, t, p))
    assert trip.barometer is not None and trip.notes == ()
    np.testing.assert_array_equal(trip.barometer.t_s, t)
    np.testing.assert_array_equal(trip.barometer.pressure_hpa, p)
    assert trip.barometer.rate_hz == pytest.approx(5.0)
    assert parse_trip(moving_doc()).barometer is None  # absent: None, and no note


@pytest.mark.parametrize(("factor", "unit"), [(100.0, "Pa"), (0.1, "kPa")])
def test_barometer_in_pa_or_kpa_is_converted_to_hpa(factor: float, unit: str) -> None:
    doc = moving_doc()
    t, p = pressure_series(doc)
    trip = parse_trip(with_barometer(doc, t, [v * factor for v in p]))
    assert trip.barometer is not None
    np.testing.assert_allclose(trip.barometer.pressure_hpa, p, rtol=1e-12)
    (note,) = baro_notes(trip)
    assert note.startswith("streams.barometer.pressure: median ")
    assert note.endswith(f"looks like {unit}; converted to hPa")


def dropped(doc: dict) -> str:
    """The one barometer note of a trip whose barometer was dropped (the trip is kept)."""
    trip = parse_trip(doc)
    assert trip.barometer is None
    assert len(trip.accelerometer) > 0 and len(trip.gps) > 0
    (note,) = baro_notes(trip)
    assert note.endswith(BARO_DROPPED + " (the trip is used without it)"), note
    return note


def test_all_zero_barometer_is_dropped() -> None:
    doc = moving_doc()
    t, p = pressure_series(doc)
    note = dropped(with_barometer(doc, t, [0.0] * len(p)))
    assert note.startswith(f"streams.barometer.pressure: {len(p)} of {len(p)} values are 0")


def test_barometer_in_no_pressure_unit_is_dropped() -> None:
    doc = moving_doc()
    t, p = pressure_series(doc)
    note = dropped(with_barometer(doc, t, [v * 1e-3 for v in p]))  # bar: ambiguous, not guessed
    assert note.startswith("streams.barometer.pressure: median 0.9998")
    assert "is no air pressure in hPa (300-1100), kPa or Pa" in note


def test_dead_barometer_constant_while_the_car_moves_is_dropped() -> None:
    doc = moving_doc()
    t, p = pressure_series(doc)
    note = dropped(with_barometer(doc, t, [1013.25] * len(p)))
    assert note.startswith("streams.barometer.pressure: stuck at 1013.25 hPa for 160 s")
    assert "while the vehicle moved 1.3 km: the sensor stopped measuring" in note


def test_barometer_frozen_for_a_minute_loses_that_minute_only() -> None:
    doc = moving_doc()
    t, p = pressure_series(doc)
    frozen = [i for i, ti in enumerate(t) if 40.0 <= ti - t[0] <= 110.0]
    for i in frozen:
        p[i] = p[frozen[0]]
    trip = parse_trip(with_barometer(doc, t, p))
    assert trip.barometer is not None
    assert len(trip.barometer) == len(t) - len(frozen)
    assert not ((trip.barometer.t_s > t[frozen[0]]) & (trip.barometer.t_s < t[frozen[-1]])).any()
    (note,) = baro_notes(trip)
    assert note.startswith(f"streams.barometer.pressure: dropped {len(frozen)} samples, stuck at")
    assert "hPa for 70 s while the vehicle moved 0.6 km" in note


def test_constant_barometer_in_a_parked_car_is_kept() -> None:
    """A coarse sensor reads one value for minutes when nothing moves: not a dead sensor."""
    doc = moving_doc()
    gps = doc["streams"]["gps"]
    gps["lat"] = [gps["lat"][0]] * len(gps["t"])
    gps["lon"] = [gps["lon"][0]] * len(gps["t"])
    gps["speed"] = [0.0] * len(gps["t"])
    t, p = pressure_series(doc)
    trip = parse_trip(with_barometer(doc, t, [1013.2] * len(p)))
    assert trip.barometer is not None and baro_notes(trip) == []


def test_isolated_spikes_are_dropped_and_reported() -> None:
    doc = moving_doc()
    t, p = pressure_series(doc)
    spikes = {100: 1004.0, 101: 1003.5, 400: 990.0, 650: 1000.8}
    for i, v in spikes.items():
        p[i] = v
    trip = parse_trip(with_barometer(doc, t, p))
    assert trip.barometer is not None
    assert len(trip.barometer) == len(t) - len(spikes)
    assert not np.isin(trip.barometer.t_s, [t[i] for i in spikes]).any()
    (note,) = baro_notes(trip)
    assert note == (
        "streams.barometer.pressure: dropped 4 samples more than 0.50 hPa off the running "
        "median of 9 (spikes)"
    )


def test_a_climb_and_a_pressure_step_are_not_spikes() -> None:
    """A steep climb (0.3 hPa/s) and a window opened (a 1.5 hPa step) are real pressure."""
    doc = moving_doc()
    t, p = pressure_series(doc)
    tt = np.array(t) - t[0]
    p = (np.array(p) - 0.3 * np.clip(tt - 20.0, 0.0, 30.0) + 1.5 * (tt > 100.0)).tolist()
    trip = parse_trip(with_barometer(doc, t, p))
    assert trip.barometer is not None and len(trip.barometer) == len(t)
    assert baro_notes(trip) == []


def test_noise_is_no_isolated_spikes_and_drops_the_stream() -> None:
    doc = moving_doc()
    t, p = pressure_series(doc)
    rng = np.random.default_rng(5)
    hit = rng.random(len(p)) < 0.2
    p = [v + (rng.choice([-3.0, 3.0]) if h else 0.0) for v, h in zip(p, hit, strict=True)]
    note = dropped(with_barometer(doc, t, p))
    # nearly every hit is a spike (where hits crowd a window, its median moves with them)
    n_spikes = int(note.split(": ")[1].split(" of ")[0])
    assert 0.9 * hit.sum() <= n_spikes <= hit.sum()
    assert f"of {len(p)} samples more than 0.50 hPa off the running median" in note
    assert "(spikes): too many to repair" in note


def test_out_of_range_samples_are_dropped_when_few_and_the_stream_when_many() -> None:
    doc = moving_doc()
    t, p = pressure_series(doc)
    p[10], p[20], p[30] = 0.0, 2000.0, -5.0
    trip = parse_trip(with_barometer(doc, t, p))
    assert trip.barometer is not None and len(trip.barometer) == len(t) - 3
    assert baro_notes(trip) == [
        "streams.barometer.pressure: dropped 3 samples outside 300-1100 hPa"
    ]
    doc = moving_doc()
    t, p = pressure_series(doc)
    p[: len(p) // 4] = [5000.0] * (len(p) // 4)
    note = dropped(with_barometer(doc, t, p))
    assert note.startswith(f"streams.barometer.pressure: {len(p) // 4} of {len(p)} samples outside")
    assert "too many to repair" in note


def test_non_finite_barometer_samples_dropped_when_few_stream_when_many() -> None:
    doc = moving_doc()
    t, p = pressure_series(doc)
    p[5], t[9] = None, None
    trip = parse_trip(with_barometer(doc, t, p))
    assert trip.barometer is not None and len(trip.barometer) == len(t) - 2
    assert baro_notes(trip) == ["streams.barometer: dropped 2 samples with NaN or infinite values"]
    doc = moving_doc()
    t, p = pressure_series(doc)
    p[::3] = [float("nan")] * len(p[::3])
    note = dropped(with_barometer(doc, t, p))
    assert note.startswith(f"streams.barometer: {len(p[::3])} of {len(p)} samples hold NaN")


def test_barometer_time_out_of_order_or_repeated_repaired_when_few_dropped_when_many() -> None:
    doc = moving_doc()
    t, p = pressure_series(doc)
    t[10], t[11] = t[11], t[10]
    p[10], p[11] = p[11], p[10]
    t.insert(50, t[50])
    p.insert(50, p[50])
    trip = parse_trip(with_barometer(doc, t, p))
    assert trip.barometer is not None and (np.diff(trip.barometer.t_s) > 0).all()
    assert baro_notes(trip) == [
        "streams.barometer.t: sorted 1 out-of-order samples",
        "streams.barometer.t: dropped 1 samples with duplicated time stamps",
    ]
    doc = moving_doc()
    t, p = pressure_series(doc)
    note = dropped(with_barometer(doc, t[::-1], p))
    assert note.startswith("streams.barometer.t: time goes backwards at")
    doc = moving_doc()
    t, p = pressure_series(doc)
    note = dropped(
        with_barometer(doc, [v for v in t for _ in (0, 1)], [v for v in p for _ in (0, 1)])
    )
    assert note.startswith(f"streams.barometer.t: {len(t)} duplicated time stamps")


@pytest.mark.parametrize(
    ("barometer", "start"),
    [
        ("high", "streams.barometer: must be an object with t and pressure arrays, got str"),
        ([1000.0, 1001.0], "streams.barometer: must be an object with t and pressure arrays"),
        (7, "streams.barometer: must be an object with t and pressure arrays, got int"),
        ({"t": [1.0, 2.0]}, "streams.barometer.pressure: required array is missing"),
        ({"pressure": [1000.0]}, "streams.barometer.t: required array is missing"),
        ({"t": [1.0], "pressure": "1000"}, "streams.barometer.pressure: must be an array"),
        ({"t": [1.0], "pressure": {"a": 1}}, "streams.barometer.pressure: must be an array"),
        ({"t": [1.0], "pressure": [[1000.0]]}, "streams.barometer.pressure: must be a flat"),
        ({"t": [1.0], "pressure": ["x"]}, "streams.barometer.pressure: must be a flat"),
        ({"t": [1.0], "pressure": [10**400]}, "streams.barometer.pressure: must be a flat"),
        ({"t": [], "pressure": []}, "streams.barometer.t: stream is empty"),
    ],
)
def test_barometer_of_the_wrong_json_shape_is_dropped(barometer: object, start: str) -> None:
    doc = moving_doc(60.0)
    doc["streams"]["barometer"] = barometer
    assert dropped(doc).startswith(start)


def test_barometer_arrays_of_different_lengths_are_dropped() -> None:
    doc = moving_doc()
    t, p = pressure_series(doc)
    note = dropped(with_barometer(doc, t, p[:-1]))
    assert note.startswith(
        f"streams.barometer.pressure: has {len(p) - 1} values but streams.barometer.t has {len(t)}"
    )


def test_too_short_a_barometer_is_dropped() -> None:
    doc = moving_doc()
    t, p = pressure_series(doc, rate_hz=1.0)
    note = dropped(with_barometer(doc, t[:5], p[:5]))
    assert note.startswith("streams.barometer: only 5 samples; at least 10 are needed")
    doc = moving_doc()
    t, p = pressure_series(doc, rate_hz=10.0)
    note = dropped(with_barometer(doc, t[:50], p[:50]))
    assert note.startswith("streams.barometer: covers 4.9 s; at least 30 s are needed")


def test_barometer_on_another_clock_is_dropped() -> None:
    doc = moving_doc()
    t, p = pressure_series(doc)
    note = dropped(with_barometer(doc, [v + 3600.0 for v in t], p))
    assert note.startswith("streams.barometer.t: spans ")
    assert "all streams must share one clock" in note


def test_barometer_times_in_milliseconds_are_converted() -> None:
    doc = moving_doc()
    t, p = pressure_series(doc)
    trip = parse_trip(with_barometer(doc, [v * 1000.0 for v in t], p))
    assert trip.barometer is not None
    np.testing.assert_allclose(trip.barometer.t_s, t)
    assert baro_notes(trip) == ["streams.barometer.t: converted from milliseconds to seconds"]


def test_a_bad_barometer_does_not_hide_the_trips_own_problems() -> None:
    doc = moving_doc(60.0)
    doc["streams"]["barometer"] = "garbage"
    doc["streams"].pop("gyroscope")
    with pytest.raises(TripError) as exc:
        parse_trip(doc)
    assert exc.value.field == "streams.gyroscope"


def test_unknown_streams_are_ignored() -> None:
    doc = moving_doc(60.0)
    doc["streams"]["thermometer"] = {"t": [1, 2], "celsius": "warm"}
    doc["streams"]["Barometer"] = 12  # names are case-sensitive: an unknown stream
    trip = parse_trip(doc)
    assert trip.notes == () and trip.barometer is None


_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=9), inner),
    max_leaves=20,
)


def _garbage_numbers(n: int):
    """Lists of length around n of numbers and other JSON values, some plausible."""
    number = st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.floats(990.0, 1010.0),
        st.floats(99_000.0, 101_000.0),
        st.sampled_from([0.0, 1013.25, -1.0, 1e308]),
        st.integers(-(10**20), 10**20),
    )
    return st.lists(st.one_of(number, number, number, _json), min_size=0, max_size=n)


_BASE_DOC = moving_doc(60.0)
_BASE_TRIP = parse_trip(_BASE_DOC)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.one_of(
        _json,
        st.fixed_dictionaries({"t": _json, "pressure": _json}),
        st.fixed_dictionaries({"t": _garbage_numbers(80), "pressure": _garbage_numbers(80)}),
        # plausible times on the trip's clock (in s, ms or ns), values from anywhere
        st.tuples(
            st.lists(st.floats(-5.0, 70.0), min_size=0, max_size=80),
            st.sampled_from([1.0, 1e3, 1e9]),
            _garbage_numbers(80),
        ).map(
            lambda x: {
                "t": [(1_700_000_000.0 + v) * x[1] for v in x[0]],
                "pressure": x[2][: len(x[0])],
            }
        ),
    )
)
def test_garbage_in_the_barometer_never_fails_the_trip(barometer: object) -> None:
    doc = {**_BASE_DOC, "streams": {**_BASE_DOC["streams"], "barometer": barometer}}
    trip = parse_trip(doc)
    np.testing.assert_array_equal(trip.accelerometer.xyz, _BASE_TRIP.accelerometer.xyz)
    assert len(trip.gps) == len(_BASE_TRIP.gps)
    if trip.barometer is None:
        assert barometer is None or len(baro_notes(trip)) == 1
    else:
        b = trip.barometer
        assert (np.diff(b.t_s) > 0).all() and len(b) >= 10
        assert ((b.pressure_hpa >= 300.0) & (b.pressure_hpa <= 1100.0)).all()


# ------------------------------------------------------------- GNSS vertical accuracy


def test_gps_vertical_accuracy_is_read_and_invalid_values_become_nan() -> None:
    doc = make_doc()
    n = len(doc["streams"]["gps"]["t"])
    vacc = [3.0 + 0.1 * i for i in range(n)]
    vacc[2], vacc[3], vacc[4] = -1.0, 0.0, None  # iOS invalid, Android "none", missing
    doc["streams"]["gps"]["vertical_accuracy"] = vacc
    trip = parse_trip(doc)
    got = trip.gps.vertical_accuracy_m
    assert np.isnan(got[2:5]).all()
    np.testing.assert_allclose(
        np.delete(got, [2, 3, 4]), np.delete(np.array(vacc, float), [2, 3, 4])
    )
    assert trip.notes == ()
    assert np.isnan(parse_trip(make_doc()).gps.vertical_accuracy_m).all()  # absent


def test_unreadable_gps_vertical_accuracy_is_ignored_with_a_note() -> None:
    for bad, words in (([1.0, 2.0], "has 2 values but streams.gps.t has 40"), ("3 m", "array")):
        doc = make_doc()
        doc["streams"]["gps"]["vertical_accuracy"] = bad
        trip = parse_trip(doc)
        assert np.isnan(trip.gps.vertical_accuracy_m).all()
        (note,) = trip.notes
        assert note.startswith("streams.gps.vertical_accuracy: ") and words in note
        assert note.endswith("; ignored (optional)")


def test_gps_series_built_without_vertical_accuracy_has_nan() -> None:
    from app.trips.model import GpsSeries

    t = np.arange(3.0)
    gps = GpsSeries(t, t, t, t, t, t, t)
    assert gps.vertical_accuracy_m.shape == (3,) and np.isnan(gps.vertical_accuracy_m).all()
    with pytest.raises(ValueError, match="one value per fix"):
        GpsSeries(t, t, t, t, t, t, t, np.ones(2))


# ------------------------------------------------------------------------ the writer


def test_writer_round_trips_barometer_and_vertical_accuracy() -> None:
    doc = moving_doc()
    t, p = pressure_series(doc)
    with_barometer(doc, t, p)
    n = len(doc["streams"]["gps"]["t"])
    doc["streams"]["gps"]["vertical_accuracy"] = [4.0] * (n - 1) + [None]
    doc["streams"]["gps"]["altitude"] = [100.0] * n
    trip = parse_trip(doc)
    for compress in (False, True):
        again = parse_trip_bytes(trip_to_bytes(trip, compress=compress))
        assert again.barometer is not None and trip.barometer is not None
        np.testing.assert_array_equal(again.barometer.t_s, trip.barometer.t_s)
        np.testing.assert_array_equal(again.barometer.pressure_hpa, trip.barometer.pressure_hpa)
        np.testing.assert_array_equal(again.gps.vertical_accuracy_m, trip.gps.vertical_accuracy_m)
        assert np.isnan(again.gps.vertical_accuracy_m[-1]) and again.notes == ()
    written = orjson.loads(trip_to_bytes(parse_trip(moving_doc())))
    assert "barometer" not in written["streams"]
    assert "vertical_accuracy" not in written["streams"]["gps"]


def test_the_median_test_of_the_time_unit_and_the_row_norms_are_numpys() -> None:
    from app.trips.parse import _median_exceeds, _norm_rows

    rng = np.random.default_rng(0)
    for n in range(1, 30):
        for _ in range(100):
            x = rng.choice([1.0, 5.0, 10.0, 20.0], n)  # ties at the middle
            for threshold in (0.5, 5.0, 7.5, 10.0, 15.0, 25.0):
                assert _median_exceeds(x, threshold) == (np.median(x) > threshold)
    assert not _median_exceeds(np.zeros(0), 1.0)
    xyz = rng.standard_normal((10_000, 3)) * 10
    np.testing.assert_array_equal(_norm_rows(xyz), np.linalg.norm(xyz, axis=1))
