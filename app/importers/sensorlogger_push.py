"""Sensor Logger "HTTP Push" (and MQTT, same schema): assemble the live batches of one session.

Each POST body is ``{"messageId": int, "sessionId": str, "deviceId": str, "payload": [{"name":
"accelerometer", "time": <int ns>, "values": {"x": ..., "y": ..., "z": ...}}, ...]}``
(awesome-sensor-logger PUSHING.md). Messages can arrive out of order or twice (retries), and the
end of a session is not signalled, so the caller decides which messages make one trip. Assembly
is order-independent: the union of all samples is sorted by time and exact duplicates are
dropped, so any arrival order and any number of retries give the same trip.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Mapping
from typing import Any

import orjson

from app.importers.result import ImportResult, LoggerFormatError
from app.importers.sensorlogger import OPTIONAL_SENSORS, SensorLoggerData, convert
from app.importers.tables import records_to_table

# push name -> the export's file stem (the reader of the files does the rest)
PUSH_SENSORS = {
    "accelerometer": "Accelerometer",
    "gravity": "Gravity",
    # Not in the published list of push names, accepted in case a version sends it
    "totalacceleration": "TotalAcceleration",
    "accelerometeruncalibrated": "AccelerometerUncalibrated",
    "gyroscope": "Gyroscope",
    "gyroscopeuncalibrated": "GyroscopeUncalibrated",
    "magnetometer": "Magnetometer",
    "location": "Location",
    # values {"pressure": hPa, "relativeAltitude": m}
    "barometer": "Barometer",
}


def _canonical(obj: Any) -> bytes:
    return orjson.dumps(obj, option=orjson.OPT_SORT_KEYS)


def assemble_sensorlogger_push(
    messages: Iterable[Mapping[str, Any]],
    *,
    trip_id: str | None = None,
    device_id: str | None = None,
    platform: str | None = None,
) -> ImportResult:
    """Build one trip from the HTTP Push messages of one recording session.

    Parameters
    ----------
    messages : decoded JSON bodies, in any order, duplicates allowed; all must carry the same
        ``sessionId``.
    trip_id : defaults to an id derived from the session and the samples received.
    device_id : defaults to the messages' ``deviceId``.
    platform : ``"ios"`` or ``"android"``. Push messages do not state it; when omitted it is
        told from the location fields (``altitudeAboveMeanSeaLevel`` is iOS-only) or a
        ``totalacceleration`` stream (Android-only).

    Raises
    ------
    LoggerFormatError
        for malformed messages, mixed sessions, or missing accelerometer, gyroscope or location.
    """
    notes: list[str] = []
    # messageId -> {canonical payload: payload}; identical retries collapse into one entry
    by_id: dict[int, dict[bytes, list[Any]]] = {}
    sessions: set[str] = set()
    devices: set[str] = set()
    n_messages = 0
    for i, msg in enumerate(messages):
        n_messages += 1
        if not isinstance(msg, Mapping):
            raise LoggerFormatError(f"push message {i}: not a JSON object")
        mid, session, payload = msg.get("messageId"), msg.get("sessionId"), msg.get("payload")
        if not isinstance(mid, int) or isinstance(mid, bool):
            raise LoggerFormatError(f"push message {i}: 'messageId' must be an integer")
        if not isinstance(session, str) or not session:
            raise LoggerFormatError(f"push message {mid}: 'sessionId' is missing")
        if not isinstance(payload, list):
            raise LoggerFormatError(f"push message {mid}: 'payload' must be an array")
        sessions.add(session)
        if isinstance(msg.get("deviceId"), str) and msg["deviceId"]:
            devices.add(msg["deviceId"])
        by_id.setdefault(mid, {}).setdefault(_canonical(payload), payload)
    if n_messages == 0:
        raise LoggerFormatError("no push messages")
    if len(sessions) > 1:
        raise LoggerFormatError(
            f"push messages from {len(sessions)} sessions ({', '.join(sorted(sessions)[:3])}...); "
            "assemble one session at a time"
        )
    if len(devices) > 1:
        raise LoggerFormatError(f"one session but {len(devices)} deviceIds: {sorted(devices)}")
    n_repeats = n_messages - sum(len(copies) for copies in by_id.values())
    if n_repeats:
        notes.append(f"push: ignored {n_repeats} repeated messages (same messageId and payload)")
    conflicting = sorted(mid for mid, copies in by_id.items() if len(copies) > 1)
    if conflicting:
        # a restarted app can reuse ids; keeping every sample is the order-independent choice
        notes.append(
            f"push: messageIds {conflicting[:5]} arrived with different payloads; "
            "all their samples are kept"
        )
    # per sensor: (time, canonical values) -> values; equal keys are exact duplicates
    samples: dict[str, dict[tuple[int, bytes], dict[str, Any]]] = {}
    n_used = 0
    malformed: dict[str, int] = {}
    for copies in by_id.values():
        for payload in copies.values():
            for entry in payload:
                stem = _sample_stem(entry)
                if stem is None:
                    continue
                values, time = entry.get("values"), entry.get("time")
                problem = None
                if not isinstance(values, dict):
                    problem = "no 'values'"
                elif not isinstance(time, int) or isinstance(time, bool):
                    problem = "'time' must be integer ns"
                if problem is not None:
                    # a malformed sample of an optional sensor is skipped (and counted)
                    if stem not in OPTIONAL_SENSORS:
                        raise LoggerFormatError(f"push sample of {entry.get('name')!r}: {problem}")
                    malformed[stem] = malformed.get(stem, 0) + 1
                    continue
                assert isinstance(values, dict) and isinstance(time, int)
                n_used += 1
                samples.setdefault(stem, {})[(time, _canonical(values))] = values
    for stem, n_bad in sorted(malformed.items()):
        notes.append(
            f"push: skipped {n_bad} malformed {stem.lower()} samples (no 'values' object or "
            "no integer ns 'time')"
        )
    n_kept = sum(len(s) for s in samples.values())
    tables = {}
    digest = hashlib.sha256(next(iter(sessions)).encode("utf-8"))
    for stem in sorted(samples):
        # sorted keys make the table (and the digest) independent of arrival order
        keys = sorted(samples[stem])
        for time, values_json in keys:
            digest.update(b"%d:%s;" % (time, values_json))
        records = [{"time": time, **samples[stem][(time, vj)]} for time, vj in keys]
        tables[stem] = records_to_table(records, f"push {stem.lower()}")
    if n_used > n_kept:
        notes.append(f"push: dropped {n_used - n_kept} exact duplicate samples")
    where = {
        "accelerometer": "no accelerometer (+ gravity) or totalacceleration samples were pushed",
        "gyroscope": "no gyroscope samples were pushed",
        "gps": "no location samples were pushed",
    }
    return convert(
        SensorLoggerData(tables, {"device id": next(iter(devices), "")}, notes),
        source_format="sensorlogger-push",
        digest=digest.hexdigest(),
        trip_id=trip_id,
        device_id=device_id,
        platform=platform,
        missing_where=where,
        stale_by_gap=True,
    )


def _sample_stem(entry: Any) -> str | None:
    if not isinstance(entry, Mapping) or not isinstance(entry.get("name"), str):
        raise LoggerFormatError("push payload entry without a 'name'")
    return PUSH_SENSORS.get(entry["name"].lower())
