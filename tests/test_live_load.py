"""The live server under load: 8 simultaneous viewers of the shipped ``cpu`` model on loopback, for 6.5 seconds.

The question is whether a 2-core machine serves 8 people at the run's frame rate (the clients in a process of their
own, as browsers would be); this checks the rate every client received and the model step's 99th percentile as the
server timed it, with a margin for a busy machine (the nominal rate is 20 frames a second, the bound on the step
25 ms against about 3 ms measured). ``benchmarks/live_clients.py`` measures the same against the number of clients.
"""

import pytest

from moglow_jax.live.character import LiveModel
from moglow_jax.live.load import run_clients
from moglow_jax.live.server import BackgroundServer, ServerSettings, create_app

pytest.importorskip("websockets.asyncio.client")


def test_eight_clients_each_get_the_runs_frame_rate():
    model = LiveModel.load("pretrained:cpu")
    assert model.fps == pytest.approx(20.0)
    with BackgroundServer(create_app(model, settings=ServerSettings(max_viewers=8))) as url:
        result = run_clients(url, clients=8, seconds=5.0, warmup_s=1.5, own_process=True)
    assert not result["errors"], result["errors"]
    assert min(result["fps"]) >= 18.0, result["fps"]
    assert result["step_ms_p99"] < 25.0, result
