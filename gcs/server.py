"""The web server of the ground station: FastAPI routes, the WebSocket feed and the pump task.

Routes (JSON unless said):

* ``GET /`` the page; ``/static/*`` its script and style.
* ``GET /api/state`` the fused state (drones, mission, events); ``GET /api/stats`` counters
  (bus drops, bytes and frames to browsers); ``GET /api/snapshot.png`` the map picture (PNG).
* ``POST /api/command`` ``{"command": "set_prompt"|"start"|"abort", "prompt": "..."}`` returns
  ``{"token", "summary", "expires_in_s"}``; nothing is sent yet.
  ``POST /api/command/confirm`` ``{"token": ...}`` sends it to every companion over the bus.
  A bad command or token is HTTP 400 with a one-line ``detail``.
* ``WS /ws``: first a ``hello`` JSON, then every 1/``update_hz`` s binary tile frames (changed
  tiles only, see :mod:`gcs.tiles`) and a ``state`` JSON. The page may send ``{"heat": true}``.

One asyncio task polls the bus, renders (in a worker thread) and pushes the frames.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import cv2
from fastapi import FastAPI, HTTPException, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel

from gcs.runtime import ClientView, CommandError, GcsRuntime

__all__ = ["create_app"]

log = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "static"


class CommandBody(BaseModel):
    """Body of POST /api/command."""

    command: str
    prompt: str = ""


class ConfirmBody(BaseModel):
    """Body of POST /api/command/confirm."""

    token: str


class _Hub:
    """The connected browsers and the pump that feeds them."""

    def __init__(self, runtime: GcsRuntime) -> None:
        self.rt = runtime
        self.clients: dict[WebSocket, ClientView] = {}
        self.lock = asyncio.Lock()  # runtime state is touched by the pump and the routes

    async def pump(self) -> None:
        period = 1.0 / self.rt.cfg.update_hz
        loop = asyncio.get_running_loop()
        while True:
            t0 = loop.time()
            try:
                async with self.lock:
                    self.rt.poll()
                    self.rt.heat_wanted = any(cv.heat for cv in self.clients.values())
                    await asyncio.to_thread(self.rt.render)
                    batches = [(ws, self.rt.frames_for(cv)) for ws, cv in list(self.clients.items())]
                for ws, frames in batches:
                    await self._send(ws, frames)
            except Exception:  # the loop must survive anything one tick does
                self.rt.stats["pump_errors"] += 1
                log.exception("ground-station tick failed")
            await asyncio.sleep(max(0.0, period - (loop.time() - t0)))

    async def _send(self, ws: WebSocket, frames: list[bytes | str]) -> None:
        try:
            for f in frames:
                if isinstance(f, bytes):
                    await ws.send_bytes(f)
                else:
                    await ws.send_text(f)
            self.rt.stats["ws_frames"] += 1
            self.rt.stats["ws_bytes"] += sum(
                len(f) if isinstance(f, bytes) else len(f.encode()) for f in frames
            )
        except Exception as err:  # a browser that went away
            log.info("dropping a browser connection: %s", err)
            self.clients.pop(ws, None)


def create_app(runtime: GcsRuntime) -> FastAPI:
    """The FastAPI application around ``runtime`` (the pump starts with the app's lifespan)."""
    hub = _Hub(runtime)

    @contextlib.asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        task = asyncio.create_task(hub.pump())
        try:
            yield
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    app = FastAPI(title="GoalSwarm ground station", lifespan=lifespan)
    app.state.hub = hub
    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.get("/")
    async def index() -> FileResponse:
        return FileResponse(STATIC / "index.html")

    @app.get("/api/state")
    async def api_state() -> dict[str, Any]:
        async with hub.lock:
            out = runtime.state.summary(runtime.clock(), with_trails=True)
            out["events"] = list(runtime.state.events)
            return out

    @app.get("/api/stats")
    async def api_stats() -> dict[str, Any]:
        bus_stats = getattr(runtime.bus, "stats", {})
        return {
            "gcs": dict(runtime.stats),
            "state": dict(runtime.state.stats),
            "bus": {k: int(v) for k, v in dict(bus_stats).items()},
            "clients": [
                {"frames": c.frames, "bytes": c.bytes_sent, "heat": c.heat} for c in hub.clients.values()
            ],
        }

    @app.get("/api/snapshot.png")
    async def api_snapshot(heat: bool = False) -> Response:
        img = runtime.snapshot_rgb(heat)
        ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        if not ok:
            raise HTTPException(500, "PNG encoding failed")
        return Response(buf.tobytes(), media_type="image/png")

    @app.post("/api/command")
    async def api_command(body: CommandBody) -> dict[str, Any]:
        try:
            async with hub.lock:
                return runtime.request_command(body.command, body.prompt)
        except CommandError as err:
            raise HTTPException(400, str(err)) from None

    @app.post("/api/command/confirm")
    async def api_confirm(body: ConfirmBody) -> dict[str, Any]:
        try:
            async with hub.lock:
                return runtime.confirm_command(body.token)
        except CommandError as err:
            raise HTTPException(400, str(err)) from None

    @app.exception_handler(ValueError)
    async def value_error(_: Any, err: ValueError) -> JSONResponse:
        return JSONResponse(
            {"detail": str(err).splitlines()[0] if str(err) else "bad request"}, status_code=400
        )

    @app.websocket("/ws")
    async def ws_feed(ws: WebSocket) -> None:
        await ws.accept()
        async with hub.lock:
            hub.clients[ws] = runtime.new_client()
        try:
            while True:
                event = await ws.receive()
                if event["type"] == "websocket.disconnect":
                    break
                try:
                    msg = json.loads(event.get("text") or "null")
                except ValueError:
                    msg = None
                view = hub.clients.get(ws)
                if not isinstance(msg, dict) or "heat" not in msg or view is None:
                    runtime.stats["bad_client_messages"] += 1
                    continue
                async with hub.lock:
                    runtime.set_heat(view, bool(msg["heat"]))
        except WebSocketDisconnect:
            pass
        finally:
            hub.clients.pop(ws, None)

    return app
