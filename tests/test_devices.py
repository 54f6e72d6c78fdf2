"""Device set-up: the CPU split is honoured only before JAX starts its backends, and says so after."""

import subprocess
import sys

from .helpers import child_env


def test_cpu_split_before_and_after_the_backends_start():
    code = (
        "from moglow_jax.training import devices; import jax, jax.numpy as jnp\n"
        "print(devices.backends_initialized())\n"
        "print(devices.split_cpu_into_devices(2), len(jax.devices()))\n"  # before any operation: honoured
        "jnp.zeros(1)\n"
        "print(devices.backends_initialized(), devices.split_cpu_into_devices(3), len(jax.devices()))\n"
    )
    env = child_env(JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout.split()
    # The private query (the one place that reads jax._src) still exists in this JAX version: False, then True.
    assert out == ["False", "2", "2", "True", "0", "2"]
