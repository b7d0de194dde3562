"""The map page at `/`: the published grades drawn in the browser, without any external asset.

The page (app/api/static) is HTML, CSS and a JavaScript module written for this project on
MapLibre GL JS (BSD-3-Clause, vendored by `make map-assets`): the service's vector tiles drawn
with `/v1/style.json`, a profile panel, a bbox search and an operator view. It only calls this
service's own API, unless the operator set a basemap style (ROADGRADE_MAP_BASEMAP_STYLE_URL),
whose origin the Content-Security-Policy then allows too.
"""

from __future__ import annotations

from pathlib import Path
from urllib.parse import urlsplit

from fastapi import APIRouter
from fastapi.responses import FileResponse, HTMLResponse

from app.api.deps import SettingsDep
from app.api.errors import NotFoundError

STATIC_DIR = Path(__file__).resolve().parents[1] / "static"
_MEDIA_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".mjs": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".svg": "image/svg+xml",
    ".txt": "text/plain; charset=utf-8",
}


def content_security_policy(basemap_style_url: str | None) -> str:
    """The page may load nothing but itself (MapLibre's worker is a same-origin module, its
    images blobs); inline scripts and styles are not used. A configured basemap's origin may be
    fetched from (its style, tiles, glyphs and sprite)."""
    other = ""
    if basemap_style_url:
        parts = urlsplit(basemap_style_url)
        other = f" {parts.scheme}://{parts.netloc}"
    return (
        f"default-src 'self'; script-src 'self'; worker-src 'self'; style-src 'self'; "
        f"img-src 'self' data: blob:{other}; connect-src 'self'{other}; "
        "frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
    )


router = APIRouter(include_in_schema=False)


@router.get("/", response_class=HTMLResponse)
def map_page(settings: SettingsDep) -> FileResponse:
    csp = content_security_policy(settings.map.basemap_style_url)
    return FileResponse(
        STATIC_DIR / "index.html",
        media_type=_MEDIA_TYPES[".html"],
        headers={"Content-Security-Policy": csp, "Cache-Control": "no-cache"},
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
