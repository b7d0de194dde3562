"""The map page at `/`: the published grades drawn in the browser, without any external asset.

The page (app/api/static) is plain HTML, CSS and JavaScript written for this project: a Web
Mercator view on a plain background, segments coloured by grade, a profile panel, a bbox
search and an operator view. It only calls this service's own API.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse, HTMLResponse

from app.api.errors import NotFoundError

STATIC_DIR = Path(__file__).resolve().parents[1] / "static"
_MEDIA_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".svg": "image/svg+xml",
    ".txt": "text/plain; charset=utf-8",
}
# The page may load nothing but itself; inline scripts and styles are not used either.
_CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
    "connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
)

router = APIRouter(include_in_schema=False)


@router.get("/", response_class=HTMLResponse)
def map_page() -> FileResponse:
    return FileResponse(
        STATIC_DIR / "index.html",
        media_type=_MEDIA_TYPES[".html"],
        headers={"Content-Security-Policy": _CSP, "Cache-Control": "no-cache"},
    )


@router.get("/static/{name}")
def static_file(name: str) -> FileResponse:
    """A file of the page; only the plain files of app/api/static, by exact name."""
    path = STATIC_DIR / name
    media = _MEDIA_TYPES.get(path.suffix)
    if media is None or "/" in name or name.startswith(".") or not path.is_file():
        raise NotFoundError(f"no static file {name!r}")
    return FileResponse(
        path,
        media_type=media,
        headers={"Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff"},
    )
