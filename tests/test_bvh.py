"""BVH reader and writer: round trips over random hierarchies, malformed input, mutated real files."""

from __future__ import annotations

import gzip

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from moglow_jax.data.bvh import (
    BVH,
    CHANNEL_NAMES,
    BVHError,
    Joint,
    format_bvh,
    forward_kinematics,
    parse_bvh,
    read_bvh,
    write_bvh,
)

from .conftest import DATA_DIR

SAMPLE = DATA_DIR / "ds2" / "dataset-2_walk_normal_001.bvh.gz"


@st.composite
def hierarchies(draw):
    n = draw(st.integers(1, 8))
    joints = []
    for i in range(n):
        parent = -1 if i == 0 else draw(st.integers(0, i - 1))
        channels = tuple(draw(st.permutations(CHANNEL_NAMES))[: draw(st.integers(0, 6))])
        offset = tuple(draw(st.floats(-50, 50, allow_nan=False)) for _ in range(3))
        joints.append(Joint(f"j{i}", parent, offset, channels))
    # End Sites on some leaves; joints must be listed depth-first as a file lists them.
    children = {i: [k for k, j in enumerate(joints) if j.parent == i] for i in range(n)}
    order = []

    def visit(i, new_parent):
        idx = len(order)
        order.append(Joint(joints[i].name, new_parent, joints[i].offset, joints[i].channels))
        for c in children[i]:
            visit(c, idx)
        if not children[i] and draw(st.booleans()):
            order.append(Joint(f"j{i}_End", idx, (0.0, 1.0, 0.0), (), end_site=True))

    visit(0, -1)
    frames = draw(st.integers(0, 5))
    width = sum(len(j.channels) for j in order)
    motion = np.array(draw(st.lists(st.floats(-180, 180, allow_nan=False), min_size=frames * width, max_size=frames * width)),
                      np.float64).reshape(frames, width)
    return BVH(order, draw(st.sampled_from([1 / 30, 1 / 120, 0.05])), motion)


@given(hierarchies())
def test_random_hierarchies_round_trip(bvh):
    back = parse_bvh(format_bvh(bvh))
    assert back.joints == bvh.joints
    assert back.frame_time == bvh.frame_time
    np.testing.assert_array_equal(back.motion, bvh.motion)
    # And a second pass is byte-stable.
    assert format_bvh(back) == format_bvh(bvh)


def test_real_file_reads_with_trajectory_and_round_trips(data_dir, tmp_path):
    bvh = read_bvh(SAMPLE)
    assert len([j for j in bvh.joints if not j.end_site]) == 22
    assert abs(bvh.fps - 30.0) < 1e-3
    pos = forward_kinematics(bvh)
    hips = pos[:, bvh.names.index("Hips")]
    # The trajectory lives in the Hips position channels: the hips travel metres, at hip height.
    assert np.linalg.norm(hips[-1, [0, 2]] - hips[0, [0, 2]]) > 200.0
    assert 60 < hips[:, 1].mean() < 110
    out = tmp_path / "copy.bvh.gz"
    write_bvh(bvh, out)
    again = read_bvh(out)
    assert again.joints == bvh.joints
    np.testing.assert_array_equal(again.motion, bvh.motion)


def test_fk_of_a_known_chain():
    """Root at (1, 0, 0) turned 90 degrees about Y; its child offset (0, 0, 2) lands at (3, 0, 0)."""
    joints = [Joint("root", -1, (0, 0, 0), ("Xposition", "Yposition", "Zposition", "Yrotation")), Joint("child", 0, (0, 0, 2),
                                                                                                        ())]
    bvh = BVH(joints, 1 / 30, np.array([[1.0, 0.0, 0.0, 90.0]]))
    np.testing.assert_allclose(forward_kinematics(bvh)[0], [[1, 0, 0], [3, 0, 0]], atol=1e-12)


GOOD = """HIERARCHY
ROOT a
{
OFFSET 0 0 0
CHANNELS 3 Xposition Yposition Zrotation
JOINT b
{
OFFSET 0 1 0
CHANNELS 1 Xrotation
End Site
{
OFFSET 0 1 0
}
}
}
MOTION
Frames: 2
Frame Time: 0.05
1 2 3 4
5 6 7 8
"""


@pytest.mark.parametrize(
    "mutate, message, line",
    [
        (lambda s: s[: s.rindex("5 6")], "declares 2 frames", None),
        (lambda s: s.replace("5 6 7 8", "5 6 7"), "3 values, expected 4", 20),
        (lambda s: s.replace("5 6 7 8", "5 x 7 8"), "'x' is not a number", 20),
        (lambda s: s.replace("5 6 7 8", "5 inf 7 8"), "non-finite", 20),
        (lambda s: s.replace("MOTION", "MOTIONS"), "expected MOTION", 16),
        (lambda s: s.split("MOTION")[0], "unexpected end of file", None),
        (lambda s: s.replace("Xrotation", "Wrotation"), "unknown channel 'Wrotation'", 9),
        (lambda s: s.replace("Frames: 2", "Frames: 3"), "declares 3 frames", None),
        (lambda s: s.replace("Frames: 2", "Frames: 1"), "more motion lines", 20),
        (lambda s: s.replace("CHANNELS 1", "CHANNELS 2"), "CHANNELS says 2", 9),
        (lambda s: s.replace("OFFSET 0 1 0\nCHANNELS", "OFFSET 0 1\nCHANNELS"), "OFFSET needs 3", 8),
    ],
)
def test_malformed_input_raises_bvh_error_with_file_and_line(mutate, message, line):
    parse_bvh(GOOD, "good.bvh")  # the unmutated text parses
    with pytest.raises(BVHError, match=message) as e:
        parse_bvh(mutate(GOOD), "bad.bvh")
    assert str(e.value).startswith("bad.bvh:")
    if line is not None:
        assert str(e.value).startswith(f"bad.bvh:{line}:")


def test_truncated_gzip_raises_bvh_error(tmp_path):
    path = tmp_path / "t.bvh.gz"
    path.write_bytes(gzip.compress(GOOD.encode())[:-20])
    with pytest.raises(BVHError, match=str(path)):
        read_bvh(path)


@given(st.data())
def test_mutated_real_file_raises_bvh_error_or_parses(data_dir, data):
    text = gzip.decompress(SAMPLE.read_bytes()).decode()
    head = text[: text.index("MOTION") + 400]  # hierarchy plus the first motion lines
    kind = data.draw(st.sampled_from(["delete", "insert", "replace", "truncate"]))
    pos = data.draw(st.integers(0, len(head) - 1))
    ch = data.draw(st.sampled_from(list("0123456789.-e {}\nXJ") + ["nan", "JOINT", "End Site"]))
    mutated = {
        "delete": text[:pos] + text[pos + 1 :],
        "insert": text[:pos] + ch + text[pos:],
        "replace": text[:pos] + ch + text[pos + 1 :],
        "truncate": text[:pos],
    }[kind]
    try:
        bvh = parse_bvh(mutated, "mutated.bvh")
    except BVHError as e:
        assert str(e).startswith("mutated.bvh:")
        return
    assert bvh.motion.shape[1] == sum(len(j.channels) for j in bvh.joints)
    assert np.all(np.isfinite(bvh.motion))


def _small_real_file(lines_of_motion: int = 12) -> str:
    """A real capture's hierarchy and its first motion lines, with the frame count to match."""
    text = gzip.decompress(SAMPLE.read_bytes()).decode()
    head, motion = text.split("MOTION", 1)
    rows = [r for r in motion.split("\n")[3:] if r.strip()][:lines_of_motion]
    time_line = [r for r in motion.split("\n") if r.startswith("Frame Time")][0]
    return head + f"MOTION\nFrames: {len(rows)}\n{time_line}\n" + "\n".join(rows) + "\n"


def _mutants(text: str, n: int, seed: int = 0):
    """``n`` derandomised mutants of ``text``, as bytes: edits of characters, tokens and lines, truncation, absurd
    headers, deep hierarchies, control characters and broken gzip streams."""
    rng = np.random.default_rng(seed)
    lines = text.split("\n")
    tokens = ["0", "-1", "1e308", "1e999", "nan", "{", "}", "JOINT", "End", "Site", "ROOT", "OFFSET", "CHANNELS", "3",
              "Xrotation", "Frames:", "\f", "\t", "\x00", "\ufeff", "é", "-", "."]
    for i in range(n):
        kind = i % 10
        if kind == 0:  # one character deleted, inserted or replaced
            pos = int(rng.integers(len(text)))
            ch = str(rng.choice(list("0123456789.-e {}\nXJ\f\r")))
            out = (text[:pos] + ch + text[pos + 1 :]) if rng.random() < 0.5 else (text[:pos] + ch + text[pos:])
        elif kind == 1:  # a token replaced
            toks = text.split(" ")
            toks[int(rng.integers(len(toks)))] = str(rng.choice(tokens))
            out = " ".join(toks)
        elif kind == 2:  # a line deleted or duplicated
            k = int(rng.integers(len(lines)))
            out = "\n".join(lines[:k] + lines[k + 1 :] if rng.random() < 0.5 else lines[: k + 1] + lines[k:])
        elif kind == 3:  # truncated anywhere
            out = text[: int(rng.integers(len(text)))]
        elif kind == 4:  # an absurd frame count
            out = text.replace(lines[[j for j, line in enumerate(lines) if line.startswith("Frames:")][0]],
                               f"Frames: {int(rng.choice([10**9, 10**18, -5, 2**63]))}")
        elif kind == 5:  # a valid hierarchy hundreds to thousands of levels deep
            depth = int(rng.integers(200, 3000))
            body = "".join(f"JOINT j{d}\n{{\nOFFSET 0 1 0\nCHANNELS 1 Xrotation\n" for d in range(depth))
            out = (f"HIERARCHY\nROOT r\n{{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n{body}" + "}\n" * (depth + 1)
                   + "MOTION\nFrames: 1\nFrame Time: 0.05\n" + " ".join(["0"] * (depth + 1)) + "\n")
        elif kind == 6:  # a gzip stream, then damaged in one byte or cut short
            raw = bytearray(gzip.compress(text.encode(), mtime=0))
            if rng.random() < 0.5:
                raw[int(rng.integers(10, len(raw)))] ^= 0xFF
            else:
                raw = raw[: int(rng.integers(2, len(raw)))]
            yield bytes(raw)
            continue
        elif kind == 7:  # random bytes spliced in (invalid UTF-8 included)
            pos = int(rng.integers(len(text)))
            out = text.encode()[:pos] + bytes(rng.integers(0, 256, int(rng.integers(1, 6))).tolist()) + text.encode()[pos:]
            yield out
            continue
        elif kind == 8:  # a second OFFSET or CHANNELS line, the same or different
            k = [j for j, line in enumerate(lines) if line.strip().startswith(("OFFSET", "CHANNELS"))]
            k = k[int(rng.integers(len(k)))]
            extra = lines[k] if rng.random() < 0.5 else lines[k].replace("0", "7", 1) + " "
            out = "\n".join(lines[: k + 1] + [extra] + lines[k + 1 :])
        else:  # several edits at once
            out = text
            for _ in range(int(rng.integers(2, 6))):
                pos = int(rng.integers(len(out)))
                out = out[:pos] + str(rng.choice(tokens)) + out[pos + 1 :]
        yield out.encode()


def test_a_thousand_mutants_of_a_real_file_give_bvh_error_or_a_whole_motion(data_dir, tmp_path):
    """The reader raises BVHError (naming the file) for every malformed input and nothing else; what it accepts
    is a complete, finite motion."""
    base = _small_real_file()
    read_bvh_text = parse_bvh(base, "base.bvh")
    assert read_bvh_text.num_frames == 12
    outcomes = {"parsed": 0, "error": 0}
    path = tmp_path / "mutant.bvh.gz"
    for i, raw in enumerate(_mutants(base, 1000)):
        path.write_bytes(raw)
        try:
            bvh = read_bvh(path)
        except BVHError as e:
            assert str(e).startswith(f"{path}:"), (i, str(e)[:200])
            outcomes["error"] += 1
            continue
        except Exception as e:  # anything else is a bug
            raise AssertionError(f"mutant {i}: {type(e).__name__}: {str(e)[:200]}") from e
        assert bvh.motion.shape == (bvh.num_frames, sum(len(j.channels) for j in bvh.joints))
        assert np.all(np.isfinite(bvh.motion))
        outcomes["parsed"] += 1
    assert outcomes["error"] > 300 and outcomes["parsed"] > 100, outcomes  # both kinds of outcome were exercised


def test_deep_hierarchies_write_and_read_back():
    depth = 5000
    joints = [Joint("r", -1, (0.0, 0.0, 0.0), ("Xrotation",))]
    joints += [Joint(f"j{d}", d, (0.0, 1.0, 0.0), ("Xrotation",)) for d in range(depth)]
    bvh = BVH(joints, 0.05, np.zeros((2, depth + 1)))
    back = parse_bvh(format_bvh(bvh), "deep.bvh")
    assert [j.parent for j in back.joints] == [j.parent for j in joints]


def test_lenient_where_files_are_legitimate():
    # A byte-order mark, a joint named like an End Site, and a form feed inside a motion row are all fine.
    text = GOOD.replace("JOINT b", "JOINT a_End").replace("5 6 7 8", "5 6\f7 8")
    bvh = parse_bvh(text, "ok.bvh")
    assert "a_End" in bvh.names and bvh.motion[1].tolist() == [5, 6, 7, 8]
    names = bvh.names
    assert len(set(names)) == len(names)  # the End Site got a name of its own
    raw = b"\xef\xbb\xbf" + GOOD.encode()
    assert parse_bvh(raw.decode("utf-8-sig"), "bom.bvh").num_frames == 2


def test_bom_file_and_contradictory_duplicates(tmp_path):
    path = tmp_path / "bom.bvh"
    path.write_bytes(b"\xef\xbb\xbf" + GOOD.encode())
    assert read_bvh(path).num_frames == 2
    same = GOOD.replace("OFFSET 0 1 0\nCHANNELS 1", "OFFSET 0 1 0\nOFFSET 0 1 0\nCHANNELS 1", 1)
    assert parse_bvh(same, "same.bvh").num_frames == 2  # a repeated identical line says nothing new
    with pytest.raises(BVHError, match="second, different OFFSET"):
        parse_bvh(GOOD.replace("OFFSET 0 1 0\nCHANNELS 1", "OFFSET 0 1 0\nOFFSET 0 2 0\nCHANNELS 1", 1), "d.bvh")
    with pytest.raises(BVHError, match="second, different CHANNELS"):
        parse_bvh(GOOD.replace("CHANNELS 1 Xrotation", "CHANNELS 1 Xrotation\nCHANNELS 1 Yrotation"), "d.bvh")
    with pytest.raises(BVHError, match=r"declares 1000000000000 frames but only 2 motion lines follow"):
        parse_bvh(GOOD.replace("Frames: 2", "Frames: 1000000000000"), "huge.bvh")
