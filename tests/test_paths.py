"""Control paths: each built-in path and a CSV of waypoints give the root trajectory they promise."""

import numpy as np
import pytest

from moglow_jax.data.features import integrate_controls
from moglow_jax.synthesis import paths

FPS = 20.0


def _speeds(root):
    return np.hypot(*np.diff(root[:, :2], axis=0).T) * FPS


@pytest.mark.parametrize("name", sorted(paths.BUILT_IN))
def test_every_path_starts_at_the_origin_and_its_controls_integrate_back(name):
    root, controls = paths.make_path(name, 400, FPS, speed=1.3)
    assert root.shape == (400, 3) and controls.shape == (400, 3)
    np.testing.assert_allclose(root[0, :2], 0.0, atol=1e-9)
    np.testing.assert_allclose(integrate_controls(controls, root[0]), root, atol=1e-6)
    assert _speeds(root).max() <= 1.3 * 1.001  # never faster than asked


def test_straight_walks_forward_at_the_speed():
    root = paths.straight(200, FPS, speed=1.5)
    np.testing.assert_allclose(root[:, 0], 0.0, atol=1e-9)  # no sideways drift
    np.testing.assert_allclose(_speeds(root), 1.5, rtol=1e-6)
    np.testing.assert_allclose(root[:, 2], 0.0, atol=1e-9)  # heading +Z throughout


def test_the_circle_turns_left():
    # Y up and heading +Z, the character's left is +X (where the capture's left joints are) and a left turn raises
    # the heading, as the live page's left key does.
    root = paths.circle(100, FPS, speed=1.2)
    assert (np.diff(root[:, 2]) > 0).all() and root[-1, 2] > 1.0
    assert root[50, 0] > 0.5


def test_figure_eight_crosses_itself_and_turns_both_ways():
    root = paths.figure_eight(2000, FPS, speed=1.2)  # 100 s: more than two laps of the 37.7 m loop
    np.testing.assert_allclose(_speeds(root), 1.2, rtol=0.02)
    turn = np.diff(root[:, 2])
    assert (turn > 1e-3).sum() > 100 and (turn < -1e-3).sum() > 100  # left and right turns
    # Within the evaluation's 300-frame paths it already turns both ways (it is not the circle's first lap), at
    # walking and running speed.
    for speed in (1.2, 2.6):
        turn = paths.make_path("figure-eight", 300, FPS, speed)[1][:, 2]
        assert (turn > 1e-3).sum() > 60 and (turn < -1e-3).sum() > 60, speed
    # It comes back through its start (half-way round the left-hand loop) after a lap.
    back = np.hypot(root[100:, 0], root[100:, 1]).min()
    assert back < 0.1


@pytest.mark.parametrize("speed", [1.2, 2.6])
@pytest.mark.parametrize("name", sorted(paths.BUILT_IN))
def test_built_in_paths_turn_no_faster_than_the_data(name, speed):
    """The smoothed controls' turn rate stays within the bound set from the training clips' turn rates, at walking
    and running speeds (a fixed 3 m figure-eight of the old shape turned at 3.5 rad/s when running)."""
    _, controls = paths.make_path(name, 1200, FPS, speed=speed)
    turn = np.abs(controls[:, 2]) * FPS
    assert turn.max() <= paths.TURN_RATE_RAD_S * 1.01  # 720-point circles: within 0.5% of the exact arc
    if name in ("circle", "figure-eight"):
        assert np.median(turn) > 0.9 * paths.TURN_RATE_RAD_S  # they do turn, at that rate


def test_stop_and_go_stands_still_then_walks_again():
    root = paths.stop_and_go(480, FPS, speed=1.2, period_s=6.0)  # four periods
    speed = _speeds(root)
    standing = speed < 1e-6
    walking = speed > 1.19
    assert standing.sum() > 0.15 * len(speed) and walking.sum() > 0.2 * len(speed)
    starts = np.flatnonzero(standing[:-1] & ~standing[1:])  # standing -> moving transitions
    assert len(starts) >= 3
    np.testing.assert_allclose(np.diff(root[:, 2]), 0.0, atol=1e-9)  # heading held while standing


def test_csv_waypoints_are_followed_in_order(tmp_path):
    f = tmp_path / "path.csv"
    f.write_text("x,z\n0,0\n0,4\n4,4\n")
    root, _ = paths.make_path("ignored", 200, FPS, speed=1.0, csv_file=str(f), root_sigma_s=0, heading_sigma_s=0)
    # 8 m of path at 1 m/s: the corner (0, 4) after 4 s, the end (4, 4) after 8 s, then it stops there.
    np.testing.assert_allclose(root[80, :2], [0.0, 4.0], atol=1e-6)
    # Smoothed (the default), it cuts the corner and still ends at the last waypoint.
    smooth, _ = paths.make_path("ignored", 200, FPS, speed=1.0, csv_file=str(f))
    assert 0.0 < np.hypot(*(smooth[:, :2] - [0.0, 4.0]).T).min() < 0.2  # 11 cm at 1 m/s
    np.testing.assert_allclose(smooth[-1, :2], [4.0, 4.0], atol=1e-6)
    np.testing.assert_allclose(root[160:, :2], np.broadcast_to([4.0, 4.0], (40, 2)), atol=1e-6)
    np.testing.assert_allclose(root[40, 2], 0.0, atol=1e-6)  # heading +Z on the first leg
    np.testing.assert_allclose(root[120, 2], np.pi / 2, atol=1e-6)  # +X on the second


def test_csv_errors_name_the_line(tmp_path):
    f = tmp_path / "bad.csv"
    f.write_text("x,z\n0,0\n1,oops\n")
    with pytest.raises(ValueError, match=r"bad.csv:3: expected two numbers"):
        paths.make_path("ignored", 10, FPS, csv_file=str(f))
    with pytest.raises(ValueError, match="unknown path 'spiral'"):
        paths.make_path("spiral", 10, FPS)


def test_paths_are_smoothed_like_the_data_and_keep_a_straight_line():
    """A polyline's corner becomes an arc (the turn spreads over frames, as the data's smoothed heading does), while
    a straight line at constant speed is unchanged by the smoothing."""
    corner = np.array([[0.0, 0.0], [0.0, 5.0], [5.0, 5.0]])
    raw = paths.path_to_root(corner, np.full(200, 1.2), FPS)
    smooth = paths.smooth_root(raw, FPS)
    assert np.abs(np.diff(raw[:, 2])).max() > 0.9  # the raw heading turns about 90 degrees within two frames
    assert np.abs(np.diff(smooth[:, 2])).max() < 0.16  # smoothed: (pi / 2) / (4 sqrt(2 pi)) = 0.157 rad per frame at most
    np.testing.assert_allclose(smooth[[0, -1], :2], raw[[0, -1], :2], atol=1e-9)
    line = paths.straight(100, FPS, speed=1.1)
    np.testing.assert_allclose(paths.smooth_root(line, FPS), line, atol=1e-9)
