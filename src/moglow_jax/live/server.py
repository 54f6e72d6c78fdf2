"""The live page's server (Starlette on uvicorn): ``moglow-jax serve`` steps characters, ``moglow-jax view`` shows files.

Routes: ``/`` the page (``static/``: HTML, JavaScript and three.js, shipped in the package, nothing fetched from the
network), ``/api/info`` what is served, ``/api/motion`` the recorded motion (view), ``/ws`` one WebSocket per live
character, ``/recordings/<token>/<file>`` a character's last recording.

Each connection gets its own :class:`~.character.Character`. Its frames are made on a thread pool (the model's
step releases the interpreter while it runs) and sent at the run's frame rate; messages (:mod:`.messages`) are
checked on arrival, an error goes back on the socket and changes nothing, and the valid ones are applied between
frames. At most ``max_viewers`` characters run at once (the next connection is told so and closed); a session
from which nothing (not even the page's heartbeat) has come for ``idle_timeout_s`` is closed.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import os
import secrets
import shutil
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.dataset import STYLES
from ..synthesis.generate import DEFAULT_TEMPERATURE
from . import messages
from .character import Character, LiveError, LiveModel
from .recorded import motion_json
from .recording import write_recording

STATIC = Path(__file__).with_name("static")
#: How often the numbers on the page are refreshed (frames) and the path ahead is resent.
STATS_EVERY = 10
AHEAD_EVERY = 4
#: Messages waiting to be applied to one character (a flood beyond it is refused).
MAX_PENDING = 64
#: The largest WebSocket message the protocol layer takes; anything over messages.MAX_MESSAGE_BYTES and under this
#: gets an error on the socket, anything larger closes the connection (code 1009).
WS_MAX_BYTES = 4 * 1024 * 1024
#: The standard library's event loop, not uvloop, which has open reports of crashing the process (segmentation
#: faults, MagicStack/uvloop#706); at a few dozen connections the two loops serve alike.
LOOP = "asyncio"


@dataclass(frozen=True)
class ServerSettings:
    host: str = "127.0.0.1"
    port: int = 8765
    max_viewers: int = 16
    idle_timeout_s: float = 300.0
    seed: int = 0

    def __post_init__(self):
        if not 0 <= self.port <= 65535:
            raise ValueError(f"--port must be in 0-65535, got {self.port}")
        if self.max_viewers < 1:
            raise ValueError(f"--max-viewers must be at least 1, got {self.max_viewers}")
        if not self.idle_timeout_s > 0:
            raise ValueError(f"--idle-timeout must be > 0 seconds, got {self.idle_timeout_s}")


def frame_message(frame: dict, character: Character, stats: dict | None, ahead) -> str:
    out = {"type": "frame", "frame": frame["frame"], "positions": np.round(frame["positions"], 3).ravel().tolist(),
           "root": np.round(frame["root"], 4).tolist(), "planted": [bool(p) for p in frame["planted"]],
           "prints": frame["prints"], "step_ms": round(frame["step_ms"], 3), "following": character.steering.following}
    if stats is not None:
        out["stats"] = stats
    if ahead is not None:
        out["ahead"] = np.round(ahead, 3).tolist()
    return json.dumps(out)


class Session:
    """One connection's character, its pending messages and its frame loop."""

    def __init__(self, app_state, websocket, number: int):
        self.state, self.ws, self.number = app_state, websocket, number
        self.character = Character(app_state.model, seed=app_state.settings.seed + number)
        self.pending: list[messages.Message] = []
        self.send_lock = asyncio.Lock()
        self.token = secrets.token_urlsafe(12)
        self.recording_dir = Path(app_state.recordings) / self.token
        self.sent_at: list[float] = []
        self.exports: set[asyncio.Task] = set()  # recordings being written (a reference keeps each task alive)
        self.closed = False

    async def send(self, payload: dict | str) -> None:
        text = payload if isinstance(payload, str) else json.dumps(payload)
        async with self.send_lock:
            await self.ws.send_text(text)

    async def error(self, message: str) -> None:
        await self.send({"type": "error", "message": message})

    async def apply(self, msg: messages.Message) -> None:
        c, v = self.character, msg.values
        try:
            if msg.type == "steer":
                c.steering.steer(v["speed"], v["turn"])
            elif msg.type == "path":
                c.steering.follow(np.array(v["points"]), v["speed"])
            elif msg.type == "temperature":
                c.set_temperature(v["value"])
            elif msg.type == "style":
                c.set_style(v["request"])
            elif msg.type == "reset":
                if c.recording is not None:  # what was recorded before the reset is offered, not dropped
                    self.start_export(c.stop_recording())
                c.reset()
                await self.send({"type": "reset"})
            elif msg.type == "record":
                if v["on"]:
                    c.start_recording()
                    await self.send({"type": "recording", "state": "on"})
                else:
                    self.start_export(c.stop_recording())
        except (ValueError, LiveError) as e:
            await self.error(f"{msg.type}: {e}")

    def start_export(self, rec: dict | None, note: str | None = None) -> None:
        self.exports.add(task := asyncio.get_running_loop().create_task(self.export(rec, note)))
        task.add_done_callback(self.exports.discard)

    async def export(self, rec: dict | None, note: str | None = None) -> None:
        """Write a recording (BVH and samples.npz) on the pool and offer it to the page."""
        if rec is None:
            await self.send({"type": "recording", "state": "empty"})
            return
        loop = asyncio.get_running_loop()
        shutil.rmtree(self.recording_dir, ignore_errors=True)  # one recording kept per character
        try:
            files = await loop.run_in_executor(self.state.executor, write_recording, self.state.model, rec,
                                               self.recording_dir)
        except Exception as e:  # noqa: BLE001 - reported on the socket; the character goes on
            if not self.closed:
                await self.error(f"record: could not write the recording ({type(e).__name__}: {e})")
            return
        if self.closed:
            return
        url = f"/recordings/{self.token}/"
        await self.send({"type": "recording", "state": "ready", "frames": files["frames"], "note": note,
                         "npz": url + "samples.npz", "bvh": url + Path(files["bvh"]).name if "bvh" in files else None})

    async def frames(self) -> None:
        """Make and send frames at the run's rate until the connection closes; a character that fails is reported
        on its socket and closed, and the server goes on."""
        try:
            await self._frames()
        except asyncio.CancelledError:
            raise
        except Exception as e:  # noqa: BLE001 - whatever stops one character must not reach the others
            if not self.closed:
                with contextlib.suppress(Exception):
                    await self.error(f"the character stopped: {type(e).__name__}: {e}")
                    await self.ws.close(1011)

    async def _frames(self) -> None:
        loop = asyncio.get_running_loop()
        model, period = self.state.model, 1.0 / self.state.model.fps
        due = loop.time()
        while not self.closed:
            while self.pending:
                await self.apply(self.pending.pop(0))
            frame = await loop.run_in_executor(self.state.executor, self.character.advance)
            c = self.character
            if c.recording is not None and len(c.recording["world"]) >= c.max_record_frames:
                self.start_export(c.stop_recording(), f"the recording reached its limit of {c.max_record_frames} frames")
            n = frame["frame"]
            stats = None
            if n % STATS_EVERY == 1:
                now = time.monotonic()
                self.sent_at = [t for t in self.sent_at if now - t <= 2.0]
                stats = self.character.stats() | {"fps_sent": len(self.sent_at) / 2.0 if n > 2 * model.fps else None}
            ahead = self.character.steering.ahead() if n % AHEAD_EVERY == 1 else None
            await self.send(frame_message(frame, self.character, stats, ahead))
            self.sent_at.append(time.monotonic())
            due += period
            delay = due - loop.time()
            if delay < -1.0:  # more than a second behind: go on from now rather than send a burst
                due, delay = loop.time(), 0.0
            await asyncio.sleep(max(delay, 0.0))


class AppState:
    def __init__(self, model: LiveModel | None, motions: list[dict] | None, settings: ServerSettings):
        self.model, self.motions, self.settings = model, motions, settings
        self.sessions: dict[int, Session] = {}
        self.counter = itertools.count()
        self.executor = ThreadPoolExecutor(max_workers=max(2, os.cpu_count() or 2), thread_name_prefix="moglow-live")
        self.recordings = tempfile.mkdtemp(prefix="moglow-live-")

    def close(self) -> None:
        self.executor.shutdown(wait=False, cancel_futures=True)
        shutil.rmtree(self.recordings, ignore_errors=True)


def create_app(model: LiveModel | None = None, motions: list[dict] | None = None,
               settings: ServerSettings = ServerSettings()):
    """The Starlette app serving ``model`` live, or ``motions`` (:func:`.recorded.load_motions`) to view."""
    from starlette.applications import Starlette
    from starlette.responses import FileResponse, JSONResponse, PlainTextResponse, Response
    from starlette.routing import Mount, Route, WebSocketRoute
    from starlette.staticfiles import StaticFiles
    from starlette.websockets import WebSocketDisconnect

    if (model is None) == (motions is None):
        raise ValueError("create_app: give a live model or recorded motions, one of them")
    state = AppState(model, motions, settings)

    async def index(request):
        return FileResponse(STATIC / "index.html")

    async def info(request):
        if model is None:
            return JSONResponse({"mode": "view", "motions": [m["name"] for m in motions]})
        cfg = model.cfg
        styles = list(STYLES) if model.styled else None
        return JSONResponse({"mode": "live", "run": model.name or str(model.run.path), "fps": model.fps, "joints": model.joints,
                             "parents": model.parents, "styles": styles, "lookahead": cfg.model.lookahead,
                             "temperature": DEFAULT_TEMPERATURE, "sessions": len(state.sessions),
                             "max_viewers": settings.max_viewers})

    motion_payload = None if motions is None else json.dumps(
        {"motions": [motion_json(m, 1.2 * i) for i, m in enumerate(motions)]})

    async def motion(request):
        if motion_payload is None:
            return PlainTextResponse("this server steers a live character; recorded motion is served by `view`", 404)
        return Response(motion_payload, media_type="application/json")

    async def recording(request):
        token, name = request.path_params["token"], request.path_params["name"]
        folder = Path(state.recordings) / token
        path = folder / name
        if not (token.replace("-", "").replace("_", "").isalnum() and path.resolve().parent == folder.resolve()
                and path.is_file() and name.endswith((".bvh", ".npz"))):
            return PlainTextResponse(f"no recording {token}/{name}", 404)
        return FileResponse(path, filename=name)

    async def socket(ws):
        await ws.accept()
        if model is None:
            await ws.send_text(json.dumps({"type": "error", "message": "view serves recorded motion: no live character"}))
            await ws.close(1008)
            return
        if len(state.sessions) >= settings.max_viewers:
            await ws.send_text(json.dumps({"type": "error", "message": (
                f"the server is full: {settings.max_viewers} characters are live; try again later (the server's "
                f"--max-viewers sets how many)")}))
            await ws.close(1013)
            return
        number = next(state.counter)
        session = Session(state, ws, number)
        state.sessions[number] = session
        await session.send({"type": "hello", "session": number, "fps": model.fps, "joints": model.joints,
                            "parents": model.parents, "temperature": session.character.temperature,
                            "styled": model.styled, "idle_timeout_s": settings.idle_timeout_s})
        producer = asyncio.get_running_loop().create_task(session.frames())
        try:
            while True:
                try:
                    event = await asyncio.wait_for(ws.receive(), timeout=settings.idle_timeout_s)
                except TimeoutError:
                    await session.error(f"closed: nothing received for {settings.idle_timeout_s:g} s (idle)")
                    await ws.close(1000)
                    break
                if event["type"] == "websocket.disconnect":
                    break
                if producer.done():
                    break
                try:
                    msg = messages.parse(event.get("text") if event.get("text") is not None else event.get("bytes"))
                    if len(session.pending) >= MAX_PENDING:
                        raise messages.MessageError(f"too many messages: {MAX_PENDING} wait to be applied")
                except messages.MessageError as e:
                    await session.error(str(e))
                    continue
                if msg.type != "ping":
                    session.pending.append(msg)
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            session.closed = True
            producer.cancel()
            state.sessions.pop(number, None)
            shutil.rmtree(session.recording_dir, ignore_errors=True)

    routes = [Route("/", index), Route("/api/info", info), Route("/api/motion", motion),
              Route("/recordings/{token}/{name}", recording), WebSocketRoute("/ws", socket),
              Mount("/static", StaticFiles(directory=STATIC), name="static")]
    @contextlib.asynccontextmanager
    async def lifespan(app):
        yield
        state.close()

    app = Starlette(routes=routes, lifespan=lifespan)
    app.state.live = state
    return app


class BackgroundServer:
    """A server on a thread (tests, benchmarks): ``with BackgroundServer(app) as url: ...``."""

    def __init__(self, app, host: str = "127.0.0.1", port: int = 0):
        import uvicorn

        self.config = uvicorn.Config(app, host=host, port=port, log_level="warning", ws_max_size=WS_MAX_BYTES, loop=LOOP)
        self.server = uvicorn.Server(self.config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> str:
        self.thread.start()
        deadline = time.monotonic() + 30
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("the live server did not start")
            time.sleep(0.02)
        host, port = self.server.servers[0].sockets[0].getsockname()[:2]
        return f"http://{host}:{port}"

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)


def check_port(host: str, port: int) -> None:
    """A clear error, before anything is loaded, when ``host:port`` cannot be listened on."""
    import socket

    try:
        with socket.create_server((host, port)):
            pass
    except OSError as e:
        raise OSError(f"--host {host} --port {port}: cannot listen there ({e.strerror or e}); another server may "
                      f"hold the port: choose another with --port") from None


def serve(app, host: str, port: int) -> None:
    """Run ``app`` until interrupted (the address is printed by uvicorn's caller)."""
    import uvicorn

    uvicorn.run(app, host=host, port=port, log_level="warning", ws_max_size=WS_MAX_BYTES, loop=LOOP)
