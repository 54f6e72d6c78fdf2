"""The benchmark scripts' bookkeeping (no timings: those belong in benchmarks/, not in tests)."""

import importlib.util
import sys
from pathlib import Path

import pytest

from moglow_jax.models import moglow

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name):
    sys.path.insert(0, str(BENCHMARKS))
    try:
        spec = importlib.util.spec_from_file_location(f"_bench_{name}", BENCHMARKS / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    finally:
        sys.path.remove(str(BENCHMARKS))


@pytest.mark.parametrize("overrides", [{"hidden": 16, "flow_steps": 2}, {"hidden": 8, "flow_steps": 3, "num_layers": 3, "tau": 4},
                                       {"hidden": 12, "flow_steps": 1, "num_layers": 1, "lookahead": 2}])
def test_product_inventory_accounts_for_every_counted_flop(overrides):
    # product_bound times each product of a training gradient; its list must hold exactly the FLOPs that the
    # harness counts from the shapes (run.train_flops_per_frame), or the floor it reports is not the gradient's.
    bound, run = _load("product_bound"), _load("run")
    cfg = moglow.preset("paper", **overrides)
    batch, frames = 3, 5
    listed = sum(count * bound.product_flops(kind, args, frames)
                 for _, count, kind, _, args in bound.products(cfg, batch, frames))
    assert listed == pytest.approx(run.train_flops_per_frame(cfg) * batch * frames, rel=1e-12)


@pytest.mark.parametrize("network", ["lstm", "gru", "ff"])
def test_flops_counted_from_the_jaxpr_equal_the_shape_formula(network):
    # The count the harness uses for every conditioner (flops.py) against the hand formula where one exists:
    # per frame they agree exactly; what remains is per window, the K steps' LU weights (W = P L U: two d^3 products).
    flops, run = _load("flops"), _load("run")
    cfg = moglow.preset("paper", hidden=16, flow_steps=2, network=network)
    poses, controls, params = run.random_model(cfg, 3, 5)
    counted = flops.matmul_flops(lambda p: moglow.nll(cfg, p, poses, controls), params)
    lu = cfg.flow_steps * 2 * 2 * cfg.pose_dim**3
    assert counted == pytest.approx(run.flops_per_frame(cfg) * 3 * 5 + lu, rel=1e-12)


def test_harness_alternates_pairs_and_writes_one_schema(tmp_path):
    harness = _load("harness")
    calls = []
    times = harness.alternating({"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, pairs=4, warmup=1)
    assert calls == ["a", "b"] + ["a", "b", "b", "a", "a", "b", "b", "a"]  # one warm-up each, then ABBA
    assert [len(t) for t in times.values()] == [4, 4] and all(t > 0 for t in times["a"] + times["b"])
    ratio = harness.paired_ratio([2.0, 4.0, 6.0], [1.0, 2.0, 2.0])
    assert ratio["median"] == pytest.approx(2.0) and ratio["pairs"] == 3 and ratio["p25"] <= 2.0 <= ratio["p75"]
    report = harness.result({"x": 1})
    assert set(report) == {"machine", "commit", "command", "date", "figures"} and report["figures"] == {"x": 1}
    assert report["machine"]["cores"] >= 1 and len(report["commit"].split("-")[0]) == 40
    harness.write(tmp_path / "r.json", report)
    import json

    assert json.loads((tmp_path / "r.json").read_text()) == report


def test_every_result_file_has_the_schema():
    import json

    for path in sorted((BENCHMARKS / "results").glob("*.json")):
        assert set(json.loads(path.read_text())) == {"machine", "commit", "command", "date", "figures"}, path.name


def test_benchmark_scripts_leave_sys_path_alone():
    for path in BENCHMARKS.glob("*.py"):
        assert "sys.path" not in path.read_text(), path.name
