"""Test helpers shared by several test modules."""

import os

import jax
import jax.numpy as jnp
import numpy as np

from moglow_jax.flows import FROZEN_KEYS


def perturb(params, key, scale=0.1):
    """Move every trainable leaf away from its init so that no test passes at an identity by luck.

    Random unit-triangular factors have inverses that grow exponentially with D unless their entries
    shrink like 1/sqrt(D), so LU triangles are perturbed on that scale (as training keeps them). Called eagerly, the
    noise is numpy's, seeded from ``key`` (eager jax.random draws would compile one program per leaf shape); under
    a trace (inside jit), jax.random's.
    """
    leaves, treedef = jax.tree_util.tree_flatten_with_path(params)
    traced = isinstance(key, jax.core.Tracer) or any(isinstance(leaf, jax.core.Tracer) for _, leaf in leaves)
    if traced:
        keys = jax.random.split(key, max(len(leaves), 1))
    else:
        rng = np.random.default_rng(np.asarray(key).ravel().tolist())
    out = []
    for i, (path, leaf) in enumerate(leaves):
        names = {getattr(p, "key", None) for p in path}
        if names & FROZEN_KEYS:
            out.append(leaf)
            continue
        s = scale / np.sqrt(leaf.shape[-1]) if names & {"lower", "upper"} else scale
        if traced:
            out.append(leaf + s * jax.random.normal(keys[i], leaf.shape, leaf.dtype))
        else:
            out.append(jnp.asarray(np.asarray(leaf) + (s * rng.standard_normal(leaf.shape)).astype(leaf.dtype)))
    return jax.tree_util.tree_unflatten(treedef, out)


def child_xla_flags() -> str:
    """The XLA flags a test's subprocess gets: this process's (``scripts/test`` sets cheaper compile settings),
    without a forced host device count (the subprocess chooses its own devices)."""
    return " ".join(f for f in os.environ.get("XLA_FLAGS", "").split()
                    if not f.startswith("--xla_force_host_platform_device_count"))


def child_env(**extra) -> dict:
    """A minimal environment for a test's subprocess: the system PATH, :func:`child_xla_flags`, an XLA compilation
    cache where the caller set one and this process's OpenBLAS settings (a machine that pins
    ``OPENBLAS_CORETYPE`` computes with that kernel: a child on another kernel rounds numpy's sums differently, and
    a run resumed across the two would not be bit-equal), plus ``extra``."""
    keep = ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS")
    inherited = {k: v for k, v in os.environ.items() if k in keep or k.startswith("OPENBLAS_")}
    return {"PATH": "/usr/bin:/bin", "XLA_FLAGS": child_xla_flags(), **inherited, **extra}
