"""The live server and its characters: frames, bad messages, limits, recordings, memory, view, online locking."""

import json
import time
import urllib.request

import jax
import numpy as np
import pytest

from moglow_jax.data import features as F
from moglow_jax.data.bvh import read_bvh
from moglow_jax.live.character import START_SPEED_MS, Character, LiveError, LiveModel
from moglow_jax.live.online_locking import OnlineFootLock
from moglow_jax.live.recorded import RecordedError, load_motions
from moglow_jax.live.server import BackgroundServer, ServerSettings, create_app

websockets = pytest.importorskip("websockets.sync.client")


@pytest.fixture(scope="module")
def model(tiny_run):
    return LiveModel.load(tiny_run("moglow"))


def _ws_url(url: str) -> str:
    return url.replace("http://", "ws://") + "/ws"


def _next(ws, kind: str, timeout: float = 20.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        msg = json.loads(ws.recv(timeout=max(0.1, deadline - time.monotonic())))
        if msg["type"] == kind:
            return msg


def test_a_character_steps_with_the_models_lookahead_and_its_root_follows_its_own_controls(model):
    c = Character(model, seed=3)
    assert model.cfg.model.lookahead == 2
    c.steering.steer(1.5, 0.0)
    frames = [c.advance() for _ in range(60)]
    p = frames[-1]["positions"]
    assert p.shape == (len(model.joints), 3) and np.all(np.isfinite(p))
    # The frames' root moves by the controls the model read lambda frames before (the first lambda: the start walk's),
    # so the steering's root runs lambda frames ahead.
    steps = np.linalg.norm(np.diff([f["root"][:2] for f in frames], axis=0), axis=1)
    np.testing.assert_allclose(steps[-10:], 1.5 / model.fps, rtol=1e-9)
    ahead = np.linalg.norm(c.steering.root[:2] - frames[-1]["root"][:2])
    assert ahead == pytest.approx(2 * (1.5 - START_SPEED_MS) / model.fps, rel=1e-6)
    # Bones on the rig's lengths (the written-out motion's).
    from moglow_jax.data.bones import bone_lengths

    lengths = bone_lengths(np.array([f["positions"] for f in frames]), model.parents)
    legs = {j for leg in c.legs for j in leg}
    upper = [j for j in range(1, len(model.joints)) if j not in legs]
    np.testing.assert_allclose(lengths[:, upper], np.broadcast_to(model.lengths[upper], lengths[:, upper].shape), atol=1e-9)
    # Same seed, same requests: the same frames.
    again = Character(model, seed=3)
    again.steering.steer(1.5, 0.0)
    np.testing.assert_array_equal([again.advance()["positions"] for _ in range(60)][-1], p)
    with pytest.raises(LiveError, match="without style conditioning"):
        c.set_style("elderly")
    with pytest.raises(LiveError, match="temperature"):
        c.set_temperature(float("nan"))


def _rss_bytes() -> int:
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    return 0


def test_memory_stays_flat_over_10000_frames(model):
    """A frame's arrays are a few kilobytes: a leak of one per frame would grow the process by tens of megabytes."""
    c = Character(model)
    c.steering.steer(1.2, 0.3)
    c.start_recording()
    for _ in range(1000):
        c.advance()
    c.stop_recording()
    arrays, rss = len(jax.live_arrays()), _rss_bytes()
    for i in range(9000):
        if i % 3000 == 0:
            c.steering.follow(c.steering.root[None, :2] + [[3.0, 3.0]], 1.2)
        c.advance()
    assert c.frame == 10000 and len(c.recent) == len(c.step_ms) == int(10 * model.fps)
    assert len(jax.live_arrays()) <= arrays + 5
    if rss:
        assert _rss_bytes() - rss < 8_000_000, (_rss_bytes() - rss)  # bytes


def test_server_frames_bad_messages_and_recording(model, tmp_path):
    app = create_app(model, settings=ServerSettings(max_viewers=2))
    with BackgroundServer(app) as url, websockets.connect(_ws_url(url), max_size=2**24) as ws:
        hello = _next(ws, "hello")
        assert hello["joints"] == model.joints and hello["fps"] == model.fps
        first = _next(ws, "frame")
        assert len(first["positions"]) == 3 * len(model.joints)
        ws.send(json.dumps({"type": "steer", "speed": 1.4, "turn": 0.0}))
        bad = ['{"type": "temperature", "value": NaN}', '{"type": "steer", "speed": 1e400, "turn": 0}', "x" * 70000,
               '{"type": "warp"}', b"\x00binary", '{"type": "style", "request": "elderly"}']
        for text in bad:
            ws.send(text)
            assert _next(ws, "error")["message"]
        frame = _next(ws, "frame")  # the session goes on
        assert frame["frame"] > first["frame"]
        ws.send(json.dumps({"type": "record", "on": True}))
        assert _next(ws, "recording")["state"] == "on"
        time.sleep(1.0)
        ws.send(json.dumps({"type": "record", "on": False}))
        ready = _next(ws, "recording", timeout=60)
        assert ready["state"] == "ready" and ready["frames"] >= 10
        bvh_file, npz_file = tmp_path / "live.bvh", tmp_path / "samples.npz"
        bvh_file.write_bytes(urllib.request.urlopen(url + ready["bvh"]).read())
        npz_file.write_bytes(urllib.request.urlopen(url + ready["npz"]).read())
        bvh = read_bvh(bvh_file)
        assert bvh.num_frames >= ready["frames"]  # written at the capture's rate, not below the model's
        d = np.load(npz_file)
        assert d["world_positions_locked"].shape == (1, ready["frames"], len(model.joints), 3)
        assert float(d["temperature"]) == pytest.approx(0.3)  # the default, not changed by the refused NaN
        # Recordings of other tokens and other files are not served.
        with pytest.raises(urllib.error.HTTPError):
            urllib.request.urlopen(url + ready["npz"].replace("samples.npz", "..%2Fsecret.npz"))
        ws.send(json.dumps({"type": "reset"}))
        _next(ws, "reset")
        assert _next(ws, "frame")["frame"] <= 3


def test_sessions_are_bounded_and_idle_ones_are_closed(model):
    app = create_app(model, settings=ServerSettings(max_viewers=1, idle_timeout_s=1.0))
    with BackgroundServer(app) as url:
        with websockets.connect(_ws_url(url)) as first:
            _next(first, "frame")
            with websockets.connect(_ws_url(url)) as second:
                full = _next(second, "error")
                assert "full" in full["message"] and "--max-viewers" in full["message"]
            assert _next(first, "frame")  # the first is unaffected
            idle = _next(first, "error", timeout=10)
            assert "idle" in idle["message"]
        deadline = time.monotonic() + 5
        while app.state.live.sessions and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not app.state.live.sessions
        info = json.loads(urllib.request.urlopen(url + "/api/info").read())
        assert info["mode"] == "live" and info["sessions"] == 0


def test_view_serves_samples_and_capture_side_by_side(model, data_dir, tmp_path):
    c = Character(model)
    c.start_recording()
    for _ in range(30):
        c.advance()
    from moglow_jax.live.recording import write_recording

    files = write_recording(model, c.stop_recording(), tmp_path)
    clip = sorted((data_dir / "ds2").glob("*.bvh.gz"))[0]
    motions = load_motions([files["npz"], clip])
    assert [m["name"] for m in motions] == ["samples.npz [0]", clip.name]
    capture = motions[1]["frames"]
    height = capture[:, :, 1].max(axis=1) - capture[:, :, 1].min(axis=1)
    assert 1.2 < np.median(height) < 2.0  # centimetres read as metres
    with BackgroundServer(create_app(motions=motions)) as url:
        served = json.loads(urllib.request.urlopen(url + "/api/motion").read())["motions"]
        assert len(served) == 2 and len(served[1]["frames"]) == len(capture)
        assert served[1]["frames"][0][0] == pytest.approx(1.2)  # the second stands 1.2 m to the side
    bad = tmp_path / "notes.txt"
    bad.write_text("hello")
    with pytest.raises(RecordedError, match="notes.txt"):
        load_motions([bad])
    with pytest.raises(RecordedError, match="no such file"):
        load_motions([tmp_path / "missing.bvh"])


def test_online_locking_leaves_capture_nearly_alone(data_dir):
    """Clean capture with its contacts, locked frame by frame: every joint within 1 cm in 99% of frames, 3 cm always."""
    from moglow_jax.runs.run_dir import Run

    joints, parents = Run("pretrained:cpu").skeleton()
    names = (data_dir / "splits" / "test.txt").read_text().split()
    disp = []
    for name in names[:: len(names) // 12][:12]:
        bvh = read_bvh(data_dir / name)
        skeleton = F.Skeleton.from_bvh(bvh)
        world = F.world_positions(bvh, skeleton, 20.0)
        assert list(skeleton.pose_joints) == list(joints)
        contacts = F.foot_contacts(world, skeleton, 20.0)
        lock = OnlineFootLock(joints, parents, 20.0)
        locked = np.array([lock(w, c)[0] for w, c in zip(world, contacts)])
        disp.append(np.linalg.norm(locked - world, axis=-1).ravel())
    disp = np.concatenate(disp)
    assert np.percentile(disp, 99) <= 0.01 and disp.max() <= 0.03, (np.percentile(disp, 99), disp.max())


def test_serve_and_view_name_what_they_cannot_use(tmp_path, capsys):
    from moglow_jax import cli

    assert cli.main(["serve", "--run", str(tmp_path / "missing")]) == 2
    assert "missing" in capsys.readouterr().err
    notes = tmp_path / "notes.txt"
    notes.write_text("x")
    assert cli.main(["view", str(notes)]) == 2
    assert "notes.txt" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--max-viewers"):
        ServerSettings(max_viewers=0)
    import socket

    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        assert cli.main(["view", str(notes), "--port", str(port)]) == 2
        assert f"--port {port}" in capsys.readouterr().err


def test_a_failing_character_is_reported_and_closed_and_the_others_go_on(model, monkeypatch):
    original = Character.advance

    def advance(self):
        if self.seed == 0 and self.frame >= 5:
            raise FloatingPointError("a broken step")
        return original(self)

    monkeypatch.setattr(Character, "advance", advance)
    app = create_app(model, settings=ServerSettings(seed=0))
    with BackgroundServer(app) as url, websockets.connect(_ws_url(url)) as broken, websockets.connect(_ws_url(url)) as fine:
        assert "a broken step" in _next(broken, "error")["message"]
        frames = [_next(fine, "frame")["frame"] for _ in range(10)]
        assert frames[-1] > 5


def test_a_style_conditioned_run_takes_styles_and_mixtures_live(data_dir, feature_cache, tmp_path, monkeypatch):
    from moglow_jax import cli

    monkeypatch.setenv("MOGLOW_CACHE", str(feature_cache))
    sets = ["steps=3", "batch_size=4", "window_frames=10", "max_clips=14", "hidden=8", "flow_steps=2", "val_every=100",
            "val_windows=4", "checkpoint_every=100", "condition_on_style=true"]
    run = tmp_path / "styled"
    assert cli.main(["train", "--preset", "tiny", "--data", str(data_dir), "--run", str(run), "--quiet",
                     *[a for o in sets for a in ("--set", o)]]) == 0
    styled = LiveModel.load(run)
    assert styled.styled
    a, b = Character(styled, seed=1), Character(styled, seed=1)
    b.set_style("elderly=0.5,youthful=0.5")
    np.testing.assert_allclose(np.asarray(b.state.global_cond)[0, [1, 6]], 0.5)
    pa, pb = [np.array([c.advance()["positions"] for _ in range(20)]) for c in (a, b)]
    assert not np.allclose(pa, pb)  # the style reaches the frames
    with pytest.raises(ValueError, match="unknown style"):
        b.set_style("sprightly")
    with BackgroundServer(create_app(styled)) as url:
        info = json.loads(urllib.request.urlopen(url + "/api/info").read())
        assert "elderly" in info["styles"]
        with websockets.connect(_ws_url(url)) as ws:
            ws.send(json.dumps({"type": "style", "request": "elderly"}))
            ws.send(json.dumps({"type": "style", "request": "sprightly"}))
            assert "unknown style" in _next(ws, "error")["message"]


def test_a_recording_is_offered_at_its_limit_and_at_a_reset_never_dropped(model):
    app = create_app(model)
    with BackgroundServer(app) as url, websockets.connect(_ws_url(url)) as ws:
        _next(ws, "frame")
        (session,) = app.state.live.sessions.values()
        session.character.max_record_frames = 8
        ws.send(json.dumps({"type": "record", "on": True}))
        full = _next(ws, "recording", timeout=60)
        full = full if full["state"] == "ready" else _next(ws, "recording", timeout=60)
        assert full["frames"] == 8 and "limit" in full["note"]
        ws.send(json.dumps({"type": "record", "on": True}))
        assert _next(ws, "recording")["state"] == "on"
        ws.send(json.dumps({"type": "reset"}))
        at_reset = _next(ws, "recording", timeout=60)
        assert at_reset["state"] == "ready" and at_reset["frames"] >= 1 and at_reset["note"] is None
