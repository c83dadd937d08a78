"""The console's web server: one page, its assets (shipped in the package) and a JSON API.

aiohttp on its own thread and event loop, so the ROS side never waits for a browser. Bound to
loopback unless `check_bind` is told otherwise with a token; with a token every request must
carry it (the page keeps it from its URL). The Content-Security-Policy lets the page load and
call nothing but this server.
"""

from __future__ import annotations

import argparse
import asyncio
import hmac
import ipaddress
import threading
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from aiohttp import web

from exo_ros.console.requests import ASSISTANCE, MODES, RequestError
from exo_ros.console.service import RELEASE_STEPS, ConsoleService
from exo_ros.schema import ConfigError

STATIC = Path(__file__).with_name("static")
DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8080
TOKEN_HEADER = "X-Exo-Token"
CSP = ("default-src 'self'; img-src 'self' data:; style-src 'self'; script-src 'self'; "
       "connect-src 'self'; frame-ancestors 'none'; form-action 'none'")


def is_loopback(host: str) -> bool:
    """Whether `host` is a loopback address (or `localhost`)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_bind(host: str, allow_remote: bool, token: str) -> str:
    """The warning to print for a non-loopback bind, "" for loopback; ConfigError when a
    non-loopback host comes without ``--allow-remote`` or without a token.
    """
    if is_loopback(host):
        return ""
    if not allow_remote:
        raise ConfigError(f"--host {host}: not a loopback address; binding elsewhere needs "
                          "--allow-remote and --token (anyone on that network could press "
                          "Start)")
    if len(token) < 16:
        raise ConfigError(f"--host {host}: --allow-remote needs a --token of at least 16 "
                          "characters")
    return (f"exo_console: WARNING: serving on {host}, reachable from the network; every "
            "request must carry the token")


def _source(request: web.Request) -> str:
    return f"page at {request.remote or 'unknown'}"


def foreign_request(method: str, host: str, origin: str | None, content_type: str,
                    loopback_only: bool) -> str:
    """Why a request is not the page's own ("" when it is): another site's page in the same
    browser (a cross-origin POST, or one without a JSON body, which would skip the browser's
    preflight), or a name that is not this machine's (DNS rebinding) while serving loopback.
    """
    hostname = host.rsplit(":", 1)[0].strip("[]") if host else ""
    if loopback_only and not is_loopback(hostname):
        return f"Host {host!r} is not this machine"
    if method == "POST":
        if origin is not None and origin != f"http://{host}":
            return f"Origin {origin!r} is not this console"
        if content_type != "application/json":
            return "actions must be sent as application/json"
    return ""


def make_app(service: ConsoleService, token: str = "", loopback_only: bool = True
             ) -> web.Application:
    """The aiohttp application over `service` (`token`: required on every request if set;
    `loopback_only`: requests must name a loopback host).
    """

    @web.middleware
    async def guard(request: web.Request,
                    handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
                    ) -> web.StreamResponse:
        why = foreign_request(request.method, request.host, request.headers.get("Origin"),
                              request.content_type, loopback_only)
        if why:
            return web.json_response({"ok": False, "error": why}, status=403)
        if token:
            given = request.headers.get(TOKEN_HEADER) or request.query.get("token", "")
            if not hmac.compare_digest(given.encode(), token.encode()):
                return web.json_response({"error": "token missing or wrong"}, status=403)
        response = await handler(request)
        response.headers["Content-Security-Policy"] = CSP
        response.headers["Cache-Control"] = "no-store"
        return response

    def call(fn: Callable[[], Any]) -> Awaitable[Any]:
        # Actions block (a start builds nodes, a finish writes the report): off the loop.
        return asyncio.get_running_loop().run_in_executor(None, fn)

    async def action(fn: Callable[[], Any]) -> web.Response:
        try:
            return web.json_response({"ok": True, "message": await call(fn)})
        except (RequestError, ConfigError) as exc:
            return web.json_response({"ok": False, "error": str(exc)}, status=400)

    async def body_of(request: web.Request) -> Any:
        try:
            return await request.json()
        except ValueError:
            return None

    async def index(_: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / "index.html")

    async def state(_: web.Request) -> web.Response:
        return web.json_response(service.live.snapshot())

    async def config(_: web.Request) -> web.Response:
        patients = await call(service.patients)
        return web.json_response({
            "patients": [p.to_dict() for p in patients],
            "exercises": await call(service.exercises), "modes": list(MODES),
            "assistance": list(ASSISTANCE), "release_steps": list(RELEASE_STEPS)})

    async def start(request: web.Request) -> web.Response:
        body = await body_of(request)
        return await action(lambda: service.start(body, _source(request)))

    async def finish(request: web.Request) -> web.Response:
        return await action(lambda: service.finish(_source(request)))

    async def stop(request: web.Request) -> web.Response:
        service.stop(_source(request))  # at once, on the loop: nothing to wait for
        return web.json_response({"ok": True, "message": "STOP pressed"})

    async def release(request: web.Request) -> web.Response:
        return await action(lambda: service.release(_source(request)))

    async def reset(request: web.Request) -> web.Response:
        return await action(lambda: service.reset(_source(request)))

    async def report(_: web.Request) -> web.Response:
        return web.json_response({"report": await call(service.report)})

    async def progress(request: web.Request) -> web.Response:
        key = request.match_info["patient"]
        try:
            return web.json_response({"ok": True, **await call(lambda: service.progress(key))})
        except (RequestError, ConfigError) as exc:
            return web.json_response({"ok": False, "error": str(exc)}, status=400)

    async def report_file(request: web.Request) -> web.StreamResponse:
        rep = service.last_report
        name = request.match_info["name"]
        if rep is None or "/" in name or not name.endswith(".png"):
            raise web.HTTPNotFound()
        path = rep.parent / name
        if not path.is_file():
            raise web.HTTPNotFound()
        return web.FileResponse(path)

    async def progress_file(request: web.Request) -> web.StreamResponse:
        key = request.match_info["patient"]
        entry = next((p for p in await call(service.patients) if p.key == key), None)
        if entry is None or not entry.id:
            raise web.HTTPNotFound()
        path = service.patients_dir / "sessions" / entry.id / "progress" / "progress.png"
        if not path.is_file():
            raise web.HTTPNotFound()
        return web.FileResponse(path)

    app = web.Application(middlewares=[guard])
    app.router.add_get("/", index)
    app.router.add_static("/static/", STATIC, follow_symlinks=False)
    app.router.add_get("/api/state", state)
    app.router.add_get("/api/config", config)
    app.router.add_post("/api/session/start", start)
    app.router.add_post("/api/session/finish", finish)
    app.router.add_post("/api/stop", stop)
    app.router.add_post("/api/release", release)
    app.router.add_post("/api/reset", reset)
    app.router.add_get("/api/report", report)
    app.router.add_get("/api/report/{name}", report_file)
    app.router.add_get("/api/progress/{patient}", progress)
    app.router.add_get("/api/progress/{patient}/progress.png", progress_file)
    return app


class WebServer:
    """The app served on its own thread; `close` stops it (safe to call twice)."""

    def __init__(self, app: web.Application, host: str, port: int) -> None:
        self._loop = asyncio.new_event_loop()
        self._runner = web.AppRunner(app, access_log=None)
        self._started = threading.Event()
        self._error: BaseException | None = None
        self._closed = False
        self.host, self.port = host, port
        self._thread = threading.Thread(target=self._run, name="exo_console-web", daemon=True)
        self._thread.start()
        self._started.wait(10.0)
        if self._error is not None:
            raise ConfigError(f"cannot serve on {host}:{port}: {self._error}") from None

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._runner.setup())
            site = web.TCPSite(self._runner, self.host, self.port, reuse_address=True)
            self._loop.run_until_complete(site.start())
        except OSError as exc:
            self._error = exc
            self._started.set()
            return
        self._started.set()
        self._loop.run_forever()
        self._loop.run_until_complete(self._runner.cleanup())
        self._loop.close()

    @property
    def url(self) -> str:
        """Where the page is."""
        return f"http://{self.host}:{self.port}/"

    def close(self) -> None:
        """Stop serving (the page then shows the console as gone; the nodes carry on)."""
        if self._closed:
            return
        self._closed = True
        if self._error is None:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(5.0)


def add_console_arguments(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """The console's options (exo_console, and exo_sim --console)."""
    p.add_argument("--host", default=DEFAULT_HOST, help=f"address to serve on (default "
                   f"{DEFAULT_HOST}: this machine only)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port (default "
                   f"{DEFAULT_PORT})")
    p.add_argument("--patients", type=Path, help="patients directory: patient files, and "
                   "sessions/<id>/ for their sessions (default: ./patients, created with the "
                   "shipped examples)")
    p.add_argument("--allow-remote", action="store_true", help="allow a --host that is not "
                   "loopback (needs --token)")
    p.add_argument("--token", default="", help="with --allow-remote: every request must carry "
                   "it (open the page as http://HOST:PORT/?token=TOKEN)")
