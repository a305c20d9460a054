"""The server's Starlette application: routes, tokens on every request, size limits, errors as one line.

Routes (every one needs a valid token, except ``/login``; a cookie from ``/login`` grants reading
only, so a page from elsewhere cannot make a browser push)::

    GET  /records                      the records table (filter, sort, pages)
    GET  /records/{id}                 one record: metadata, lineage, run, arrays drawn
    GET  /records/{id}/arrays/{name}   one array's image, a window of it (?y0&y1&x0&x1)
    GET  /records/{id}/bundle          the record and its ancestors as a bundle file
    GET  /records/{id}/lineage         its ancestry as a clickable SVG graph
    GET  /records/{id}/page            a report record's stored page (in a sandbox of its own)
    GET  /records/{id}/package         a handoff record's package (files and manifest) as a zip
    GET  /records/{id}/package/manifest.json   its manifest
    GET  /colourbar.png                the colour map
    GET  /api/access                   {"access": "read" | "write" | null, "max_push_bytes": N}
    POST /api/missing    {"ids": [...]}            -> {"missing": [...]}
    POST /api/closure    {"refs": [...]}           -> {"ids": [...], "units": [[...], ...], "refs": [...]}
                         (ancestors first; the ids cut into the pieces that travel as one bundle each;
                         each id's kind:name@version)
    POST /api/bundle     {"refs": [...], "have": [...]} -> bundle of what the caller lacks
                         {"only": [...]}           -> bundle of exactly these records
    POST /api/bundles    a bundle file (write)     -> {"imported": [...], "already_present": [...]}

Path parameters are checked against the catalog (an id must be 64 hex digits and a record the
catalog lists; an array name must be one the record declares); no part of a URL is ever joined
into a file path.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import socket
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlencode

from jinja2 import Environment, PackageLoader, select_autoescape
from starlette.applications import Starlette
from starlette.background import BackgroundTask
from starlette.concurrency import run_in_threadpool
from starlette.requests import ClientDisconnect, Request
from starlette.responses import FileResponse, HTMLResponse, JSONResponse, RedirectResponse, Response
from starlette.routing import Route
from starlette.types import ASGIApp, Receive, Scope, Send

from labflow.errors import InputError, IntegrityError, LabflowError, NotFoundError, StoreError, reason
from labflow.server import images, lineage, listing, packages, tokens, transfer, views
from labflow.store.bundle import export_bundle, import_bundle
from labflow.store.record import Record
from labflow.store.store import Store

GiB = 1 << 30
SERVER_LOCK = "server.lock"
COOKIE = "labflow_token"
_ID = re.compile(r"^[0-9a-f]{64}$")
_BEARER = re.compile(r"^Bearer ([0-9a-f]{64})$")


@dataclass(frozen=True)
class Settings:
    """How a server runs.

    Attributes
    ----------
    root
        The store folder.
    public_read
        Let requests without a token read (never write).
    max_push_bytes
        Largest bundle a push may send, bytes.
    max_request_bytes
        Largest body of any other request, bytes.
    """

    root: Path
    public_read: bool = False
    max_push_bytes: int = 4 * GiB
    max_request_bytes: int = 16 << 20


class Refused(Exception):
    """A request refused with an HTTP status and a one-line reason."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


_STATUS = {NotFoundError: 404, StoreError: 503, IntegrityError: 500}


def _error_response(request: Request, status: int, message: str) -> Response:
    """The refusal as JSON (``/api/``) or a page. A refused request with a body closes its connection
    after the reply: the server reads no more of a body it will not take (a 2 GB upload over the
    limit is cut off at once, not read to its end and thrown away)."""
    headers = {"WWW-Authenticate": "Bearer"} if status == 401 else {}
    if status == 413 or request.method == "POST":
        headers["Connection"] = "close"
    if request.url.path.startswith("/api/"):
        return JSONResponse({"error": message}, status, headers=headers)
    page = _templates().get_template("error.html").render(status=status, message=message)
    return HTMLResponse(page, status, headers=headers)


async def _on_refused(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, Refused)
    return _error_response(request, exc.status, str(exc))


async def _on_labflow_error(request: Request, exc: Exception) -> Response:
    status = next((s for cls, s in _STATUS.items() if isinstance(exc, cls)), 400)
    return _error_response(request, status, str(exc))


class Access:
    """ASGI middleware: the access (``read`` / ``write``) of each request's token, or a refusal.

    A request gets 401 without a valid token (unless the server reads publicly), and 413 when the
    length it declares exceeds the limit of its route, before its body is read. The token file is
    checked on every request, so a revoked token is refused from the next one on.
    """

    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app, self.settings = app, settings
        self.tokens = tokens.TokenFile(settings.root)

    def _access(self, request: Request) -> str | None:
        header = request.headers.get("authorization")
        try:
            known = self.tokens.current()
        except StoreError as e:
            raise Refused(503, str(e)) from None
        if header is not None:
            m = _BEARER.match(header)
            token = tokens.match(known, m.group(1)) if m else None
            if token is None:
                raise Refused(401, "the token is not valid (mistyped or revoked); ask the store's "
                                   "keeper for a token (`labflow serve token create`)")
            return token.access
        cookie = request.cookies.get(COOKIE)
        if cookie is not None:
            token = tokens.match(known, cookie)
            if token is None:
                raise Refused(401, "the token of this browser is not valid (revoked?); "
                                   "log in again at /login")
            return "read"
        if self.settings.public_read:
            return None
        raise Refused(401, "a token is needed: send `Authorization: Bearer <token>`, or log in at /login")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        request = Request(scope)
        try:
            access = None if scope["path"] == "/login" else self._access(request)
            limit = self.settings.max_push_bytes if scope["path"] == "/api/bundles" \
                else self.settings.max_request_bytes
            declared = request.headers.get("content-length")
            if declared is not None and (not declared.isdigit() or int(declared) > limit):
                raise Refused(413, f"the request declares {declared[:20]} bytes; the limit here is "
                                   f"{limit} bytes (nothing was read)")
        except Refused as e:
            await _error_response(request, e.status, str(e))(scope, receive, send)
            return
        scope.setdefault("state", {})["access"] = access
        await self.app(scope, receive, send)


def _require_write(request: Request) -> None:
    access = request.state.access
    if access is None:
        raise Refused(401, "pushing needs a write token (`labflow serve token create --write`)")
    if access != "write":
        raise Refused(403, "this token may only read; pushing needs a write token "
                           "(`labflow serve token create --write`)")


def _templates() -> Environment:
    env = getattr(_templates, "env", None)
    if env is None:
        env = Environment(loader=PackageLoader("labflow.server", "templates"),
                          autoescape=select_autoescape(["html"]))
        env.filters.update(si_length=images.si_length, size_text=views.size_text,
                           num=lambda v: f"{v:.4g}")
        _templates.env = env  # type: ignore[attr-defined]
    return env


def _html(template: str, **context: Any) -> HTMLResponse:
    return HTMLResponse(_templates().get_template(template).render(**context))


async def _body(request: Request, limit: int) -> bytes:
    chunks, n = [], 0
    async for chunk in request.stream():
        n += len(chunk)
        if n > limit:
            raise Refused(413, f"the request's body exceeds the limit of {limit} bytes")
        chunks.append(chunk)
    return b"".join(chunks)


async def _json(request: Request, limit: int) -> dict[str, Any]:
    try:
        data = json.loads(await _body(request, limit))
    except (ValueError, UnicodeDecodeError):
        raise InputError("the request's body is not JSON") from None
    if not isinstance(data, dict):
        raise InputError("the request's body must be a JSON object")
    return data


def create_app(settings: Settings) -> Starlette:
    """The server of the store ``settings.root`` (opened now: a missing or damaged store fails here)."""
    store = Store.open(settings.root)

    def record(rid: str) -> Record:
        if not _ID.match(rid):
            raise NotFoundError("no such record: a record's address is its full id (64 hex digits)")
        found = store.catalog.query("id=?", (rid,))
        if not found:
            raise NotFoundError(f"no record {rid[:12]} in this store")
        return store.get(rid)

    def array_name(rec: Record, name: str) -> str:
        if name not in rec.arrays:
            raise NotFoundError(f"{rec.ref} has no array of that name "
                                f"(it has: {', '.join(rec.arrays) or 'none'})")
        return name

    def window(request: Request) -> tuple[int, int, int, int] | None:
        keys = ("y0", "y1", "x0", "x1")
        if not any(k in request.query_params for k in keys):
            return None
        try:
            y0, y1, x0, x1 = (int(request.query_params[k]) for k in keys)
        except (KeyError, ValueError):
            raise InputError("a window needs all of y0, y1, x0, x1 as whole numbers of samples") from None
        return y0, y1, x0, x1

    async def home(request: Request) -> Response:
        return RedirectResponse("/records", 303)

    async def records(request: Request) -> Response:
        query = listing.Query.from_params(request.query_params)
        found = await run_in_threadpool(listing.page, store, query)
        params = {k: v for k, v in request.query_params.items() if k != "page"}

        def link(**change: Any) -> str:
            return "/records?" + urlencode({**params, **{k: str(v) for k, v in change.items()}})

        return _html("records.html", query=query, page=found, link=link, sorts=listing.SORTS,
                     sizes=listing.PAGE_SIZES, root=str(store.root))

    async def one_record(request: Request) -> Response:
        rec = record(request.path_params["rid"])
        context = await run_in_threadpool(views.record_context, store, rec)
        return _html("record.html", **context)

    async def one_array(request: Request) -> Response:
        rec = record(request.path_params["rid"])
        name = array_name(rec, request.path_params["name"])
        if views.shown(rec.arrays[name]) != "image":
            raise NotFoundError(f"array {name} of {rec.ref} is not an image (fewer than two axes)")
        img = await run_in_threadpool(views.image, rec, name, window(request), images.MAX_SIDE)
        y0, y1, x0, x1 = img.window
        h, w = rec.arrays[name].shape[-2:]
        my, mx = (y0 + y1) // 2, (x0 + x1) // 2

        def at(a: int, b: int, c: int, d: int) -> str:
            return f"?{urlencode({'y0': a, 'y1': b, 'x0': c, 'x1': d})}"

        zoom = {"top left": at(y0, my, x0, mx), "top right": at(y0, my, mx, x1),
                "bottom left": at(my, y1, x0, mx), "bottom right": at(my, y1, mx, x1)}
        dy, dx = max(1, y1 - y0), max(1, x1 - x0)
        out = at(max(0, my - dy), min(h, my + dy), max(0, mx - dx), min(w, mx + dx))
        return _html("array.html", rec=rec, name=name, img=img, zoom=zoom, zoom_out=out)

    async def lineage_page(request: Request) -> Response:
        rec = record(request.path_params["rid"])
        graph = await run_in_threadpool(lineage.ancestry, store, rec.id)
        return _html("lineage.html", rec=rec, graph=graph, box_w=lineage.BOX_W, box_h=lineage.BOX_H)

    async def colourbar(request: Request) -> Response:
        return Response(images.colour_bar(), media_type="image/png",
                        headers={"Cache-Control": "max-age=86400"})

    async def send_bundle(refs: list[str], have: set[str], filename: str) -> Response:
        path = store.scratch_path()
        try:
            ids = await run_in_threadpool(export_bundle, store, refs, path, True, False, have)
        except BaseException:
            path.unlink(missing_ok=True)
            raise
        return FileResponse(path, media_type="application/x-hdf5", filename=filename,
                            headers={"X-Labflow-Records": str(len(ids))},
                            background=BackgroundTask(path.unlink, missing_ok=True))

    async def record_bundle(request: Request) -> Response:
        rec = record(request.path_params["rid"])
        return await send_bundle([rec.id], set(), f"{rec.kind}-{rec.name}-v{rec.version}.h5")

    async def report_page(request: Request) -> Response:
        rec = record(request.path_params["rid"])
        page = await run_in_threadpool(packages.report_page, rec)
        return Response(page, media_type="text/html; charset=utf-8",
                        headers={"Content-Security-Policy": packages.REPORT_POLICY})

    async def package(request: Request) -> Response:
        rec = record(request.path_params["rid"])
        path = store.scratch_path()
        try:
            name = await run_in_threadpool(packages.package_zip, rec, path)
        except BaseException:
            path.unlink(missing_ok=True)
            raise
        return FileResponse(path, media_type="application/zip", filename=name,
                            background=BackgroundTask(path.unlink, missing_ok=True))

    async def package_manifest(request: Request) -> Response:
        rec = record(request.path_params["rid"])
        return Response(await run_in_threadpool(packages.manifest, rec), media_type="application/json")

    async def api_access(request: Request) -> Response:
        return JSONResponse({"access": request.state.access, "max_push_bytes": settings.max_push_bytes})

    async def api_missing(request: Request) -> Response:
        body = await _json(request, settings.max_request_bytes)
        ids = transfer.id_list(body.get("ids"), "ids")
        return JSONResponse({"missing": await run_in_threadpool(transfer.missing, store, ids)})

    async def api_closure(request: Request) -> Response:
        body = await _json(request, settings.max_request_bytes)
        refs = transfer.ref_list(body.get("refs"), "refs")

        def closure() -> dict[str, Any]:
            ids = transfer.closure(store, refs)
            return {"ids": ids, "units": transfer.units(store, ids), "refs": [store.get(i).ref for i in ids]}

        return JSONResponse(await run_in_threadpool(closure))

    async def api_bundle(request: Request) -> Response:
        body = await _json(request, settings.max_request_bytes)
        if "only" in body:
            only = transfer.id_list(body["only"], "only")
            have = await run_in_threadpool(transfer.outside_parents, store, only)
            return await send_bundle(only, have, "bundle.h5")
        refs = transfer.ref_list(body.get("refs"), "refs")
        have = set(transfer.id_list(body.get("have", []), "have"))
        return await send_bundle(refs, have, "bundle.h5")

    async def api_push(request: Request) -> Response:
        _require_write(request)
        path = store.scratch_path()
        try:
            n = 0
            try:
                with open(path, "wb") as f:
                    async for chunk in request.stream():
                        n += len(chunk)
                        if n > settings.max_push_bytes:
                            raise Refused(413, f"the bundle exceeds the push limit of "
                                               f"{settings.max_push_bytes} bytes; nothing was imported")
                        f.write(chunk)
            except OSError as e:
                raise StoreError(f"cannot receive the bundle in {store.tmp_dir}: {reason(e)}; "
                                 f"nothing was imported") from e
            if n == 0:
                raise InputError("the push sent no bundle (empty body); nothing was imported")
            imported, present = await run_in_threadpool(import_bundle, store, path)
        except ClientDisconnect:
            raise Refused(400, "the client went away before the bundle was whole; nothing was imported") \
                from None
        finally:
            path.unlink(missing_ok=True)
        return JSONResponse({"imported": imported, "already_present": present})

    async def login(request: Request) -> Response:
        if request.method == "GET":
            return _html("login.html", message="")
        form = parse_qs((await _body(request, 4096)).decode("ascii", "replace"))
        secret = (form.get("token") or [""])[0].strip()
        if tokens.match(tokens.TokenFile(settings.root).current(), secret) is None:
            return HTMLResponse(_templates().get_template("login.html").render(
                message="that token is not valid"), 401)
        response = RedirectResponse("/records", 303)
        response.set_cookie(COOKIE, secret, httponly=True, samesite="strict")
        return response

    routes = [
        Route("/", home),
        Route("/login", login, methods=["GET", "POST"]),
        Route("/records", records),
        Route("/records/{rid}", one_record),
        Route("/records/{rid}/arrays/{name}", one_array),
        Route("/records/{rid}/bundle", record_bundle),
        Route("/records/{rid}/lineage", lineage_page),
        Route("/records/{rid}/page", report_page),
        Route("/records/{rid}/package", package),
        Route("/records/{rid}/package/manifest.json", package_manifest),
        Route("/colourbar.png", colourbar),
        Route("/api/access", api_access),
        Route("/api/missing", api_missing, methods=["POST"]),
        Route("/api/closure", api_closure, methods=["POST"]),
        Route("/api/bundle", api_bundle, methods=["POST"]),
        Route("/api/bundles", api_push, methods=["POST"]),
    ]
    app = Starlette(routes=routes, exception_handlers={Refused: _on_refused, LabflowError: _on_labflow_error})
    app.add_middleware(Access, settings=settings)
    return app


def serve_forever(settings: Settings, host: str, port: int, announce: Callable[[str], None]) -> None:
    """Serve until interrupted, holding ``server.lock`` in the store so that one server serves it.

    ``announce(url)`` is called once the address is bound (port 0 picks a free port).

    Raises
    ------
    StoreError
        When another server holds the store, or the address cannot be listened on.
    """
    import uvicorn

    web = create_app(settings)
    fd = os.open(settings.root / SERVER_LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
            raise StoreError(f"store {settings.root} is served already ({holder}); one server serves a "
                             f"store: stop that one first, or push to it") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"labflow serve, pid {os.getpid()} on {socket.gethostname()}".encode(), 0)
        sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
            sock.listen(2048)  # connections wait in the backlog from now on, until uvicorn takes them
        except OSError as e:
            sock.close()
            raise StoreError(f"cannot listen on {host}:{port}: {reason(e)}; choose another --port "
                             f"or --host") from None
        announce(f"http://{host}:{sock.getsockname()[1]}/")
        server = uvicorn.Server(uvicorn.Config(web, log_level="warning"))
        with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C: uvicorn finishes what it serves, then here
            server.run(sockets=[sock])
    finally:
        os.close(fd)
