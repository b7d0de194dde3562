"""Compact array columns: little-endian float32 (or float64 for geometry), zlib-compressed.

Profiles are stored as one blob per array, never a row per bin: a 1 km segment at 0.2 m is 5,000
bins, which would be 5,000 rows per pass.
"""

from __future__ import annotations

import zlib

import numpy as np

_F32 = np.dtype("<f4")
_F64 = np.dtype("<f8")
# zlib level 1: float noise compresses poorly anyway; NaN runs (unobserved bins) compress well
# at any level, and level 1 keeps the per-trip write cheap.
_LEVEL = 1


def encode_f32(values: np.ndarray) -> bytes:
    """(n,) array -> zlib(little-endian float32 bytes)."""
    arr = np.ascontiguousarray(np.asarray(values, dtype=_F32).ravel())
    return zlib.compress(arr.tobytes(), _LEVEL)


def decode_f32(blob: bytes | None) -> np.ndarray:
    """Inverse of `encode_f32`; an empty or missing blob gives an empty array."""
    if not blob:
        return np.empty(0, dtype=np.float32)
    return np.frombuffer(zlib.decompress(blob), dtype=_F32).astype(np.float32)


def encode_f64(values: np.ndarray) -> bytes:
    """(n,) or (n, k) array -> zlib(little-endian float64 bytes), flattened."""
    arr = np.ascontiguousarray(np.asarray(values, dtype=_F64).ravel())
    return zlib.compress(arr.tobytes(), _LEVEL)


def decode_f64(blob: bytes | None, columns: int = 1) -> np.ndarray:
    if not blob:
        return np.empty((0, columns) if columns > 1 else 0, dtype=np.float64)
    arr = np.frombuffer(zlib.decompress(blob), dtype=_F64).astype(np.float64)
    return arr.reshape(-1, columns) if columns > 1 else arr
