"""The live page's messages to the server, checked before anything acts on them.

Each message is one JSON object (text, at most :data:`MAX_MESSAGE_BYTES`) with a ``type``:

=============  =====================================================================================
``steer``      ``speed`` (m/s, 0-4) and ``turn`` (rad/s, -3-3; positive turns the character to its left)
``path``       ``points``: ``[[x, z], ...]`` on the ground (metres, 1-2000 of them); ``speed`` (m/s, > 0)
``temperature````value`` in [0, 2]
``style``      ``request``: a style or a mixture, ``elderly=0.5,youthful=0.5`` (style-conditioned runs)
``reset``      back to the start
``record``     ``on``: true starts a recording, false ends it and offers it as BVH and ``samples.npz`` (so do a
               reset and the recording's limit, 10 minutes of frames)
``ping``       keeps an idle page's session open
=============  =====================================================================================

A message that is not one of these, malformed, oversized or holding a non-finite number is refused with a
:class:`MessageError` naming what is wrong; it changes nothing.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

from .steering import MAX_PATH_POINTS, MAX_SPEED_MS, MAX_TURN_RAD_S

MAX_MESSAGE_BYTES = 64 * 1024
MAX_TEMPERATURE = 2.0
FIELDS = {"steer": {"speed", "turn"}, "path": {"points", "speed"}, "temperature": {"value"}, "style": {"request"},
          "reset": set(), "record": {"on"}, "ping": set()}


class MessageError(ValueError):
    """A message the server refuses (sent back to the page as ``{"type": "error", "message": ...}``)."""


@dataclass(frozen=True)
class Message:
    type: str
    values: dict


def _refuse_constant(name: str):
    raise MessageError(f"{name} is not a number the server accepts (finite numbers only)")


def _number(d: dict, key: str, low: float, high: float, kind: str) -> float:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise MessageError(f"{kind}: {key!r} must be a number, got {json.dumps(v)}")
    v = float(v)
    if not math.isfinite(v) or not low <= v <= high:
        raise MessageError(f"{kind}: {key!r} must be a finite number in [{low:g}, {high:g}], got {v}")
    return v


def parse(text) -> Message:
    """One message from the page (module doc), or :class:`MessageError`."""
    if not isinstance(text, str):
        raise MessageError("messages must be JSON text, not binary")
    if len(text.encode("utf-8", "replace")) > MAX_MESSAGE_BYTES:
        raise MessageError(f"message too large: {len(text)} characters, at most {MAX_MESSAGE_BYTES} bytes")
    try:
        d = json.loads(text, parse_constant=_refuse_constant)
    except json.JSONDecodeError as e:
        raise MessageError(f"not valid JSON ({e.msg} at character {e.pos})") from None
    except RecursionError:
        raise MessageError("not valid JSON (nested too deeply)") from None
    if not isinstance(d, dict) or not isinstance(d.get("type"), str):
        raise MessageError('a message must be a JSON object with a "type"')
    kind = d["type"]
    if kind not in FIELDS:
        raise MessageError(f"unknown message type {kind!r}; expected one of {sorted(FIELDS)}")
    extra = set(d) - FIELDS[kind] - {"type"}
    if extra:
        raise MessageError(f"{kind}: unexpected fields {sorted(extra)}; it takes {sorted(FIELDS[kind]) or 'none'}")
    if kind == "steer":
        values = {"speed": _number(d, "speed", 0.0, MAX_SPEED_MS, kind),
                  "turn": _number(d, "turn", -MAX_TURN_RAD_S, MAX_TURN_RAD_S, kind)}
    elif kind == "path":
        points = d.get("points")
        if not isinstance(points, list) or not 1 <= len(points) <= MAX_PATH_POINTS:
            raise MessageError(f"path: 'points' must be a list of 1 to {MAX_PATH_POINTS} [x, z] pairs")
        checked = []
        for i, p in enumerate(points):
            if not isinstance(p, list) or len(p) != 2:
                raise MessageError(f"path: point {i} must be [x, z], got {json.dumps(p)[:40]}")
            checked.append([_number({"x": p[0]}, "x", -1e4, 1e4, f"path point {i}"),
                            _number({"z": p[1]}, "z", -1e4, 1e4, f"path point {i}")])
        values = {"points": checked, "speed": _number(d, "speed", 1e-3, MAX_SPEED_MS, kind)}
    elif kind == "temperature":
        values = {"value": _number(d, "value", 0.0, MAX_TEMPERATURE, kind)}
    elif kind == "style":
        if not isinstance(d.get("request"), str) or not 0 < len(d["request"]) <= 400:
            raise MessageError("style: 'request' must be a style name or a mixture like 'elderly=0.5,youthful=0.5'")
        values = {"request": d["request"]}
    elif kind == "record":
        if not isinstance(d.get("on"), bool):
            raise MessageError("record: 'on' must be true or false")
        values = {"on": d["on"]}
    else:
        values = {}
    return Message(kind, values)
