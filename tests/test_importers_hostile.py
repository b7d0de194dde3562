"""Importers on synthetic and hostile inputs: unsafe archives, broken files, edge cases.

These need no real data: recordings are generated here with known content (a phone lying
flat in a car driving north at 10 m/s), so every converted value has a known answer.
"""

from __future__ import annotations

import io
import math
import struct
import zipfile
from datetime import UTC, datetime
from decimal import Decimal
from typing import Any

import numpy as np
import orjson
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.importers import (
    ArchiveLimits,
    LoggerFormatError,
    assemble_sensorlogger_push,
    detect_format,
    import_can_speed_csv,
    import_file,
    import_phyphox,
    import_sensorlog,
    import_sensorlogger,
    merge_obd_speed,
    obd_speed_from_torque,
)
from app.importers.archive import safe_member_name
from app.importers.tables import to_int64
from app.importers.timebase import epoch_s_from_ns, sort_unique
from app.trips import parse_trip, trip_to_bytes
from app.trips.model import GRAVITY_MPS2, Trip

T0_NS = 1_752_154_081_451_419_100  # 2025-07-10, a nanosecond stamp beyond 2**53
LAT0, LON0 = 48.137, 11.575


def validated(doc: dict[str, Any]) -> Trip:
    return parse_trip(orjson.loads(trip_to_bytes(doc)))


RELATIVE_ALTITUDE_ONLY = (
    "Barometer: relativeAltitude without pressure; no barometer stream (a pressure is not made "
    "up from a height change)"
)


def without_barometer(result: Any, note: str) -> Trip:
    """An import that went on without its barometer, saying `note`; its trip, validated."""
    assert "barometer" not in result.trip["streams"]
    assert note in result.notes, result.notes
    trip = validated(result.trip)
    assert trip.barometer is None
    return trip


# ------------------------------------------------------------- a synthetic Sensor Logger


def motion_csv(
    values: tuple[float, float, float], *, seconds: float = 60.0, rate_hz: float = 50.0
) -> str:
    """A Sensor Logger motion file, columns in its order: time,seconds_elapsed,z,y,x."""
    x, y, z = values
    n = int(seconds * rate_hz)
    step = int(1e9 / rate_hz)
    rows = ["time,seconds_elapsed,z,y,x"]
    rows += [f"{T0_NS + i * step},{i / rate_hz:.6f},{z},{y},{x}" for i in range(n)]
    return "\n".join(rows) + "\n"


def location_csv(*, seconds: int = 60, speed_mps: float = 10.0) -> str:
    """1 Hz fixes driving due north (Android 1.28 column order)."""
    rows = [
        "time,seconds_elapsed,bearingAccuracy,speedAccuracy,verticalAccuracy,"
        "horizontalAccuracy,speed,bearing,altitude,longitude,latitude"
    ]
    for i in range(seconds):
        lat = LAT0 + i * speed_mps / 111_195.0
        rows.append(f"{T0_NS + i * 10**9},{i}.0,5,0.5,2,3.5,{speed_mps},0.5,520,{LON0},{lat:.8f}")
    return "\n".join(rows) + "\n"


METADATA_ANDROID = (
    "version,device name,recording epoch time,recording time,recording timezone,platform,"
    "appVersion,device id,sensors,sampleRateMs\n"
    "3,Pixel 8,1752154081451,2025-07-10_13-28-01,Europe/Berlin,android,1.28.1,dev-123,"
    "Accelerometer|Gyroscope|Location,20|20|0\n"
)


def android_files() -> dict[str, str]:
    return {
        "Metadata.csv": METADATA_ANDROID,
        "TotalAcceleration.csv": motion_csv((0.0, 0.0, GRAVITY_MPS2)),
        "Gyroscope.csv": motion_csv((0.0, 0.0, 0.01)),
        "Location.csv": location_csv(),
    }


def make_zip(members: dict[str, str | bytes], *, compression: int = zipfile.ZIP_DEFLATED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression) as zf:
        for name, content in members.items():
            zf.writestr(zipfile.ZipInfo(name), content, compress_type=compression)
    return buf.getvalue()


def test_synthetic_android_recording_converts_exactly() -> None:
    result = import_sensorlogger(make_zip({f"rec/{k}": v for k, v in android_files().items()}))
    trip = validated(result.trip)
    np.testing.assert_allclose(trip.accelerometer.xyz.mean(axis=0), [0, 0, GRAVITY_MPS2])
    assert trip.accelerometer.t_s[0] == pytest.approx(1752154081.4514191, abs=1e-6)
    assert np.diff(trip.accelerometer.t_s) == pytest.approx(0.02, abs=1e-6)
    np.testing.assert_allclose(trip.gps.speed_mps, 10.0)
    assert result.trip["device_id"] == "dev-123"
    assert result.trip["phone_model"] == "Pixel 8"


# --------------------------------------------------------------- Sensor Logger barometer


def barometer_csv(
    *, seconds: float = 60.0, rate_hz: float = 5.0, relative: bool = True, scale: float = 1.0
) -> str:
    """Barometer.csv in Sensor Logger's column order (relativeAltitude: iOS), ``time`` in ns;
    pressure from 1000 hPa falling 0.01 hPa/s (a climb of ~0.1 m/s), times `scale`."""
    step = int(1e9 / rate_hz)
    rows = [
        "time,seconds_elapsed,relativeAltitude,pressure"
        if relative
        else "time,seconds_elapsed,pressure"
    ]
    for i in range(int(seconds * rate_hz)):
        p = scale * (1000.0 - 0.01 * i / rate_hz)
        alt = f"{0.1 * i / rate_hz:.4f}," if relative else ""
        rows.append(f"{T0_NS + i * step},{i / rate_hz:.6f},{alt}{p:.5f}")
    return "\n".join(rows) + "\n"


@pytest.mark.parametrize("relative", [True, False])
def test_sensorlogger_barometer_csv_becomes_the_barometer_stream(relative: bool) -> None:
    files = {**android_files(), "Barometer.csv": barometer_csv(relative=relative)}
    result = import_sensorlogger(make_zip(files))
    trip = validated(result.trip)
    assert trip.barometer is not None and len(trip.barometer) == 300
    assert trip.barometer.t_s[0] == pytest.approx(T0_NS / 1e9, abs=1e-6)
    np.testing.assert_allclose(np.diff(trip.barometer.t_s), 0.2, atol=1e-6)
    np.testing.assert_allclose(trip.barometer.pressure_hpa[[0, -1]], [1000.0, 1000.0 - 0.01 * 59.8])
    # Android 1.28 Location's verticalAccuracy (2 m in the synthetic file)
    np.testing.assert_array_equal(trip.gps.vertical_accuracy_m, 2.0)
    assert trip.notes == ()


def test_sensorlogger_barometer_in_pa_is_converted_by_the_validator() -> None:
    files = {**android_files(), "Barometer.csv": barometer_csv(scale=100.0)}  # 1000 hPa in Pa
    trip = validated(import_sensorlogger(make_zip(files)).trip)
    assert trip.barometer is not None and trip.barometer.pressure_hpa[0] == pytest.approx(1000.0)
    assert trip.notes == (
        "streams.barometer.pressure: median 99970.1 looks like Pa; converted to hPa",
    )


def broken_barometer(kind: str) -> str | bytes:
    good = barometer_csv()
    lines = good.splitlines()
    if kind == "text in pressure":
        lines[7] = lines[7].rsplit(",", 1)[0] + ",n/a"
        return "\n".join(lines) + "\n"
    if kind == "no time column":
        return good.replace("time,seconds_elapsed,", "t,seconds_elapsed,", 1)
    if kind == "bad time stamps":
        return good.replace(str(T0_NS + 10**9), "yesterday", 1)
    if kind == "not utf-8":
        return b"time,seconds_elapsed,pressure\n\xff\xfe\x00,1,2\n"
    if kind == "duplicated columns":
        return good.replace("relativeAltitude", "pressure", 1)
    if kind == "header only":
        return lines[0] + "\n"
    raise AssertionError(kind)


@pytest.mark.parametrize(
    ("kind", "note"),
    [
        (
            "text in pressure",
            "Barometer.csv: column 'pressure' row 8 holds 'n/a', not a number; the optional "
            "barometer stream is left out",
        ),
        (
            "no time column",
            "Barometer.csv: missing column 'time' (it has: t, seconds_elapsed, relativeAltitude, "
            "pressure); the optional barometer stream is left out",
        ),
        (
            "bad time stamps",
            "Barometer.csv: column 'time' row 7 holds 'yesterday', not an integer time stamp; "
            "the optional barometer stream is left out",
        ),
        (
            "not utf-8",
            "Barometer.csv: not UTF-8 text (invalid start byte at byte 30); the optional "
            "barometer stream is left out",
        ),
        (
            "duplicated columns",
            "Barometer.csv: duplicated column names ['pressure']; the optional barometer "
            "stream is left out",
        ),
        ("header only", "Barometer: no pressure values; no barometer stream"),
    ],
)
def test_a_broken_barometer_csv_costs_the_barometer_not_the_trip(kind: str, note: str) -> None:
    files: dict[str, str | bytes] = {**android_files(), "Barometer.csv": broken_barometer(kind)}
    without_barometer(import_sensorlogger(make_zip(files)), note)


def test_relative_altitude_without_pressure_is_not_turned_into_a_pressure() -> None:
    text = "time,seconds_elapsed,relativeAltitude\n" + "".join(
        f"{T0_NS + i * 10**9},{i}.0,{0.1 * i}\n" for i in range(60)
    )
    result = import_sensorlogger(make_zip({**android_files(), "Barometer.csv": text}))
    without_barometer(result, RELATIVE_ALTITUDE_ONLY)


def test_a_barometer_the_validator_drops_still_makes_a_trip() -> None:
    """Readable but wrong (all zeros): the importer passes it on, the validator drops it."""
    zeros = barometer_csv(scale=0.0)
    trip = validated(
        import_sensorlogger(make_zip({**android_files(), "Barometer.csv": zeros})).trip
    )
    assert trip.barometer is None
    (note,) = trip.notes
    assert note.startswith("streams.barometer.pressure: 300 of 300 values are 0")


@settings(max_examples=60, deadline=None)
@given(
    st.one_of(st.binary(max_size=300), st.text(max_size=300)).map(
        lambda x: x if isinstance(x, bytes) else x.encode()
    )
)
def test_any_barometer_csv_content_leaves_the_import_standing(content: bytes) -> None:
    header = b"time,seconds_elapsed,relativeAltitude,pressure\n"
    for body in (content, header + content):
        result = import_sensorlogger(make_zip({**android_files(), "Barometer.csv": body}))
        trip = validated(result.trip)
        assert len(trip.gyroscope) == 3000


# -------------------------------------------------------------------------- unsafe zips


def test_members_with_absolute_or_climbing_paths_are_ignored_and_never_read() -> None:
    files = {f"rec/{k}": v for k, v in android_files().items()}
    clean = import_sensorlogger(make_zip(files))
    evil = {
        **files,
        "../evil.csv": "time,seconds_elapsed\n",
        "rec/../../Gyroscope.csv": motion_csv((9.0, 9.0, 9.0)),
        "/etc/Location.csv": location_csv(speed_mps=99.0),
        "C:\\temp\\x.csv": "x",
    }
    result = import_sensorlogger(make_zip(evil))
    for name in ("../evil.csv", "rec/../../Gyroscope.csv", "/etc/Location.csv", "C:\\temp\\x.csv"):
        assert any(f"ignored archive member {name!r}" in n for n in result.notes)
    # same content read, same trip (the digest covers only the members that were read)
    assert result.trip["trip_id"] == clean.trip["trip_id"]
    np.testing.assert_array_equal(
        result.trip["streams"]["gyroscope"]["x"], clean.trip["streams"]["gyroscope"]["x"]
    )


def test_a_traversal_member_cannot_stand_in_for_a_missing_file() -> None:
    files = {f"rec/{k}": v for k, v in android_files().items() if k != "Gyroscope.csv"}
    files["rec/../Gyroscope.csv"] = motion_csv((0.0, 0.0, 0.01))
    with pytest.raises(
        LoggerFormatError, match=r"no gyroscope: Gyroscope.csv is not in the export"
    ):
        import_sensorlogger(make_zip(files))


@pytest.mark.parametrize(
    ("raw", "safe"),
    [
        ("rec/Gyroscope.csv", "rec/Gyroscope.csv"),
        ("./rec//Gyroscope.csv", "rec/Gyroscope.csv"),
        ("rec\\Gyroscope.csv", "rec/Gyroscope.csv"),
        ("../Gyroscope.csv", None),
        ("rec/../../x.csv", None),
        ("/abs/x.csv", None),
        ("\\\\server\\share\\x.csv", None),
        ("C:x.csv", None),
    ],
)
def test_safe_member_name(raw: str, safe: str | None) -> None:
    assert safe_member_name(raw) == safe


@given(st.lists(st.sampled_from(["a", "b", "..", ".", "", "/", "\\", "c:", "x.csv"]), max_size=8))
def test_safe_member_names_never_escape(parts: list[str]) -> None:
    name = safe_member_name("/".join(parts))
    if name is not None:
        assert not name.startswith("/")
        assert ".." not in name.split("/")
        assert "\\" not in name


def test_zip_bomb_member_is_refused_before_it_is_inflated() -> None:
    files: dict[str, str | bytes] = {f"rec/{k}": v for k, v in android_files().items()}
    # 16 MiB of one repeated row compresses about 1000:1
    row = f"{T0_NS},0.0,0,0,0\n".encode()
    files["rec/Gravity.csv"] = b"time,seconds_elapsed,z,y,x\n" + row * (16 * 2**20 // len(row))
    files["rec/Accelerometer.csv"] = files["rec/Gravity.csv"]
    # on Android TotalAcceleration wins, so drop it to make the importer read the bomb
    del files["rec/TotalAcceleration.csv"]
    data = make_zip(files)
    assert len(data) < 100_000
    with pytest.raises(LoggerFormatError, match=r"expands \d+:1 .*zip bomb"):
        import_sensorlogger(data)


def test_a_member_larger_than_the_cap_is_refused_from_its_header() -> None:
    """With the ratio check out of the way, the size cap alone stops a 1000:1 member that would
    inflate beyond it, before a byte is inflated."""
    files: dict[str, str | bytes] = {f"rec/{k}": v for k, v in android_files().items()}
    files["rec/TotalAcceleration.csv"] = b"time,seconds_elapsed,z,y,x\n" + b"0" * (16 * 2**20)
    limits = ArchiveLimits(max_total_bytes=4 * 2**20, max_ratio=1e6)
    with pytest.raises(LoggerFormatError, match=r"holds 16.0 MiB uncompressed, more than the 4.0"):
        import_sensorlogger(make_zip(files), limits=limits)


def test_total_uncompressed_size_is_capped() -> None:
    limits = ArchiveLimits(max_total_bytes=200_000)
    data = make_zip({f"rec/{k}": v for k, v in android_files().items()})
    with pytest.raises(LoggerFormatError, match=r"more than the 0.2 MiB|brings the export past"):
        import_sensorlogger(data, limits=limits)
    # the same archive is fine under the default cap of 512 MiB
    assert import_sensorlogger(data).trip["streams"]["accelerometer"]["t"].size == 3000


def test_a_member_whose_declared_size_lies_is_caught() -> None:
    """The central directory says 100 bytes; the member inflates to far more: the CRC check
    (zipfile stops at the declared size) rejects it rather than trusting the directory."""
    data = bytearray(make_zip({f"rec/{k}": v for k, v in android_files().items()}))
    fake = struct.pack("<I", 100)
    i = 0
    while (i := data.find(b"PK\x01\x02", i)) >= 0:  # central directory records
        name_len = struct.unpack_from("<H", data, i + 28)[0]
        if data[i + 46 : i + 46 + name_len].endswith(b"Gyroscope.csv"):
            data[i + 24 : i + 28] = fake
        i += 4
    i = 0
    while (i := data.find(b"PK\x03\x04", i)) >= 0:  # local headers
        name_len = struct.unpack_from("<H", data, i + 26)[0]
        if data[i + 30 : i + 30 + name_len].endswith(b"Gyroscope.csv"):
            data[i + 22 : i + 26] = fake
        i += 4
    with pytest.raises(LoggerFormatError, match=r"Gyroscope.csv is damaged or truncated"):
        import_sensorlogger(bytes(data))


def test_an_unknown_compression_method_is_refused_when_the_member_is_needed() -> None:
    data = bytearray(make_zip({f"rec/{k}": v for k, v in android_files().items()}))
    i = data.find(b"PK\x01\x02")  # the first central directory record: Metadata.csv
    data[i + 10 : i + 12] = struct.pack("<H", 99)
    with pytest.raises(LoggerFormatError, match="uses compression method 99"):
        import_sensorlogger(bytes(data))


def test_truncated_zip_is_a_clear_error() -> None:
    data = make_zip({f"rec/{k}": v for k, v in android_files().items()})
    with pytest.raises(LoggerFormatError, match=r"not a readable zip archive .*truncated"):
        import_sensorlogger(data[: len(data) // 2])


def test_corrupted_member_data_is_a_clear_error() -> None:
    data = bytearray(make_zip({f"rec/{k}": v for k, v in android_files().items()}))
    start = data.find(b"TotalAcceleration.csv") + len("TotalAcceleration.csv")
    data[start + 200 : start + 260] = bytes(60)
    with pytest.raises(LoggerFormatError, match=r"TotalAcceleration.csv is damaged or truncated"):
        import_sensorlogger(bytes(data))


def test_duplicate_member_names_and_member_floods_are_refused() -> None:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("rec/Gyroscope.csv", "a")
        with pytest.warns(UserWarning, match="Duplicate name"):
            zf.writestr("rec/Gyroscope.csv", "b")
    with pytest.raises(LoggerFormatError, match="appears twice"):
        import_sensorlogger(buf.getvalue())
    flood = make_zip({f"f{i}.txt": "" for i in range(50)})
    with pytest.raises(LoggerFormatError, match="50 entries"):
        import_sensorlogger(flood, limits=ArchiveLimits(max_members=20))


def test_two_recordings_in_one_archive_are_not_mixed() -> None:
    files = {f"{d}/{k}": v for d in ("a", "b") for k, v in android_files().items()}
    with pytest.raises(LoggerFormatError, match="several recordings"):
        import_sensorlogger(make_zip(files))


def test_bytes_that_are_no_export() -> None:
    with pytest.raises(LoggerFormatError, match="not a Sensor Logger export"):
        import_sensorlogger(b"hello world")
    with pytest.raises(LoggerFormatError, match="no Sensor Logger CSV files"):
        import_sensorlogger(make_zip({"notes.txt": "x"}))


# ------------------------------------------------------------------- broken CSV content


def test_missing_required_column_is_named() -> None:
    files = android_files()
    files["Gyroscope.csv"] = files["Gyroscope.csv"].replace(",x\n", ",w\n", 1)
    with pytest.raises(LoggerFormatError, match=r"Gyroscope.csv: missing column 'x' \(it has: "):
        import_sensorlogger(make_zip(files))
    files = android_files()
    files["Location.csv"] = files["Location.csv"].replace(",latitude\n", ",lat\n", 1)
    with pytest.raises(LoggerFormatError, match=r"Location.csv: missing column 'latitude'"):
        import_sensorlogger(make_zip(files))


def test_text_in_a_number_column_names_file_column_and_row() -> None:
    files = android_files()
    lines = files["Gyroscope.csv"].splitlines()
    lines[4] = lines[4].rsplit(",", 1)[0] + ",abc"
    files["Gyroscope.csv"] = "\n".join(lines) + "\n"
    with pytest.raises(LoggerFormatError, match=r"Gyroscope.csv: column 'x' row 5 holds 'abc'"):
        import_sensorlogger(make_zip(files))


def test_empty_file_and_cut_off_last_line() -> None:
    files = android_files()
    files["Gyroscope.csv"] = ""
    with pytest.raises(LoggerFormatError, match=r"Gyroscope.csv holds no usable samples"):
        import_sensorlogger(make_zip(files))
    files = android_files()
    files["Gyroscope.csv"] += f"{T0_NS + 10**11},100.0,0.01"  # recording ended mid-line
    result = import_sensorlogger(make_zip(files))
    assert "Gyroscope.csv: dropped 1 rows whose number of cells differs from the header" in (
        result.notes
    )


def test_fixes_without_a_position_are_dropped() -> None:
    files = android_files()
    header, body = files["Location.csv"].split("\n", 1)
    before = f"{T0_NS - 2 * 10**9},0.5,0,0,0,15.1,0,0,214.2,0.0,0.0\n"  # README's example
    invalid = f"{T0_NS - 10**9},0.7,0,0,0,-1,0,0,214.2,{LON0},{LAT0}\n"
    files["Location.csv"] = f"{header}\n{before}{invalid}{body}"
    result = import_sensorlogger(make_zip(files))
    assert "Location: dropped 1 fixes with position 0, 0 (no position)" in result.notes
    assert "Location: dropped 1 fixes with negative horizontalAccuracy (no position)" in (
        result.notes
    )
    assert len(validated(result.trip).gps) == 60


def test_negative_seconds_elapsed_are_dropped_and_counted() -> None:
    files = android_files()
    stale = f"{T0_NS - 4 * 86_400 * 10**9},-345600.0,0,0,0\n"
    header, body = files["Gyroscope.csv"].split("\n", 1)
    files["Gyroscope.csv"] = f"{header}\n{stale}{stale}{body}"
    result = import_sensorlogger(make_zip(files))
    assert any(n.startswith("Gyroscope: dropped 2 samples with negative") for n in result.notes)
    assert validated(result.trip).gyroscope.t_s[0] == pytest.approx(T0_NS / 1e9, abs=1e-6)


# ---------------------------------------------------------- platform and sign convention


def ios_files(*, standardised: bool = False) -> dict[str, str]:
    """iOS phone lying flat, face up: gravity -z in iOS's convention (+z when standardised)."""
    sign = 1.0 if standardised else -1.0
    meta = (
        "version,device name,recording epoch time,recording time,recording timezone,platform,"
        "appVersion,sensors,sampleRateMs,standardisation\n"
        "3,iPhone 15,1752154081451,2025-07-10_13-28-01,UTC,ios,1.43.2,Accelerometer|Gravity,"
        f"10|10,{'true' if standardised else 'false'}\n"
    )
    return {
        "Metadata.csv": meta,
        "Accelerometer.csv": motion_csv((0.1, 0.0, 0.0)),
        "Gravity.csv": motion_csv((0.0, 0.0, sign * GRAVITY_MPS2)),
        "Gyroscope.csv": motion_csv((0.0, 0.0, 0.01)),
        "Location.csv": location_csv(),
    }


def test_ios_lying_flat_reads_plus_z_after_conversion() -> None:
    trip = validated(import_sensorlogger(make_zip(ios_files())).trip)
    np.testing.assert_allclose(trip.accelerometer.xyz[0], [-0.1, 0.0, GRAVITY_MPS2])
    np.testing.assert_allclose(trip.gyroscope.xyz[0], [0.0, 0.0, 0.01])  # not negated


def test_standardised_ios_is_already_android() -> None:
    result = import_sensorlogger(make_zip(ios_files(standardised=True)))
    np.testing.assert_allclose(
        xyz_first(result.trip["streams"]["accelerometer"]), [0.1, 0.0, GRAVITY_MPS2]
    )
    assert not any("negated" in n for n in result.notes)


def xyz_first(stream: dict[str, np.ndarray]) -> list[float]:
    return [float(stream[k][0]) for k in ("x", "y", "z")]


def test_unknown_platform_is_asked_for_rather_than_guessed() -> None:
    files = ios_files()
    del files["Metadata.csv"]
    with pytest.raises(LoggerFormatError, match="pass platform='ios' or platform='android'"):
        import_sensorlogger(make_zip(files))
    as_ios = import_sensorlogger(make_zip(files), platform="ios").trip["streams"]
    as_android = import_sensorlogger(make_zip(files), platform="android").trip["streams"]
    for k in ("x", "y", "z"):
        np.testing.assert_array_equal(as_ios["accelerometer"][k], -as_android["accelerometer"][k])


# ------------------------------------------------------------------ clocks and precision


def test_nanosecond_stamps_are_parsed_as_integers() -> None:
    cells = ["1752154081451419123", "1752154081451419124", "1.7521540814514191e+18"]
    ints = to_int64(cells, "t", "time")
    assert ints[0] == 1752154081451419123 and ints[1] - ints[0] == 1
    assert ints[2] == int(Decimal("1.7521540814514191e+18"))


@given(st.integers(min_value=10**18, max_value=4 * 10**18))
def test_epoch_seconds_from_ns_round_correctly(t_ns: int) -> None:
    exact = Decimal(t_ns) / Decimal(10**9)
    got = float(epoch_s_from_ns(np.array([t_ns], dtype=np.int64))[0])
    # within one float64 step of the exact value (about 0.5 us at these magnitudes)
    assert abs(Decimal(got) - exact) <= Decimal(math.ulp(got))


@settings(max_examples=50)
@given(st.lists(st.floats(0, 100, allow_nan=False), min_size=1, max_size=50))
def test_sort_unique_gives_increasing_times_with_their_values(times: list[float]) -> None:
    t = np.array(times)
    values = t * 2.0 + 1.0
    notes: list[str] = []
    t_out, (v_out,) = sort_unique(t, [values], "s", notes)
    assert (np.diff(t_out) > 0).all()
    np.testing.assert_array_equal(v_out, t_out * 2.0 + 1.0)
    assert set(t_out) == set(t)


# --------------------------------------------------------------------------- HTTP Push


def push_message(mid: int, t_ns: int, **extra: Any) -> dict[str, Any]:
    payload = [
        {"name": "accelerometer", "time": t_ns, "values": {"x": 0.0, "y": 0.0, "z": 0.0}},
        {"name": "gravity", "time": t_ns, "values": {"x": 0.0, "y": 0.0, "z": -GRAVITY_MPS2}},
        {"name": "gyroscope", "time": t_ns, "values": {"x": 0.0, "y": 0.0, "z": 0.01}},
    ]
    return {"messageId": mid, "sessionId": "s", "deviceId": "d", "payload": payload, **extra}


def test_push_validation_messages() -> None:
    with pytest.raises(LoggerFormatError, match="no push messages"):
        assemble_sensorlogger_push([])
    with pytest.raises(LoggerFormatError, match="'messageId' must be an integer"):
        assemble_sensorlogger_push([{**push_message(1, T0_NS), "messageId": "1"}])
    with pytest.raises(LoggerFormatError, match="'payload' must be an array"):
        assemble_sensorlogger_push([{**push_message(1, T0_NS), "payload": {}}])
    bad = push_message(1, T0_NS)
    bad["payload"][0]["time"] = 1.5e18
    with pytest.raises(LoggerFormatError, match="'time' must be integer ns"):
        assemble_sensorlogger_push([bad])
    # no location: the platform cannot be told and is asked for
    with pytest.raises(LoggerFormatError, match="pass platform="):
        assemble_sensorlogger_push([push_message(1, T0_NS)])
    with pytest.raises(LoggerFormatError, match="no GPS: no location samples were pushed"):
        assemble_sensorlogger_push([push_message(1, T0_NS)], platform="ios")


def test_push_conflicting_payloads_under_one_id_keep_all_samples() -> None:
    a, b = push_message(1, T0_NS), push_message(1, T0_NS + 10**8)
    loc = {"name": "location", "time": T0_NS, "values": {"latitude": LAT0, "longitude": LON0}}
    a["payload"].append(loc)
    one = assemble_sensorlogger_push([a, b], platform="android")
    two = assemble_sensorlogger_push([b, a], platform="android")
    assert one.trip["trip_id"] == two.trip["trip_id"]
    assert one.trip["streams"]["gyroscope"]["t"].size == 2
    assert any("arrived with different payloads" in n for n in one.notes)


# ---------------------------------------------------------------------------- phyphox


def phyphox_csv(header: list[str], rows: list[list[float]], *, sep: str = ",") -> str:
    head = sep.join(f'"{h}"' for h in header)
    comma = sep == ";"
    body = [
        sep.join((f"{v:.9E}".replace(".", ",") if comma else f"{v:.9E}") for v in r) for r in rows
    ]
    return "\n".join([head, *body]) + "\n"


START_S = 1_710_697_732.324872  # a real meta/time.csv's START system time


def phyphox_zip(
    *, linear_only: bool = False, pause: bool = True, pressure: str | None = None
) -> bytes:
    """A phyphox zip export; with `pressure` also Pressure.csv, the "Pressure" sensor's
    export (its CSV text)."""
    t = np.arange(0.0, 80.0, 0.01)  # experiment time, 100 Hz
    acc_name = "Linear Acceleration" if linear_only else "Acceleration"
    acc = phyphox_csv(
        ["Time (s)", *(f"{acc_name} {a} (m/s^2)" for a in "xyz")],
        [[ti, 0.0, 0.0, 0.0 if linear_only else 9.81] for ti in t],
    )
    gyro = phyphox_csv(
        ["Time (s)", *(f"Gyroscope {a} (rad/s)" for a in "xyz")], [[ti, 0, 0, 0.01] for ti in t]
    )
    fixes = np.arange(0.0, 80.0, 1.0)
    loc = phyphox_csv(
        [
            "Time (s)",
            "Latitude (°)",
            "Longitude (°)",
            "Altitude (m)",
            "Altitude WGS84 (m)",
            "Speed (m/s)",
            "Direction (°)",
            "Distance (km)",
            "Horizontal Accuracy (m)",
            "Vertical Accuracy (m)",
            "Satellites",
        ],
        [
            [ti, LAT0 + ti * 10 / 111_195, LON0, 500, 548, 10.0, 0.0, ti / 100, 4, 3, 12]
            for ti in fixes
        ],
    )
    events = [("START", 0.0, START_S)]
    if pause:  # paused at 40 s of experiment time for 100 s of wall-clock time
        events += [("PAUSE", 40.0, START_S + 40.0), ("START", 40.0, START_S + 140.0)]
    time_csv = '"event","experiment time","system time","system time text"\n' + "".join(
        f'"{e}",{x:.15E},{s:.15E},"x"\n' for e, x, s in events
    )
    device = '"property","value"\n"deviceModel","SM-G991B"\n"deviceBrand","samsung"\n'
    members = {
        "Accelerometer.csv": acc,
        "Gyroscope.csv": gyro,
        "Location.csv": loc,
        "meta/time.csv": time_csv,
        "meta/device.csv": device,
    }
    if pressure is not None:
        members["Pressure.csv"] = pressure
    return make_zip(members)


def phyphox_pressure_csv() -> str:
    """The "Pressure" sensor at 5 Hz over the 80 s of experiment time: 1000 hPa falling."""
    t = np.arange(0.0, 80.0, 0.2)
    return phyphox_csv(["Time (s)", "Pressure (hPa)"], [[ti, 1000.0 - 0.01 * ti] for ti in t])


def test_phyphox_zip_maps_experiment_time_across_a_pause() -> None:
    data = phyphox_zip()
    assert detect_format(data) == "phyphox-zip"
    result = import_phyphox(data)
    trip = validated(result.trip)
    acc_t = trip.accelerometer.t_s
    assert acc_t[0] == pytest.approx(START_S)
    # experiment second 40 is wall-clock second 140 (100 s paused); 39.99 is still 39.99
    assert acc_t[np.searchsorted(acc_t, START_S + 100)] == pytest.approx(START_S + 140.0)
    assert acc_t[3999] == pytest.approx(START_S + 39.99)
    np.testing.assert_allclose(trip.accelerometer.xyz[0], [0, 0, 9.81])  # no sign change
    assert result.trip["phone_model"] == "samsung SM-G991B"
    assert any("2 START events" in n for n in result.notes)
    assert import_file(data).trip["trip_id"] == result.trip["trip_id"]


def test_phyphox_single_csv_semicolon_decimal_comma_needs_a_start_time() -> None:
    t = np.arange(0.0, 60.0, 0.02)
    fixes = set(np.round(np.arange(0.0, 60.0, 1.0), 2))
    header = [
        "Time (s)",
        "Acceleration x (m/s^2)",
        "Acceleration y (m/s^2)",
        "Acceleration z (m/s^2)",
        "Time (s)",
        "Gyroscope x (rad/s)",
        "Gyroscope y (rad/s)",
        "Gyroscope z (rad/s)",
        "Time (s)",
        "Latitude (°)",
        "Longitude (°)",
    ]
    rows = [
        [ti, 0, 0, 9.81, ti, 0, 0, 0.02, ti, LAT0 + ti * 1e-4, LON0]
        if round(ti, 2) in fixes
        else [ti, 0, 0, 9.81, ti, 0, 0, 0.02, math.nan, math.nan, math.nan]
        for ti in t
    ]
    text = phyphox_csv(header, rows, sep=";").replace("NAN", "")
    data = text.encode()
    assert detect_format(data) == "phyphox-csv"
    with pytest.raises(LoggerFormatError, match="pass start_epoch_s"):
        import_phyphox(data)
    trip = validated(import_phyphox(data, start_epoch_s=START_S).trip)
    assert len(trip.gps) == 60
    assert trip.gyroscope.xyz[0, 2] == pytest.approx(0.02)
    assert trip.accelerometer.t_s[-1] == pytest.approx(START_S + 59.98)


def test_phyphox_pressure_and_vertical_accuracy() -> None:
    result = import_phyphox(phyphox_zip(pressure=phyphox_pressure_csv()))
    trip = validated(result.trip)
    baro = trip.barometer
    assert baro is not None and len(baro) == 400
    assert baro.t_s[0] == pytest.approx(START_S)
    # on the experiment clock mapped across the pause like the other sensors
    i = int(np.searchsorted(baro.t_s, START_S + 100.0))
    assert baro.t_s[i] == pytest.approx(START_S + 140.0)
    assert baro.pressure_hpa[i] == pytest.approx(1000.0 - 0.01 * 40.0)
    # "Vertical Accuracy (m)" of the location export (3 m)
    np.testing.assert_array_equal(trip.gps.vertical_accuracy_m, 3.0)
    assert not any("barometer" in n or "pressure" in n for n in trip.notes)


def test_phyphox_unreadable_pressure_costs_only_the_barometer() -> None:
    text = phyphox_pressure_csv().replace("9.999200000E+02", "oops", 1)
    assert "oops" in text
    result = import_phyphox(phyphox_zip(pressure=text))
    without_barometer(
        result,
        (
            "Pressure.csv: column 'Pressure (hPa)' row 42 holds 'oops', not a number; the optional "
            "barometer stream is left out"
        ),
    )
    # a lone Pressure export is phyphox's, and not enough for a trip
    data = phyphox_pressure_csv().encode()
    assert detect_format(data) == "phyphox-csv"
    with pytest.raises(LoggerFormatError, match="no accelerometer and gyroscope and GPS: "):
        import_phyphox(data, start_epoch_s=START_S)


def test_phyphox_linear_acceleration_is_not_enough() -> None:
    with pytest.raises(LoggerFormatError, match="export 'Acceleration with g'"):
        import_phyphox(phyphox_zip(linear_only=True))


# ------------------------------------------------------------------ SensorLog, synthetic


SENSORLOG_HEADER = (
    "loggingTime(txt),locationTimestamp_since1970(s),locationLatitude(WGS84),"
    "locationLongitude(WGS84),locationSpeed(m/s),locationCourse(°),"
    "locationHorizontalAccuracy(m),accelerometerTimestamp_sinceReboot(s),"
    "accelerometerAccelerationX(G),accelerometerAccelerationY(G),"
    "accelerometerAccelerationZ(G),gyroTimestamp_sinceReboot(s),gyroRotationX(rad/s),"
    "gyroRotationY(rad/s),gyroRotationZ(rad/s)"
)


# the current export's altimeter columns, in its order, and its vertical accuracy column
SENSORLOG_ALTIMETER = (
    "altimeterTimestamp_sinceReboot(s),altimeterReset(bool),altimeterRelativeAltitude(m),"
    "altimeterPressure(kPa)"
)


def sensorlog_csv(
    *, zone: str = "", epoch_columns: bool = True, altimeter: str | None = None
) -> str:
    """10 Hz for 60 s from 2023-11-14T22:13:20Z, the local clock at UTC+01:00; each row is
    logged 0-20 ms after its sample. With `altimeter` (the pressure column's header), also
    ``locationVerticalAccuracy(m)`` (3 m) and a 1 Hz altimeter repeated in every row until its
    next sample, as SensorLog writes it: 100 kPa falling 0.001 kPa/s."""
    header = SENSORLOG_HEADER
    if altimeter is not None:
        header = header.replace(
            "locationHorizontalAccuracy(m)",
            "locationVerticalAccuracy(m),locationHorizontalAccuracy(m)",
        )
        header += "," + SENSORLOG_ALTIMETER.replace("altimeterPressure(kPa)", altimeter)
    rows = [header]
    boot = 1_700_000_000.0 - 5000.0  # the phone booted 5000 s before the first sample
    latency = np.random.default_rng(3).uniform(0.0, 0.02, 600)
    for i in range(600):
        t = 1_700_000_000.0 + i / 10
        local = datetime_text(t + latency[i] + 3600) + zone
        fix = float(int(t)) if epoch_columns else ""
        lat = LAT0 + int(t - 1_700_000_000.0) * 1e-4
        vertical = "3.0," if altimeter is not None else ""
        row = (
            f"{local},{fix},{lat},{LON0},10.0,0.5,{vertical}4.0,{t - boot:.6f},0.0,0.0,-1.0,"
            f"{t - boot:.6f},0.0,0.0,0.01"
        )
        if altimeter is not None:
            k = i // 10  # the latest 1 Hz altimeter sample
            row += f",{1_700_000_000.0 + k - boot:.6f},0,{0.08 * k:.3f},{100.0 - 0.001 * k:.4f}"
        rows.append(row)
    return "\n".join(rows) + "\n"


def datetime_text(t_s: float) -> str:
    return datetime.fromtimestamp(t_s, UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]


def test_sensorlog_naive_times_get_their_offset_from_the_epoch_columns() -> None:
    result = import_sensorlog(sensorlog_csv().encode())
    assert result.utc_offset_s == 3600.0
    trip = validated(result.trip)
    # the boot offset absorbs the median logging latency (10 ms); sample spacing is exact
    assert trip.accelerometer.t_s[0] == pytest.approx(1_700_000_000.0, abs=0.015)
    np.testing.assert_allclose(np.diff(trip.accelerometer.t_s), 0.1, atol=1e-6)
    np.testing.assert_allclose(trip.accelerometer.xyz[0], [0.0, 0.0, GRAVITY_MPS2])
    with_zone = import_sensorlog(sensorlog_csv(zone="+01:00").encode())
    np.testing.assert_allclose(
        with_zone.trip["streams"]["accelerometer"]["t"],
        result.trip["streams"]["accelerometer"]["t"],
    )


def test_sensorlog_altimeter_pressure_in_kpa_becomes_the_barometer_in_hpa() -> None:
    result = import_sensorlog(
        sensorlog_csv(zone="+01:00", altimeter="altimeterPressure(kPa)").encode()
    )
    trip = validated(result.trip)
    baro = trip.barometer
    assert baro is not None and len(baro) == 60  # one per altimeter stamp, not per row
    np.testing.assert_allclose(baro.pressure_hpa, 1000.0 - 0.01 * np.arange(60), atol=1e-9)
    # the altimeter stamp is on the motion clock: the same boot offset as the accelerometer
    np.testing.assert_allclose(baro.t_s, trip.accelerometer.t_s[::10], atol=1e-6)
    assert "barometer: 60 samples of altimeterPressure(kPa) in hPa" in result.notes
    np.testing.assert_array_equal(trip.gps.vertical_accuracy_m, 3.0)
    assert trip.notes == ()


def test_sensorlog_unreadable_altimeter_costs_only_the_barometer() -> None:
    text = sensorlog_csv(zone="+01:00", altimeter="altimeterPressure(kPa)")
    lines = text.splitlines()
    lines[12] = lines[12].rsplit(",", 1)[0] + ",--"
    result = import_sensorlog(("\n".join(lines) + "\n").encode())
    without_barometer(
        result,
        (
            "upload: column 'altimeterPressure(kPa)' row 13 holds '--', not a number; the optional "
            "barometer stream is left out"
        ),
    )


def test_sensorlog_altimeter_units_come_from_the_header_and_the_validator_checks() -> None:
    # kPa values under an hPa header: passed on as hPa, recognised by the validator
    mislabelled = sensorlog_csv(zone="+01:00", altimeter="altimeterPressure(hPa)")
    trip = validated(import_sensorlog(mislabelled.encode()).trip)
    assert trip.barometer is not None
    assert trip.barometer.pressure_hpa[0] == pytest.approx(1000.0)
    assert trip.notes == (
        "streams.barometer.pressure: median 99.9705 looks like kPa; converted to hPa",
    )
    result = import_sensorlog(
        sensorlog_csv(zone="+01:00", altimeter="altimeterPressure(atm)").encode()
    )
    assert (
        "barometer: unknown unit in 'altimeterPressure(atm)'; its values are passed on as they are"
    ) in result.notes


def test_sensorlog_without_any_clock_reference_asks_for_the_offset() -> None:
    text = sensorlog_csv(epoch_columns=False)
    text = text.replace("locationTimestamp_since1970(s)", "locationFix(s)")
    with pytest.raises(LoggerFormatError, match="pass utc_offset_s"):
        import_sensorlog(text.encode())
    with pytest.raises(LoggerFormatError, match=r"missing column 'loggingTime\(txt\)'"):
        import_sensorlog(text.replace("loggingTime(txt)", "time").encode())


# --------------------------------------------------------------- Torque and CAN, synthetic


def torque_csv(*, gps_time: bool = True, unit: str = "km/h") -> str:
    header = "GPS Time, Device Time, Longitude, Latitude,GPS Speed (Meters/second)," + (
        f" Speed (OBD)({unit})"
    )
    rows = [header]
    for i in range(30):
        gps = f"Wed Feb 23 06:37:{i + 10:02d} GMT+08:00 2022" if gps_time and i > 2 else "-"
        speed = "-" if i == 5 else f"{36 + i}"
        rows.append(f"{gps},23-Feb-2022 06:37:{i + 10:02d}.374,101.4,3.06,10.0,{speed}")
        if i == 15:
            rows.append(header)  # logging restarted into the same file
    return "\n".join(rows) + "\n"


def test_torque_obd_speed_units_missing_values_and_repeated_header() -> None:
    t_s, speed = obd_speed_from_torque(torque_csv().encode())
    assert len(t_s) == 29  # one "-"
    assert speed[0] == pytest.approx(10.0)  # 36 km/h
    # 06:37:10.374 at GMT+08:00
    assert t_s[0] == pytest.approx(1645569430.374, abs=1e-3)
    _, mph = obd_speed_from_torque(torque_csv(unit="mph").encode())
    assert mph[0] == pytest.approx(36 * 0.44704)
    with pytest.raises(LoggerFormatError, match="no row has a GPS Time"):
        obd_speed_from_torque(torque_csv(gps_time=False).encode())
    t_given, _ = obd_speed_from_torque(torque_csv(gps_time=False).encode(), utc_offset_s=28800)
    np.testing.assert_allclose(t_given, t_s)


def test_can_speed_with_epoch_or_zoned_times_needs_no_offset() -> None:
    epoch = "t,v\n" + "".join(f"{1_700_000_000 + i * 0.1:.3f},{i}\n" for i in range(50))
    t_s, v = import_can_speed_csv(epoch.encode(), "v", "km/h", time_column="t")
    assert t_s[0] == pytest.approx(1_700_000_000.0) and v[10] == pytest.approx(10 / 3.6)
    zoned = "Time,Speed\n2023-11-14T23:13:20.000+01:00,3\n2023-11-14T23:13:21.000+01:00,4\n"
    t_z, _ = import_can_speed_csv(zoned.encode(), "Speed", "m/s")
    np.testing.assert_allclose(t_z, [1_700_000_000.0, 1_700_000_001.0])
    with pytest.raises(LoggerFormatError, match="unknown speed unit"):
        import_can_speed_csv(zoned.encode(), "Speed", "furlongs")


def test_merge_obd_speed_checks_its_input() -> None:
    trip = import_sensorlogger(make_zip(android_files())).trip
    t0 = float(trip["streams"]["accelerometer"]["t"][0])
    t = t0 + np.arange(0.0, 70.0, 0.5)
    merged = merge_obd_speed(trip, t, np.full(t.size, 10.0))
    obd = validated(merged).obd_speed
    assert obd is not None and obd.t_s[-1] <= t0 + 60 + 5  # trimmed to the IMU span
    with pytest.raises(LoggerFormatError, match="equal length"):
        merge_obd_speed(trip, t, np.ones(3))
    with pytest.raises(LoggerFormatError, match="negative speeds"):
        merge_obd_speed(trip, t, np.full(t.size, -3.0))
    with pytest.raises(LoggerFormatError, match="needs a trip document"):
        merge_obd_speed({"streams": {}}, t, np.full(t.size, 1.0))


# ---------------------------------------------------------------------------- detection


def test_detect_format_on_other_json_and_push_captures() -> None:
    with pytest.raises(LoggerFormatError, match="no importer knows"):
        detect_format(b'{"schema": "other"}')
    doc = {"schema": "roadgrade.trip/v1", "trip_id": "x"}
    with pytest.raises(LoggerFormatError, match=r"already a roadgrade.trip"):
        detect_format(orjson.dumps(doc))
    lines = b"\n".join(orjson.dumps(push_message(i, T0_NS + i * 10**8)) for i in range(3))
    assert detect_format(lines) == "sensorlogger-push"
    with pytest.raises(LoggerFormatError, match="pass platform="):
        import_file(lines)  # read as push messages (and the platform is unknown)
