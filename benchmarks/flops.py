"""Matrix-product FLOPs of a JAX function, counted from its jaxpr (any conditioner, no formula per network).

Every ``dot_general`` counts ``2 x (output elements) x (contracted length)``; every ``conv_general_dilated``
``2 x (output elements) x (kernel elements per output channel)``. A ``scan`` body counts ``length`` times, a
``cond`` its costliest branch, and calls (``pjit``, ``custom_jvp``/``custom_vjp``, ``remat``) their body. A
``while`` loop, whose trip count is not static, is refused rather than guessed. Elementwise work is not
counted: the figure is the work a matrix-product peak applies to.
"""

from __future__ import annotations

import math

import jax
import jax.extend.core as jex


def _sub_jaxprs(value):
    if isinstance(value, jex.ClosedJaxpr):
        yield value.jaxpr
    elif isinstance(value, jex.Jaxpr):
        yield value
    elif isinstance(value, (tuple, list)):
        for v in value:
            yield from _sub_jaxprs(v)


def jaxpr_matmul_flops(jaxpr) -> float:
    total = 0.0
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        if name == "dot_general":
            (lhs_contract, _), _ = eqn.params["dimension_numbers"]
            lhs = eqn.invars[0].aval.shape
            out = math.prod(eqn.outvars[0].aval.shape)
            total += 2.0 * out * math.prod(lhs[i] for i in lhs_contract)
        elif name == "conv_general_dilated":
            rhs = eqn.invars[1].aval.shape
            out_channels = rhs[eqn.params["dimension_numbers"].rhs_spec[0]]
            total += 2.0 * math.prod(eqn.outvars[0].aval.shape) * math.prod(rhs) / out_channels
        elif name == "scan":
            total += eqn.params["length"] * jaxpr_matmul_flops(eqn.params["jaxpr"].jaxpr)
        elif name == "cond":
            total += max(jaxpr_matmul_flops(b.jaxpr) for b in eqn.params["branches"])
        elif name == "while":
            raise ValueError("matmul_flops: a while loop has no static trip count")
        else:
            for value in eqn.params.values():
                for sub in _sub_jaxprs(value):
                    total += jaxpr_matmul_flops(sub)
    return total


def matmul_flops(fn, *args) -> float:
    """Matrix-product FLOPs of one call ``fn(*args)`` (traced, not run)."""
    return jaxpr_matmul_flops(jax.make_jaxpr(fn)(*args).jaxpr)
