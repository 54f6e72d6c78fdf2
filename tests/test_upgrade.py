"""Parameters saved by the version before the models were composed from moglow_jax.flows load, converted, and give
what that version computed from them (tests/fixtures/make_parameters_before_flows.py wrote them, float64)."""

from __future__ import annotations

import pickle
from pathlib import Path

import jax
import numpy as np
import pytest

from moglow_jax.models import fixed_glow as fg
from moglow_jax.models import moglow as mg
from moglow_jax.runs.config import TrainConfig

from .conftest import x64_context

SAVED = pickle.loads((Path(__file__).parent / "fixtures" / "parameters_before_flows.pkl").read_bytes())


@pytest.mark.parametrize("name", ["moglow_lstm", "moglow_gtcn"])
def test_moglow_parameters_of_the_earlier_layout_give_the_same_results(name):
    saved = SAVED[name]
    with x64_context():
        cfg = TrainConfig.from_dict({"model_type": "moglow", "model": saved["config"]}).model  # as config.json loads
        params = mg.upgrade_params(jax.tree_util.tree_map(jax.numpy.asarray, saved["params"]))
        assert set(params) == set(mg.STEP_NAMES) and mg.upgrade_params(params) is params
        poses, controls = saved["poses"], saved["controls"]
        np.testing.assert_allclose(float(mg.nll(cfg, params, poses, controls)), saved["nll"], rtol=1e-12)
        np.testing.assert_allclose(mg.encode(cfg, params, poses, controls), saved["z"], rtol=1e-10, atol=1e-10)
        got = mg.sample(cfg, params, jax.random.PRNGKey(3), controls, poses[:, :2], 0.8, 7)
        np.testing.assert_allclose(got, saved["sample"], rtol=1e-10, atol=1e-10)


def test_fixed_length_parameters_of_the_earlier_layout_give_the_same_results():
    saved = SAVED["fixed"]
    with x64_context():
        cfg = TrainConfig.from_dict({"model_type": "fixed", "model": saved["config"]}).model
        params = fg.upgrade_params(jax.tree_util.tree_map(jax.numpy.asarray, saved["params"]))
        np.testing.assert_allclose(float(fg.nll(cfg, params, saved["poses"], saved["controls"])), saved["nll"], rtol=1e-12)
        got = fg.sample(cfg, params, jax.random.PRNGKey(3), saved["controls"], 0.8)
        np.testing.assert_allclose(got, saved["sample"], rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("name", ["moglow_lstm", "moglow_gtcn", "fixed"])
def test_the_same_seed_initialises_the_same_parameters_as_before(name):
    saved = SAVED[name]
    model = fg if name == "fixed" else mg
    with x64_context():
        cfg = TrainConfig.from_dict({"model_type": "fixed" if name == "fixed" else "moglow", "model": saved["config"]}).model
        fresh = model.init(cfg, jax.random.PRNGKey(0), saved["poses"], saved["controls"], dtype=jax.numpy.float64)
        before = model.upgrade_params(saved["init"])
        assert jax.tree_util.tree_structure(fresh) == jax.tree_util.tree_structure(before)
        for a, b in zip(jax.tree_util.tree_leaves(fresh), jax.tree_util.tree_leaves(before)):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_a_run_saved_in_the_earlier_layout_loads_converted_and_refuses_to_resume(tmp_path):
    import orbax.checkpoint as ocp

    from moglow_jax.data.dataset import Normaliser
    from moglow_jax.runs import Run, RunError, build_config

    saved = SAVED["moglow_lstm"]
    cfg = build_config("tiny", [f"{k}={v}" for k, v in saved["config"].items() if k in ("pose_dim", "control_dim")])
    d = saved["config"]["pose_dim"]
    run = Run(tmp_path / "run")
    run.create(cfg, Normaliser(np.zeros(d), np.ones(d), np.zeros(2), np.ones(2)), [f"j{i}" for i in range(d)], [-1] * d)
    manager = run.checkpoint_manager()
    manager.save(1, args=ocp.args.StandardSave({"params": saved["params"], "step": np.int32(1)}))
    manager.wait_until_finished()
    _, params, _ = run.load()
    assert set(params) == set(mg.STEP_NAMES)
    np.testing.assert_array_equal(params["coupling"]["conditioner"]["out"]["w"], saved["params"]["out"]["w"])
    with pytest.raises(RunError, match="earlier version"):
        run.restore_state({"params": mg.upgrade_params(saved["params"]), "step": np.int32(0)})
