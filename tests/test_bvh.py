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
