"""Simulated viewers of a live server: ``clients`` WebSocket connections that steer and count what arrives.

Each client walks (``steer`` at 1.2 m/s), turning left and right every two seconds, for ``warmup_s`` and then
``seconds``; over the measured part it reports the frames per second it received, the largest gap between two
frames, and the model step times the server reported in its frames (``step_ms``). Used by the load test and by
``benchmarks/live_clients.py``.
"""

from __future__ import annotations

import asyncio
import json

import numpy as np


async def _client(url: str, seconds: float, warmup_s: float, index: int) -> dict:
    from websockets.asyncio.client import connect

    loop = asyncio.get_running_loop()
    async with connect(url, max_size=2**24, open_timeout=30) as ws:
        await ws.send(json.dumps({"type": "steer", "speed": 1.2, "turn": 0.0}))
        start = loop.time()
        measure_from, end = start + warmup_s, start + warmup_s + seconds
        arrivals, steps, errors, frames = [], [], [], 0
        while (now := loop.time()) < end:
            msg = json.loads(await asyncio.wait_for(ws.recv(), timeout=max(end - now, 0.01) + 5.0))
            if msg["type"] == "error":
                errors.append(msg["message"])
            if msg["type"] != "frame":
                continue
            frames += 1
            if frames % 40 == 0:
                turn = 0.6 if (frames // 40 + index) % 2 else -0.6
                await ws.send(json.dumps({"type": "steer", "speed": 1.2, "turn": turn}))
            t = loop.time()
            if t >= measure_from:
                arrivals.append(t)
                steps.append(msg["step_ms"])
    gaps = np.diff(arrivals) if len(arrivals) > 1 else np.zeros(1)
    return {"fps": (len(arrivals) - 1) / (arrivals[-1] - arrivals[0]) if len(arrivals) > 1 else 0.0,
            "max_gap_ms": float(1e3 * gaps.max()), "steps_ms": steps, "errors": errors}


async def _clients(url: str, clients: int, seconds: float, warmup_s: float) -> list[dict]:
    return await asyncio.gather(*[_client(url, seconds, warmup_s, i) for i in range(clients)])


def run_clients(http_url: str, clients: int, seconds: float = 8.0, warmup_s: float = 2.0,
                own_process: bool = False) -> dict:
    """``clients`` simultaneous viewers of the server at ``http_url`` (module doc): per client its frames per second
    and largest gap; over all, the model step's median and 99th percentile (ms).

    ``own_process``: the clients run in a child process, as browsers would, so that decoding their frames does not
    hold the interpreter lock of a server running in this process."""
    if own_process:
        import multiprocessing

        # "spawn": a fresh interpreter that imports this module (numpy, websockets), not a fork of one running JAX.
        with multiprocessing.get_context("spawn").Pool(1) as pool:
            return pool.apply(run_clients, (http_url, clients, seconds, warmup_s))
    url = http_url.replace("http://", "ws://").rstrip("/") + "/ws"
    results = asyncio.run(_clients(url, clients, seconds, warmup_s))
    steps = np.concatenate([r["steps_ms"] for r in results]) if results else np.zeros(0)
    return {"clients": clients, "seconds": seconds, "fps": [r["fps"] for r in results],
            "max_gap_ms": [r["max_gap_ms"] for r in results], "errors": [e for r in results for e in r["errors"]],
            "step_ms_median": float(np.median(steps)) if len(steps) else None,
            "step_ms_p99": float(np.percentile(steps, 99)) if len(steps) else None}
