"""Shared test settings: a derandomised hypothesis profile for CI, an x64 fixture, data location."""

import os
import warnings
from pathlib import Path

import jax
import pytest
from hypothesis import HealthCheck, Phase, settings

settings.register_profile(
    "ci",
    derandomize=True,
    deadline=None,
    max_examples=int(os.environ.get("HYPOTHESIS_MAX_EXAMPLES", "5")),
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    print_blob=True,
    # No shrinking in CI: a failure is reported at once with its (derandomised) example.
    phases=(Phase.explicit, Phase.reuse, Phase.generate),
)
settings.register_profile("dev", deadline=None, max_examples=50, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

warnings.filterwarnings("ignore", category=DeprecationWarning, module="tensorflow_probability")

ROOT = Path(__file__).resolve().parents[1]
DATA_DIR = Path(os.environ.get("MOGLOW_DATA", ROOT.parent / "shared" / "data" / "bandai-locomotion"))


def x64_context():
    """float64 for the duration of a block (jax >= 0.8 has jax.enable_x64; older: jax.experimental)."""
    if hasattr(jax, "enable_x64"):
        return jax.enable_x64(True)
    from jax.experimental import enable_x64  # pragma: no cover

    return enable_x64()


@pytest.fixture
def x64():
    with x64_context():
        yield


@pytest.fixture(scope="session")
def data_dir():
    """The shared mocap. Missing data skips locally, but fails when CI=true (never a silent pass in CI)."""
    if not (DATA_DIR / "splits" / "train.txt").exists():
        msg = f"motion data not found at {DATA_DIR} (set MOGLOW_DATA or place ../shared beside the repo)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    return DATA_DIR



@pytest.fixture(scope="session")
def feature_cache(tmp_path_factory):
    """One cache of featurised clips for every test that trains or evaluates (fresh per test session and worker,
    so the splits are featurised once, not once per module)."""
    return tmp_path_factory.mktemp("features")


#: Three training steps of the tiny preset at the smallest sizes: a run to read, sample and evaluate, not a model.
QUICK_RUN = ["steps=3", "batch_size=4", "window_frames=16", "max_clips=4", "hidden=8", "val_every=100", "val_windows=4",
             "checkpoint_every=100", "log_every=1"]


@pytest.fixture(scope="session")
def tiny_run(data_dir, feature_cache, tmp_path_factory):
    """``tiny_run(model_type)``: a :data:`QUICK_RUN` run of that model (MoGlow with two flow steps and a two-frame
    lookahead), trained once per test process on first use and shared by the tests that only read runs."""
    from moglow_jax import cli

    root = tmp_path_factory.mktemp("tiny_runs")
    runs = {}

    def get(model: str = "moglow"):
        if model not in runs:
            extra = ["flow_steps=2", "lookahead=2"] if model == "moglow" else []
            args = ["train", "--preset", "tiny", "--model-type", model, "--data", str(data_dir), "--run",
                    str(root / model), "--quiet"]
            with pytest.MonkeyPatch.context() as mp:
                mp.setenv("MOGLOW_CACHE", str(feature_cache))
                assert cli.main(args + sum((["--set", o] for o in QUICK_RUN + extra), [])) == 0
            runs[model] = root / model
        return runs[model]

    return get
