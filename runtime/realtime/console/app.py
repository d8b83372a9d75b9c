"""The console's HTTP side: aiohttp, in the coordinator's own event loop.

    GET  /                 the page (static/, package data: no build step, no CDN)
    GET  /static/NAME      its script and style sheet
    GET  /api/state        the snapshot (console.snapshot), JSON
    GET  /api/events       the snapshot as Server-Sent Events, pushed when it changes (at
                           most every PUSH_EVERY_S) and a comment every KEEPALIVE_S
    POST /api/login        {"token", "name"} -> a session cookie and its CSRF token
    POST /api/logout
    POST /api/action       {"action", "id", "reason"?, "ack"?} with the session's cookie and
                           CSRF header, from the console's own origin

Every request gets an answer in one line: 200 done, 400 malformed, 401 not logged in, 403
not from here (origin, CSRF), 409 not now (the rules, or a replayed request id), 413 too
large, 415 not JSON, 503 no broker session or too many viewers. A browser that goes away
mid-run closes its event stream and nothing else.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections.abc import AsyncIterator
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from aiohttp import web

from idhil.runtime.campaign.campaign import CampaignError
from idhil.runtime.realtime.console import access, actions, rules
from idhil.runtime.realtime.console.address import ConsoleAddress
from idhil.runtime.realtime.console.snapshot import snapshot

if TYPE_CHECKING:
    from idhil.runtime.realtime.coordinator import Coordinator

log = logging.getLogger(__name__)

PUSH_EVERY_S = 0.2  # the page's refresh: 5 Hz, whatever the run's step rate
KEEPALIVE_S = 15.0
MAX_VIEWERS = 32  # event streams at once
MAX_BODY = 4096  # [bytes] of an action or login request
STATIC = {"console.js": "text/javascript", "console.css": "text/css"}
HEADERS = {
    "Content-Security-Policy": "default-src 'none'; script-src 'self'; style-src 'self'; "
                               "connect-src 'self'; img-src 'self'; frame-ancestors 'none'; "
                               "form-action 'none'; base-uri 'none'",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-store",
}


@dataclass
class Console:
    """What the handlers share: the coordinator, the runs in all, who may act, viewers."""

    coord: Coordinator
    total: int
    access: access.Access
    viewers: int = 0

    def state(self) -> dict[str, Any]:
        return snapshot(self.coord, self.total)


CONSOLE = web.AppKey("console", Console)


def answer(status: int, message: str, **extra: Any) -> web.Response:
    return web.json_response({"ok": status == 200, "message": message, **extra},
                             status=status, headers=HEADERS)


def _page(name: str) -> str:
    return resources.files("idhil.runtime.realtime.console").joinpath(
        "static", name).read_text(encoding="utf-8")


async def index(request: web.Request) -> web.Response:
    return web.Response(text=_page("console.html"), content_type="text/html",
                        headers=HEADERS)


async def static(request: web.Request) -> web.Response:
    name = request.match_info["name"]
    if name not in STATIC:
        raise web.HTTPNotFound(text=f"no such file: {name[:60]}")
    return web.Response(text=_page(name), content_type=STATIC[name], headers=HEADERS)


def _session(request: web.Request) -> access.Session | None:
    return request.app[CONSOLE].access.session(request.cookies.get(access.COOKIE))


async def state(request: web.Request) -> web.Response:
    c = request.app[CONSOLE]
    s = _session(request)
    body = c.state() | {"session": _session_info(s)}
    return web.json_response(body, headers=HEADERS)


def _session_info(s: access.Session | None) -> dict[str, Any] | None:
    return None if s is None else {"principal": s.principal, "csrf": s.csrf}


async def events(request: web.Request) -> web.StreamResponse:
    c = request.app[CONSOLE]
    if c.viewers >= MAX_VIEWERS:
        return answer(503, f"{MAX_VIEWERS} viewers already: close another console first")
    resp = web.StreamResponse(headers={**HEADERS, "Content-Type": "text/event-stream"})
    c.viewers += 1
    try:
        await resp.prepare(request)
        last, quiet = "", 0.0
        while True:
            data = json.dumps(c.state(), separators=(",", ":"))
            if data != last:
                await resp.write(f"data: {data}\n\n".encode())
                last, quiet = data, 0.0
            elif quiet >= KEEPALIVE_S:
                await resp.write(b": keep-alive\n\n")
                quiet = 0.0
            await asyncio.sleep(PUSH_EVERY_S)
            quiet += PUSH_EVERY_S
    except ConnectionError:
        pass  # the browser went away: its stream ends, nothing else changes
    finally:
        c.viewers -= 1
    return resp


async def _json_body(request: web.Request) -> dict[str, Any] | web.Response:
    if request.content_type != "application/json":
        return answer(415, "the body must be JSON (Content-Type: application/json)")
    if request.content_length is None or request.content_length > MAX_BODY:
        return answer(413, f"the body must say its length and be at most {MAX_BODY} bytes")
    raw = await request.read()
    try:
        body = json.loads(raw)
    except (ValueError, UnicodeDecodeError):
        return answer(400, "the body is not JSON")
    if not isinstance(body, dict):
        return answer(400, "the body must be a JSON object")
    return body


def _from_here(request: web.Request) -> bool:
    return access.same_origin(request.headers.get("Origin"), request.scheme, request.host)


async def login(request: web.Request) -> web.Response:
    if not _from_here(request):
        return answer(403, "not from this console's page (Origin)")
    body = await _json_body(request)
    if isinstance(body, web.Response):
        return body
    token, name = body.get("token"), body.get("name", "")
    if not isinstance(token, str) or not isinstance(name, str):
        return answer(400, "'token' and 'name' must be strings")
    c = request.app[CONSOLE]
    peer = request.remote or "?"
    s = c.access.login(token.strip(), access.clean_name(name), peer)
    if s is None:
        c.coord.operator.record("refused", f"?@{peer} (console)", request="login",
                                why="wrong token")
        return answer(403, "not the operator's token: the console stays read-only")
    c.coord.operator.record("login", s.principal)
    resp = answer(200, f"logged in as {s.principal}", session=_session_info(s))
    resp.set_cookie(access.COOKIE, s.id, httponly=True, samesite="Strict", path="/",
                    secure=request.scheme == "https")
    return resp


async def logout(request: web.Request) -> web.Response:
    if not _from_here(request):
        return answer(403, "not from this console's page (Origin)")
    request.app[CONSOLE].access.logout(request.cookies.get(access.COOKIE))
    resp = answer(200, "logged out: the console is read-only")
    resp.del_cookie(access.COOKIE, path="/")
    return resp


async def action(request: web.Request) -> web.Response:
    c = request.app[CONSOLE]
    if not _from_here(request):
        return answer(403, "not from this console's page (Origin): refused")
    s = _session(request)
    if s is None:
        return answer(401, "log in with the operator's token to act; this view is read-only")
    if not access.csrf_ok(s, request.headers.get(access.CSRF_HEADER)):
        return answer(403, f"missing or wrong {access.CSRF_HEADER}: reload the page")
    body = await _json_body(request)
    if isinstance(body, web.Response):
        return body
    what, rid = body.get("action"), body.get("id")
    if not isinstance(what, str) or what not in rules.ACTIONS:
        return answer(400, f"'action' must be one of {', '.join(rules.ACTIONS)}")
    if not isinstance(rid, str) or not 8 <= len(rid) <= 64:
        return answer(400, "'id' must be a string of 8 to 64 characters, new for each request")
    if not s.first_use(rid):
        c.coord.operator.record("refused", s.principal, request=what, why="replayed")
        return answer(409, f"request {rid[:64]} was already received: not done again")
    out = await actions.perform(c.coord, what, body, s.principal)
    return answer(out.status, out.message)


def make_app(coord: Coordinator, total: int, token: str) -> web.Application:
    app = web.Application(client_max_size=MAX_BODY)
    app[CONSOLE] = Console(coord, total, access.Access(token))
    app.router.add_get("/", index)
    app.router.add_get("/static/{name}", static)
    app.router.add_get("/api/state", state)
    app.router.add_get("/api/events", events)
    app.router.add_post("/api/login", login)
    app.router.add_post("/api/logout", logout)
    app.router.add_post("/api/action", action)
    return app


class ConsoleError(CampaignError):
    """The console cannot listen where asked (the command line exits 2, naming it)."""


@contextlib.asynccontextmanager
async def serve(app: web.Application, address: ConsoleAddress) -> AsyncIterator[str]:
    """Serve `app` on `address` while the block runs; yields the URL it answers on (the
    port the system chose when `address.port` is 0)."""
    runner = web.AppRunner(app, handle_signals=False, access_log=None, shutdown_timeout=1.0)
    await runner.setup()
    try:
        site = web.TCPSite(runner, address.host, address.port)
        try:
            await site.start()
        except OSError as exc:
            raise ConsoleError(f"the console cannot listen on {address.host}:{address.port}: "
                               f"{exc.strerror}") from None
        host, port = runner.addresses[0][:2]
        yield ConsoleAddress(host, port).url()
    finally:
        await runner.cleanup()


def token_for(coord: Coordinator) -> tuple[str, Path]:
    """The operator's token and where it is: realtime.console_token_file (`idhil secure
    init` writes operator/console.token), else one made in the campaign folder."""
    configured = coord.camp.cfg.realtime.console_token_file
    if configured:
        path = Path(configured).expanduser()
        return access.read_token(path), path
    path = coord.camp.root / "console.token"
    return access.write_token(path), path


@contextlib.asynccontextmanager
async def serve_coordinator(coord: Coordinator, total: int, address: ConsoleAddress
                            ) -> AsyncIterator[str]:
    """The console of `coord` (a campaign of `total` runs) on `address` while the block runs;
    yields its URL. The token's path is logged, never the token."""
    token, path = token_for(coord)
    async with serve(make_app(coord, total, token), address) as url:
        log.info("operator console on %s (actions need the token in %s)", url, path)
        yield url
