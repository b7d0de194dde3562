"""Sensor Logger HTTP Push bodies built from recorded samples (shared by the importer tests
and the service's ingest tests)."""

from __future__ import annotations

from typing import Any


def push_batches(
    samples: list[tuple[int, dict[str, Any]]], session_id: str, device_id: str, batch_s: float
) -> list[dict[str, Any]]:
    """One push message a `batch_s` period: `samples` are (time ns, entry), sorted here in
    place by time; the messages are numbered from 0 in time order."""
    samples.sort(key=lambda s: s[0])
    t0 = samples[0][0]
    groups: dict[int, list[dict[str, Any]]] = {}
    for t, entry in samples:
        groups.setdefault(int((t - t0) / 1e9 // batch_s), []).append(entry)
    return [
        {"messageId": i, "sessionId": session_id, "deviceId": device_id, "payload": payload}
        for i, (_, payload) in enumerate(sorted(groups.items()))
    ]
