"""BVH motion files: a reader for the whole format, a writer, and forward kinematics.

Conventions: a joint's position channels, where present, *replace* the matching components of its
OFFSET (the shared Bandai-Namco files carry the global trajectory in the position channels of ``Hips``
and repeat the offsets in every other joint's position channels). Rotation channels are Euler angles in
degrees applied in the order listed (``Zrotation Xrotation Yrotation`` gives ``R = Rz @ Rx @ Ry``).
Units are whatever the file uses (centimetres for the shared data). ``.gz`` files are read transparently.

Malformed input raises :class:`BVHError` naming the file and line; a read either returns the whole
motion or raises, never a partial result.
"""

from __future__ import annotations

import gzip
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")


class BVHError(ValueError):
    """A malformed BVH file; the message starts with ``file:line:``."""


@dataclass(frozen=True)
class Joint:
    name: str
    parent: int  # index into BVH.joints, -1 for the root
    offset: tuple[float, float, float]
    channels: tuple[str, ...]
    end_site: bool = False


@dataclass
class BVH:
    """A parsed file: ``joints`` in file order (End Sites included, with ``end_site=True``), the
    ``frame_time`` in seconds and ``motion`` of shape ``(frames, total_channels)`` in channel order."""

    joints: list[Joint]
    frame_time: float
    motion: np.ndarray
    source: str = field(default="<memory>", compare=False)

    @property
    def num_frames(self) -> int:
        return self.motion.shape[0]

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def names(self) -> list[str]:
        return [j.name for j in self.joints]

    def channel_offsets(self) -> list[int]:
        """Column of each joint's first channel in ``motion``."""
        out, col = [], 0
        for j in self.joints:
            out.append(col)
            col += len(j.channels)
        return out


# ---------------------------------------------------------------------------------------------- read


def _open_text(path: Path) -> str:
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise BVHError(f"{path}:1: cannot read the file ({e.strerror or e})") from None
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError, zlib.error) as e:
            raise BVHError(f"{path}:1: corrupt gzip data ({e})") from None
    try:
        return raw.decode("utf-8-sig")  # a UTF-8 byte-order mark is dropped
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def read_bvh(path) -> BVH:
    """Read a ``.bvh`` or ``.bvh.gz`` file."""
    path = Path(path)
    return parse_bvh(_open_text(path), str(path))


def _parse_hierarchy(root_name: str, root_line: int, next_tokens, number, fail, joints: list) -> None:
    """ROOT's block and every block inside it, into ``joints`` in file order, with an explicit stack (any depth)."""
    # One stack entry per open block: [kind, name, index, first line, offset, channels].
    stack = []

    def open_block(kind, name, parent, line):
        toks, ln = next_tokens()
        if toks != ["{"]:
            fail(ln, f"expected '{{' after {kind} {name}, got {' '.join(toks)!r}")
        joints.append(None)  # placeholder, filled when the block closes
        stack.append([kind, name, len(joints) - 1, line, None, None, parent])

    open_block("ROOT", root_name, -1, root_line)
    while stack:
        top = stack[-1]
        kind, name = top[0], top[1]
        toks, ln = next_tokens()
        head = toks[0]
        if head == "OFFSET":
            if len(toks) != 4:
                fail(ln, f"OFFSET needs 3 numbers, got {len(toks) - 1}")
            offset = tuple(number(t, ln, "OFFSET") for t in toks[1:])
            if top[4] is not None and top[4] != offset:
                fail(ln, f"{kind} {name} has a second, different OFFSET")
            top[4] = offset
        elif head == "CHANNELS":
            if kind == "End":
                fail(ln, "an End Site has no CHANNELS")
            if len(toks) < 2:
                fail(ln, "CHANNELS needs a count")
            try:
                n = int(toks[1])
            except ValueError:
                fail(ln, f"CHANNELS count {toks[1]!r} is not an integer")
            names = tuple(toks[2:])
            if len(names) != n:
                fail(ln, f"CHANNELS says {n} but lists {len(names)}")
            for c in names:
                if c not in CHANNEL_NAMES:
                    fail(ln, f"unknown channel {c!r} (expected one of {', '.join(CHANNEL_NAMES)})")
            if len(set(names)) != len(names):
                fail(ln, "repeated channel name")
            if top[5] is not None and top[5] != names:
                fail(ln, f"{kind} {name} has a second, different CHANNELS line")
            top[5] = names
        elif head == "JOINT":
            if kind == "End":
                fail(ln, "an End Site cannot have children")
            if len(toks) < 2:
                fail(ln, "JOINT needs a name")
            open_block("JOINT", " ".join(toks[1:]), top[2], ln)
        elif head == "End":
            if kind == "End":
                fail(ln, "nested End Site")
            open_block("End", f"{name}_End", top[2], ln)
        elif head == "}":
            kind, name, index, line, offset, channels, parent = stack.pop()
            if offset is None:
                fail(line, f"{kind} {name} has no OFFSET")
            joints[index] = Joint(name, parent, offset, channels or (), end_site=(kind == "End"))
        else:
            fail(ln, f"unexpected {head!r} in {kind} {name}")


def _name_end_sites(joints: list) -> None:
    """End Sites are called ``<parent>_End``; where a real joint already has that name, a suffix keeps it unique."""
    taken = {j.name for j in joints if not j.end_site}
    for i, j in enumerate(joints):
        if j.end_site:
            name, k = j.name, 2
            while name in taken:
                name, k = f"{j.name}{k}", k + 1
            taken.add(name)
            joints[i] = Joint(name, j.parent, j.offset, j.channels, True)


def parse_bvh(text: str, source: str = "<string>") -> BVH:
    # Only newlines end a line: str.splitlines() would also split at a form feed or other control characters
    # that may sit inside a row (they are whitespace to str.split()).
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    pos = 0  # index of the next line

    def fail(line_no: int, msg: str):
        raise BVHError(f"{source}:{line_no}: {msg}")

    def next_tokens():
        nonlocal pos
        while pos < len(lines):
            toks = lines[pos].split()
            pos += 1
            if toks:
                return toks, pos
        fail(len(lines), "unexpected end of file")

    def number(tok: str, line_no: int, what: str) -> float:
        try:
            v = float(tok)
        except ValueError:
            fail(line_no, f"{what}: {tok!r} is not a number")
        if not math.isfinite(v):
            fail(line_no, f"{what}: non-finite value {tok!r}")
        return v

    toks, ln = next_tokens()
    if toks[0] != "HIERARCHY":
        fail(ln, f"expected HIERARCHY, got {toks[0]!r}")
    joints: list[Joint] = []
    toks, ln = next_tokens()
    if toks[0] != "ROOT" or len(toks) < 2:
        fail(ln, f"expected 'ROOT name', got {' '.join(toks)!r}")
    _parse_hierarchy(" ".join(toks[1:]), ln, next_tokens, number, fail, joints)
    real = [j.name for j in joints if not j.end_site]
    if len(set(real)) != len(real):
        dup = sorted({n for n in real if real.count(n) > 1})
        fail(ln, f"joint names are not unique: {', '.join(dup)}")
    _name_end_sites(joints)

    toks, ln = next_tokens()
    if toks[0] != "MOTION":
        fail(ln, f"expected MOTION, got {toks[0]!r}")
    toks, ln = next_tokens()
    if toks[0] != "Frames:" or len(toks) != 2:
        fail(ln, f"expected 'Frames: N', got {' '.join(toks)!r}")
    try:
        num_frames = int(toks[1])
    except ValueError:
        fail(ln, f"frame count {toks[1]!r} is not an integer")
    if num_frames < 0:
        fail(ln, "negative frame count")
    toks, ln = next_tokens()
    if toks[:2] != ["Frame", "Time:"] or len(toks) != 3:
        fail(ln, f"expected 'Frame Time: seconds', got {' '.join(toks)!r}")
    frame_time = number(toks[2], ln, "Frame Time")
    if frame_time <= 0:
        fail(ln, "Frame Time must be positive")

    width = sum(len(j.channels) for j in joints)
    left = sum(1 for line in lines[pos:] if line.strip())
    if num_frames > left:
        fail(ln - 1, f"declares {num_frames} frames but only {left} motion lines follow (truncated?)")
    rows = []  # filled row by row: memory follows the file, not the header's claim
    row = 0
    while pos < len(lines):
        line = lines[pos]
        pos += 1
        toks = line.split()
        if not toks:
            continue
        if row >= num_frames:
            fail(pos, f"more motion lines than the {num_frames} frames declared")
        if len(toks) != width:
            fail(pos, f"motion line has {len(toks)} values, expected {width} (one per channel)")
        try:
            values = np.array(toks, dtype=np.float64)
        except ValueError:
            bad = next(t for t in toks if not _is_float(t))
            fail(pos, f"motion value {bad!r} is not a number")
        if not np.all(np.isfinite(values)):
            fail(pos, "non-finite motion value")
        rows.append(values)
        row += 1
    if row != num_frames:
        fail(len(lines), f"file has {row} motion lines but declares {num_frames} frames (truncated?)")
    motion = np.stack(rows) if rows else np.empty((0, width), np.float64)
    return BVH(joints, frame_time, motion, source)


def _is_float(tok: str) -> bool:
    try:
        float(tok)
        return True
    except ValueError:
        return False


# --------------------------------------------------------------------------------------------- write


def format_bvh(bvh: BVH, precision: int = 17) -> str:
    """BVH text; ``precision=17`` significant digits round-trips float64 exactly."""
    children: dict[int, list[int]] = {}
    for i, j in enumerate(bvh.joints):
        children.setdefault(j.parent, []).append(i)
    out = ["HIERARCHY"]
    fmt = lambda v: format(float(v), f".{precision}g")

    # Depth-first with an explicit stack (any depth): ("open", joint, depth) then ("close", depth).
    todo = [("open", 0, 0)]
    while todo:
        action, i, depth = todo.pop()
        ind = "\t" * depth
        if action == "close":
            out.append(ind + "}")
            continue
        j = bvh.joints[i]
        head = "End Site" if j.end_site else ("ROOT " if j.parent < 0 else "JOINT ") + j.name
        out.append(ind + head)
        out.append(ind + "{")
        out.append(ind + "\tOFFSET " + " ".join(fmt(v) for v in j.offset))
        if not j.end_site:
            out.append(ind + f"\tCHANNELS {len(j.channels)} " + " ".join(j.channels))
        todo.append(("close", i, depth))
        todo.extend(("open", c, depth + 1) for c in reversed(children.get(i, [])))
    # The frame time at full precision whatever ``precision`` is: 1/30 s to 9 digits reads back as 30.00000003 fps.
    out += ["MOTION", f"Frames: {bvh.num_frames}", f"Frame Time: {float(bvh.frame_time):.17g}"]
    out += [" ".join(fmt(v) for v in row) for row in bvh.motion]
    return "\n".join(out) + "\n"


def write_bvh(bvh: BVH, path, precision: int = 17) -> None:
    """Write atomically (temporary file, then rename); ``.gz`` paths are gzip-compressed."""
    path = Path(path)
    data = format_bvh(bvh, precision).encode()
    if path.suffix == ".gz":
        data = gzip.compress(data, mtime=0)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)


# -------------------------------------------------------------------------------- forward kinematics


def _axis_rotation(axis: str, degrees: np.ndarray) -> np.ndarray:
    a = np.deg2rad(degrees)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    if axis == "X":
        m = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == "Y":
        m = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        m = [[c, -s, z], [s, c, z], [z, z, o]]
    return np.moveaxis(np.array(m), (0, 1), (-2, -1))


def local_transforms(bvh: BVH) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame local translations ``(F, J, 3)`` and rotations ``(F, J, 3, 3)``."""
    f = bvh.num_frames
    n = len(bvh.joints)
    trans = np.empty((f, n, 3))
    rots = np.broadcast_to(np.eye(3), (f, n, 3, 3)).copy()
    for j, (joint, col) in enumerate(zip(bvh.joints, bvh.channel_offsets())):
        trans[:, j] = joint.offset
        for k, ch in enumerate(joint.channels):
            values = bvh.motion[:, col + k]
            if ch.endswith("position"):
                trans[:, j, "XYZ".index(ch[0])] = values
            else:
                rots[:, j] = rots[:, j] @ _axis_rotation(ch[0], values)
    return trans, rots


def forward_kinematics(bvh: BVH) -> np.ndarray:
    """World positions of every joint (End Sites included), ``(frames, joints, 3)``, vectorised over frames."""
    trans, rots = local_transforms(bvh)
    f, n = trans.shape[:2]
    pos = np.empty((f, n, 3))
    world_rot = np.empty((f, n, 3, 3))
    for j, joint in enumerate(bvh.joints):  # parents precede children in file order
        if joint.parent < 0:
            pos[:, j] = trans[:, j]
            world_rot[:, j] = rots[:, j]
        else:
            p = joint.parent
            pos[:, j] = pos[:, p] + np.einsum("fab,fb->fa", world_rot[:, p], trans[:, j])
            world_rot[:, j] = world_rot[:, p] @ rots[:, j]
    return pos
