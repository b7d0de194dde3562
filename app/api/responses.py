"""JSON rendering with orjson (profiles are long float arrays)."""

from __future__ import annotations

from typing import Any

import orjson
from fastapi.responses import Response


class FastJSONResponse(Response):
    media_type = "application/json"

    def render(self, content: Any) -> bytes:
        return orjson.dumps(content, option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_UTC_Z)


class GeoJSONResponse(FastJSONResponse):
    media_type = "application/geo+json"
