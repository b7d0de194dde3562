"""JSON rendering with orjson (profiles are long float arrays)."""

from __future__ import annotations

from typing import Any

import numpy as np
import orjson
from fastapi.responses import Response


class FastJSONResponse(Response):
    media_type = "application/json"

    def render(self, content: Any) -> bytes:
        return orjson.dumps(content, option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_UTC_Z)


class GeoJSONResponse(FastJSONResponse):
    media_type = "application/geo+json"


def nullable_list(values: np.ndarray, decimals: int = 3) -> list[float | None]:
    """float array -> JSON list, NaN -> null."""
    arr = np.round(np.asarray(values, dtype=np.float64), decimals)
    return [None if v != v else v for v in arr.tolist()]
