"""Live steering, messages and online foot locking: no model, no server."""

import json

import numpy as np
import pytest

from moglow_jax.data.features import integrate_controls
from moglow_jax.live import messages
from moglow_jax.live.online_locking import OnlineFootLock
from moglow_jax.live.steering import Steering, causal_weights

FPS = 20.0


def _controls(steering, frames):
    return np.array([steering.next_control() for _ in range(frames)])


def test_a_held_command_is_reproduced_exactly_and_a_change_ramps_over_the_smoothing():
    s = Steering(FPS, start_speed=0.0)
    s.steer(1.2, 0.5)
    c = _controls(s, 40)
    k = len(causal_weights(0.2 * FPS))
    np.testing.assert_allclose(c[k:], np.tile([0.0, 1.2 / FPS, 0.5 / FPS], (40 - k, 1)), atol=1e-12)
    assert np.all(np.diff(c[:k, 1]) > 0) and c[0, 1] > 0  # the ramp starts at once and rises
    assert c[0, 1] < 0.5 * 1.2 / FPS


def test_controls_are_causal_a_later_request_never_changes_an_earlier_frame():
    a, b = Steering(FPS, start_speed=1.2), Steering(FPS, start_speed=1.2)
    for s in (a, b):
        s.steer(1.0, 0.0)
    first_a, first_b = _controls(a, 15), _controls(b, 15)
    a.steer(2.0, -1.0)
    b.follow(np.array([[3.0, 3.0]]), 1.5)
    np.testing.assert_array_equal(first_a, first_b)
    assert not np.allclose(_controls(a, 5), _controls(b, 5))


def test_turning_left_is_positive_turn_and_heads_towards_plus_x_from_plus_z():
    s = Steering(FPS)
    s.steer(1.2, 0.8)
    c = _controls(s, 60)
    assert np.all(c[:, 2] >= 0) and s.root[2] > 2.0 and s.root[0] > 1.0
    # The character's left is +X when it faces +Z: the capture's left joints (the shipped run's mean pose).
    from moglow_jax.runs.run_dir import Run

    run = Run("pretrained:cpu")
    joints = run.skeleton()[0]
    mean = np.asarray(run.normaliser().pose_mean)[: 3 * len(joints)].reshape(-1, 3)
    assert mean[joints.index("UpperArm_L"), 0] > mean[joints.index("UpperArm_R"), 0]
    assert mean[joints.index("Toes_L"), 2] > mean[joints.index("Foot_L"), 2]  # and it faces +Z


def test_a_drawn_path_is_walked_to_its_end_from_where_the_character_stands():
    s = Steering(FPS, start_root=(1.0, 2.0, 0.3), start_speed=1.2)
    s.steer(1.2, 0.0)
    _controls(s, 30)
    start = s.root.copy()
    corner, end = start[:2] + [0.0, 4.0], start[:2] + [4.0, 4.0]
    s.follow(np.array([corner, end]), 1.4)
    assert s.following
    c = _controls(s, 400)
    assert not s.following
    np.testing.assert_allclose(s.root[:2], end, atol=0.01)
    np.testing.assert_allclose(c[-5:], 0.0, atol=1e-9)  # it stopped
    track = integrate_controls(np.concatenate([[np.zeros(3)], c]), start)
    assert np.min(np.linalg.norm(track[:, :2] - corner, axis=1)) < 0.25  # the corner rounded by the smoothing (sigma 0.28 m)
    speed = np.linalg.norm(np.diff(track[:, :2], axis=0), axis=1) * FPS
    assert speed.max() < 1.4 * 1.02 and abs(speed[0] - 1.2) < 0.15  # no speed jump at the join
    # A steer request cancels the path.
    s.follow(np.array([[0.0, 0.0]]), 1.0)
    s.steer(0.5, 0.0)
    assert not s.following


@pytest.mark.parametrize("kwargs", [dict(speed=-0.1, turn=0.0), dict(speed=9.0, turn=0.0), dict(speed=1.0, turn=5.0),
                                    dict(speed=float("nan"), turn=0.0)])
def test_steering_refuses_requests_outside_its_ranges(kwargs):
    s = Steering(FPS)
    before = s.command
    with pytest.raises(ValueError, match="steer"):
        s.steer(**kwargs)
    assert s.command == before


BAD = [
    ("{not json", "not valid JSON"),
    ('{"type": "steer", "speed": NaN, "turn": 0}', "finite"),
    ('{"type": "steer", "speed": Infinity, "turn": 0}', "finite"),
    ('{"type": "steer", "speed": 1e999, "turn": 0}', "finite"),
    ('{"type": "steer", "speed": true, "turn": 0}', "must be a number"),
    ('{"type": "steer", "speed": 1}', "'turn' must be a number"),
    ('{"type": "steer", "speed": 5, "turn": 0}', r"\[0, 4\]"),
    ('{"type": "steer", "speed": 1, "turn": 0, "x": 1}', "unexpected fields"),
    ('{"type": "jump"}', "unknown message type"),
    ('[1, 2]', "JSON object"),
    ('{"type": "path", "points": [[0, 1], [2]], "speed": 1}', "point 1"),
    ('{"type": "path", "points": [], "speed": 1}', "1 to 2000"),
    ('{"type": "path", "points": [[0, "a"]], "speed": 1}', "point 0"),
    ('{"type": "temperature", "value": 3}', r"\[0, 2\]"),
    ('{"type": "record", "on": 1}', "true or false"),
    ('{"type": "style", "request": ""}', "style"),
    ("[" * 100000 + "]" * 100000, "too large"),
    (json.dumps({"type": "path", "points": [[0, 0]] * 2001, "speed": 1}), "1 to 2000"),
    (b"\x00\x01", "binary"),
]


@pytest.mark.parametrize("text,match", BAD, ids=[str(i) for i in range(len(BAD))])
def test_malformed_oversized_and_non_finite_messages_are_refused_by_name(text, match):
    with pytest.raises(messages.MessageError, match=match):
        messages.parse(text)


def test_good_messages_parse_to_their_values():
    m = messages.parse('{"type": "path", "points": [[0, 1], [2.5, 3]], "speed": 1.3}')
    assert m.type == "path" and m.values == {"points": [[0.0, 1.0], [2.5, 3.0]], "speed": 1.3}
    assert messages.parse('{"type": "steer", "speed": 0, "turn": -0.8}').values == {"speed": 0.0, "turn": -0.8}


JOINTS = ["Hips", "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L", "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R"]
PARENTS = [-1, 0, 1, 2, 3, 0, 5, 6, 7]


def _legs(frames, slide_ms):
    """A standing figure whose left foot slides forward at ``slide_ms`` on the ground (contacts say planted)."""
    base = np.array([[0, 0.85, 0], [0.1, 0.85, 0], [0.1, 0.48, 0.12], [0.1, 0.1, 0], [0.1, 0.03, 0.12],
                     [-0.1, 0.85, 0], [-0.1, 0.48, 0.12], [-0.1, 0.1, 0], [-0.1, 0.03, 0.12]])  # knees bent
    world = np.repeat(base[None], frames, axis=0)
    world[:, 3:5, 2] += np.arange(frames)[:, None] * slide_ms / FPS
    return world


def test_online_locking_holds_a_sliding_planted_foot_and_is_causal():
    world = _legs(40, 0.3)
    contacts = np.ones((40, 4))
    lock = OnlineFootLock(JOINTS, PARENTS, FPS)
    out = np.array([lock(w, c)[0] for w, c in zip(world, contacts)])
    toe_speed = np.linalg.norm(np.diff(out[:, 4, [0, 2]], axis=0), axis=1) * FPS
    assert toe_speed[5:].max() <= 0.2 + 1e-9  # held to the contact speed bound (the raw foot slides at 0.3 m/s)
    np.testing.assert_allclose(np.linalg.norm(out[:, 4] - out[:, 3], axis=1),
                               np.linalg.norm(world[:, 4] - world[:, 3], axis=1), atol=1e-12)  # the foot kept rigid
    thigh = np.linalg.norm(out[:, 2] - out[:, 1], axis=1)
    np.testing.assert_allclose(thigh, np.linalg.norm(world[:, 2] - world[:, 1], axis=1), atol=1e-9)
    # Causal: the first 20 frames do not depend on what follows.
    again = OnlineFootLock(JOINTS, PARENTS, FPS)
    prefix = np.array([again(w, c)[0] for w, c in zip(world[:20], contacts[:20])])
    np.testing.assert_array_equal(prefix, out[:20])
    # A foot that lifts is released and its correction fades out within the blend.
    lifted = OnlineFootLock(JOINTS, PARENTS, FPS)
    flags = np.concatenate([np.ones((20, 4)), np.zeros((20, 4))])
    out2 = np.array([lifted(w, c)[0] for w, c in zip(world, flags)])
    np.testing.assert_allclose(out2[-10:], world[-10:], atol=1e-12)


def test_view_reads_a_z_up_bvh_in_metres_as_y_up(tmp_path):
    from moglow_jax.live.recorded import load_motions

    text = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0.9
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 0 0.5
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Head
    {
      OFFSET 0 0 0.3
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 0 0.1
      }
    }
  }
  JOINT Foot
  {
    OFFSET 0.1 0 -0.85
    CHANNELS 3 Zrotation Xrotation Yrotation
  }
}
MOTION
Frames: 3
Frame Time: 0.05
0 0 0 0 0 0 0 0 0 0 0 0 0 0 0
0 0.1 0 0 0 0 0 0 0 0 0 0 0 0 0
0 0.2 0 0 0 0 0 0 0 0 0 0 0 0 0
"""
    path = tmp_path / "zup.bvh"
    path.write_text(text)
    (motion,) = load_motions([path])
    assert motion["joints"] == ["Hips", "Spine", "Head", "Foot"] and motion["parents"] == [-1, 0, 1, 0]
    frames = motion["frames"]
    np.testing.assert_allclose(frames[0, 2, 1] - frames[0, 3, 1], 0.8 + 0.85, atol=1e-9)  # head above the foot, along +Y
    np.testing.assert_allclose(frames[:, 3, 1], 0.0, atol=1e-9)  # standing on the ground
    np.testing.assert_allclose(np.diff(frames[:, 0, 2]), -0.1, atol=1e-9)  # +Y forward in the file is -Z here
    assert motion["fps"] == pytest.approx(20.0)
