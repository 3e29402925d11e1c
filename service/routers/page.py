"""The demo web page: ``GET /`` serves service/static/index.html, ``GET /static/NAME`` its files.

Plain HTML + JS with no external resources, so the page works on an offline robot network; a
Content-Security-Policy of 'self' makes the browser enforce that. Include with
``app.include_router(page.router)``; open http://127.0.0.1:8000/ once the service runs.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from fastapi import APIRouter, HTTPException
from fastapi.responses import Response

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"
# Only these files are served: a fixed list cannot be walked out of with "../".
ASSET_TYPES = {
    "index.html": "text/html; charset=utf-8",
    "app.js": "text/javascript; charset=utf-8",
    "style.css": "text/css; charset=utf-8",
}
PAGE_HEADERS = {
    "Content-Security-Policy": (
        "default-src 'self'; img-src 'self' blob: data:; script-src 'self'; "
        "style-src 'self'; connect-src 'self'; frame-ancestors 'none'; base-uri 'none'"
    ),
    "X-Content-Type-Options": "nosniff",
    "Cache-Control": "no-cache",
}

router = APIRouter(tags=["page"])


@lru_cache(maxsize=len(ASSET_TYPES))
def _asset_bytes(name: str) -> bytes:
    return (STATIC_DIR / name).read_bytes()


def _asset_response(name: str) -> Response:
    return Response(_asset_bytes(name), media_type=ASSET_TYPES[name], headers=PAGE_HEADERS)


@router.get("/", include_in_schema=False)
def index_page() -> Response:
    """The demo page."""
    return _asset_response("index.html")


@router.get("/static/{name}", include_in_schema=False)
def static_asset(name: str) -> Response:
    """The page's script and style sheet."""
    if name not in ASSET_TYPES:
        raise HTTPException(status_code=404, detail=f"no static file {name!r}")
    return _asset_response(name)
