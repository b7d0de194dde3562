"""The anchor of the read benchmarks: a plain FastAPI app that answers each recorded path with
the very bytes the roadgrade API answered it with (no database, no work), so that a ratio to it
is what the API's own work costs under the same uvicorn.

    ANCHOR_BODIES=out/load/anchor_bodies.json uvicorn --factory anchor_app:create_app
"""

from __future__ import annotations

import base64
import json
import os

from fastapi import FastAPI, Request, Response


def create_app() -> FastAPI:
    with open(os.environ["ANCHOR_BODIES"], encoding="utf-8") as f:
        recorded = json.load(f)
    bodies = {path: base64.b64decode(body) for path, body in recorded.items()}
    app = FastAPI()

    @app.get("/{rest:path}")
    async def answer(request: Request) -> Response:
        path = request.url.path + ("?" + request.url.query if request.url.query else "")
        body = bodies.get(path)
        if body is None:  # e.g. the readiness probe
            return Response(status_code=404)
        return Response(body, media_type="application/geo+json")

    return app
