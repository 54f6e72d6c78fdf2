"""Subprocess entry for the distributed tests: train a few steps, write the final params (process 0)."""

import os
import sys

import jax
import numpy as np

from moglow_jax.runs import build_config
from moglow_jax.training import devices, trainer

if __name__ == "__main__":
    run_dir, out, data = sys.argv[1], sys.argv[2], sys.argv[3]
    overrides = sys.argv[4:]
    if os.environ.get("MOGLOW_TEST_CPU_DEVICES"):
        assert devices.split_cpu_into_devices(int(os.environ["MOGLOW_TEST_CPU_DEVICES"])) > 1
    devices.initialize_distributed()
    cfg = build_config("tiny", overrides)
    result = trainer.train(cfg, run_dir, data, progress=False)
    params = jax.tree_util.tree_leaves(result["state"]["params"])
    if jax.process_index() == 0:
        np.savez(out, *[np.asarray(jax.device_get(p)) for p in params], loss=result["loss"], devices=len(jax.devices()))
