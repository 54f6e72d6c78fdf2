"""Property tests over every bijector: exactness of inverse and log-determinant, in float64.

Tolerances: round trips 1e-10 relative, log-determinants 1e-8 (absolute, values are O(1..100)).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from moglow_jax import flows

from .conftest import x64_context
from .helpers import perturb


def distrax_affine(p):
    """A distrax elementwise bijector from the conditioner's output ``(..., n, 2)`` (a transformer's ``make``)."""
    import distrax

    return distrax.ScalarAffine(shift=p[..., 0], log_scale=p[..., 1])


# name -> (builder(dim, context_dim) -> bijector, uses_context)
BIJECTORS = {
    "actnorm": (lambda d, c: flows.ActNorm(d), False),
    "lu_linear": (lambda d, c: flows.LULinear(d), False),
    "full_linear": (lambda d, c: flows.FullLinear(d), False),
    "reverse": (lambda d, c: flows.Permute.reverse(d), False),
    "shuffle": (lambda d, c: flows.Permute.shuffle(d, seed=3), False),
    "coupling_sigmoid": (lambda d, c: flows.AffineCoupling.with_mlp(d, c, (16,)), True),
    "coupling_exp": (lambda d, c: flows.AffineCoupling.with_mlp(d, c, (16,), scale_kind="exp"), True),
    "coupling_additive": (lambda d, c: flows.AffineCoupling.with_mlp(d, c, (16,), scale_kind="additive"), True),
    "coupling_spline": (lambda d, c: flows.Coupling.with_mlp(d, flows.RationalQuadraticSpline(4, 3.0), c, (16,)), True),
    "coupling_distrax": (lambda d, c: flows.Coupling.with_mlp(d, flows.DistraxTransformer(distrax_affine, 2), c, (16,)),
                         True),
    "invert_coupling": (lambda d, c: flows.Invert(flows.AffineCoupling.with_mlp(d, c, (16,))), True),
    "chain": (
        lambda d, c: flows.Chain(
            [flows.ActNorm(d), flows.Permute.reverse(d), flows.AffineCoupling.with_mlp(d, c, (16,)), flows.LULinear(d)]
        ),
        True,
    ),
    "glow_stack": (lambda d, c: flows.glow(d, 3, c, hidden=(8,)), True),
}

#: (dim, batch shape, context dim): a small fixed set, so each check compiles once per shape (the values drawn
#: per example are the seed: data, context and parameter perturbation). Odd and even dims, one and two batch
#: axes (a coupling needs dim >= 2; the pose size is checked by test_paper_size_float32_round_trip).
SHAPES = [(2, (3,), 1), (7, (2, 2), 3)]

shapes = st.fixed_dictionaries({"shape": st.sampled_from(SHAPES), "seed": st.integers(0, 2**16)}).map(
    lambda d: {"dim": d["shape"][0], "batch": d["shape"][1], "context_dim": d["shape"][2], "seed": d["seed"]})


@functools.cache
def compiled(name, dim, c):
    """The bijector and its jitted init and checks, built once per (bijector, shape)."""
    build, uses_context = BIJECTORS[name]
    bij = build(dim, c if uses_context else 0)
    init = jax.jit(lambda k, x, c, kp: perturb(bij.init(k, x, c), kp))
    checks = jax.jit(lambda p, x, c, zl: all_checks(bij, p, x, c, zl))
    return bij, init, checks


def make_case(name, draw):
    _, uses_context = BIJECTORS[name]
    dim, batch, c = draw["dim"], draw["batch"], draw["context_dim"]
    bij, init, _ = compiled(name, dim, c)
    k_x, k_c, k_init, k_p = jax.random.split(jax.random.PRNGKey(draw["seed"]), 4)
    x = 2.0 * jax.random.normal(k_x, batch + (dim,), jnp.float64) + 0.5
    ctx = jax.random.normal(k_c, batch + (c,), jnp.float64) if uses_context else None
    # Data-dependent init on a batch of 32 from the same distribution (a batch of one has no variance).
    x_init = 2.0 * jax.random.normal(k_init, (32, dim), jnp.float64) + 0.5
    c_init = jax.random.normal(k_init, (32, c), jnp.float64) if uses_context else None
    params = init(k_init, x_init, c_init, k_p)
    return bij, params, x, ctx


def per_example_logdet(fn, params, x, ctx):
    """log|det J| by autodiff, one example at a time."""
    flat_x = x.reshape(-1, x.shape[-1])
    flat_c = None if ctx is None else ctx.reshape(-1, ctx.shape[-1])

    def single(xi, ci):
        return fn(params, xi, ci)[0]

    jac = jax.vmap(jax.jacfwd(single), in_axes=(0, None if ctx is None else 0))(flat_x, flat_c)
    _, logdet = jnp.linalg.slogdet(jac)  # a singular Jacobian gives -inf and fails the comparison
    return logdet.reshape(x.shape[:-1])


def assert_rel(actual, desired, rtol):
    """Norm-wise relative closeness: max|a - d| <= rtol * max(1, max|d|)."""
    actual, desired = np.asarray(actual), np.asarray(desired)
    assert actual.shape == desired.shape, (actual.shape, desired.shape)
    err = np.max(np.abs(actual - desired), initial=0.0)
    bound = rtol * max(1.0, np.max(np.abs(desired), initial=0.0))
    assert err <= bound, f"max error {err:.3e} > {bound:.3e}"


def all_checks(bij, params, x, ctx, z_latent):
    """Everything the property test compares, computed in one jitted function (one compile per shape)."""
    z, ld_inv = bij.inverse(params, x, ctx)
    x_back, ld_fwd = bij.forward(params, z, ctx)
    x2, ld_fwd2 = bij.forward(params, z_latent, ctx)
    z2, ld_inv2 = bij.inverse(params, x2, ctx)
    flat_x = x.reshape(-1, x.shape[-1])
    flat_c = None if ctx is None else ctx.reshape(-1, ctx.shape[-1])
    c_axis = None if ctx is None else 0
    z_v, ld_v = jax.vmap(lambda xi, ci: bij.inverse(params, xi, ci), in_axes=(0, c_axis))(flat_x, flat_c)
    grads = jax.grad(lambda p: -jnp.sum(flows.log_prob(bij, p, x, ctx)))(params)
    return {
        "z": z, "ld_inv": ld_inv, "x_back": x_back, "ld_fwd": ld_fwd, "x2": x2, "ld_fwd2": ld_fwd2, "z2": z2,
        "ld_inv2": ld_inv2, "jac_inv": per_example_logdet(bij.inverse, params, x, ctx),
        "jac_fwd": per_example_logdet(bij.forward, params, z_latent, ctx),
        "z_vmap": z_v.reshape(z.shape), "ld_vmap": ld_v.reshape(ld_inv.shape),
        "ours": flows.log_prob(bij, params, x, ctx),
        "distrax": flows.as_distribution(bij, params, ctx, dtype=x.dtype).log_prob(x),
        "grads": grads,
    }


#: Composites of layers that are each checked at both shapes: checked at the odd dim with two batch axes only, so
#: that their (costly) checks compile once.
ONE_SHAPE = {"chain", "glow_stack", "coupling_distrax"}


@pytest.mark.parametrize("name", sorted(BIJECTORS))
@given(draw=shapes)
def test_bijector_properties(name, draw):
    if name in ONE_SHAPE:
        dim, batch, context_dim = SHAPES[1]
        draw = {**draw, "dim": dim, "batch": batch, "context_dim": context_dim}
    with x64_context():
        bij, params, x, ctx = make_case(name, draw)
        # A latent-scale point for the generative direction (data-scale inputs would be far out in the tails).
        z_latent = jax.random.normal(jax.random.PRNGKey(draw["seed"] + 1), x.shape, x.dtype)
        r = compiled(name, draw["dim"], draw["context_dim"])[2](params, x, ctx, z_latent)

        # Contract shapes.
        assert r["z"].shape == x.shape and r["ld_inv"].shape == x.shape[:-1]
        # Round trips, both ways (1e-10 relative).
        assert_rel(r["x_back"], x, 1e-10)
        assert_rel(r["z2"], z_latent, 1e-10)
        # Forward and inverse log-dets are negatives at corresponding points.
        assert_rel(r["ld_fwd"], -r["ld_inv"], 1e-10)
        assert_rel(r["ld_fwd2"], -r["ld_inv2"], 1e-10)
        # Against log|det J| from jacfwd + slogdet, per example (1e-8).
        assert_rel(r["ld_inv"], r["jac_inv"], 1e-8)
        assert_rel(r["ld_fwd2"], r["jac_fwd"], 1e-8)
        # vmap over examples equals the batched call.
        assert_rel(r["z_vmap"], r["z"], 1e-12)
        assert_rel(r["ld_vmap"], r["ld_inv"], 1e-12)
        # distrax's log_prob equals ours.
        assert_rel(r["distrax"], r["ours"], 1e-10)
        # Gradients are finite.
        assert all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree_util.tree_leaves(r["grads"]))
        # jit equals eager.
        z_eager, ld_eager = bij.inverse(params, x, ctx)
        assert_rel(z_eager, r["z"], 1e-12)
        assert_rel(ld_eager, r["ld_inv"], 1e-12)


@functools.cache
def stack_versions(dim, c):
    """Scanned, unrolled and chained versions of one 4-step Glow, compared in one jitted call per shape."""
    scanned = flows.glow(dim, 4, c, hidden=(8,))
    unrolled = flows.glow(dim, 4, c, hidden=(8,), unroll=True)
    chain = flows.Chain([scanned.step] * 4)

    @jax.jit
    def run(key, x, ctx):
        params = perturb(scanned.init(key, x, ctx), key)
        chain_params = tuple(jax.tree_util.tree_map(lambda a: a[k], params) for k in range(4))
        return [
            (scanned.inverse(params, x, ctx), unrolled.inverse(params, x, ctx), chain.inverse(chain_params, x, ctx)),
            (scanned.forward(params, x, ctx), unrolled.forward(params, x, ctx), chain.forward(chain_params, x, ctx)),
        ]

    return run


@given(draw=shapes)
def test_scanned_stack_equals_unrolled(draw):
    with x64_context():
        dim, c = draw["dim"], draw["context_dim"]
        key = jax.random.PRNGKey(draw["seed"])
        x = jax.random.normal(key, draw["batch"] + (dim,), jnp.float64)
        ctx = jax.random.normal(key, draw["batch"] + (c,), jnp.float64)
        for scan_out, unrolled_out, chain_out in stack_versions(dim, c)(key, x, ctx):
            for other in (unrolled_out, chain_out):
                np.testing.assert_allclose(scan_out[0], other[0], rtol=1e-12, atol=1e-12)
                np.testing.assert_allclose(scan_out[1], other[1], rtol=1e-12, atol=1e-12)


@given(draw=shapes)
def test_actnorm_init_normalises_the_batch(draw):
    with x64_context():
        dim = draw["dim"]
        x = 3.0 * jax.random.normal(jax.random.PRNGKey(draw["seed"]), (64, dim), jnp.float64) - 1.5
        layer = flows.ActNorm(dim)
        z, _ = layer.inverse(layer.init(None, x), x)
        np.testing.assert_allclose(jnp.mean(z, 0), 0.0, atol=1e-10)
        np.testing.assert_allclose(jnp.std(z, 0), 1.0, rtol=1e-5)  # eps=1e-6 on std of ~3


def test_glow_init_normalises_data_through_the_steps():
    """Data-dependent init runs in the normalising order: every actnorm sees its own input."""
    with x64_context():
        x = 5.0 * jax.random.normal(jax.random.PRNGKey(0), (256, 6), jnp.float64) + 2.0
        flow = flows.glow(6, 3, hidden=(8,), scale_kind="additive")
        z, _ = flow.inverse(flow.init(jax.random.PRNGKey(1), x), x)
        # Fresh additive couplings are identities and LU layers are rotations: the last actnorm's
        # white output is rotated, so z has zero mean and a mean square of exactly 1.
        np.testing.assert_allclose(jnp.mean(z, 0), 0.0, atol=1e-8)
        np.testing.assert_allclose(jnp.mean(z**2), 1.0, rtol=1e-5)


@functools.cache
def fresh_coupling(dim, c, kind):
    layer = flows.AffineCoupling.with_mlp(dim, c, (16,), scale_kind=kind)
    return jax.jit(lambda key, x, c: layer.inverse(layer.init(key, x, c), x, c))


@pytest.mark.parametrize("kind", ["sigmoid", "exp", "additive"])
@given(draw=shapes)
def test_fresh_coupling_is_identity_up_to_constant_scale(kind, draw):
    """Zero-initialised last layer: shift 0 and a constant scale (sigmoid(2) for the default)."""
    with x64_context():
        dim, c = draw["dim"], draw["context_dim"]
        key = jax.random.PRNGKey(draw["seed"])
        x = jax.random.normal(key, draw["batch"] + (dim,), jnp.float64)
        ctx = jax.random.normal(key, draw["batch"] + (c,), jnp.float64)
        z, ld = fresh_coupling(dim, c, kind)(key, x, ctx)
        s = {"sigmoid": jax.nn.sigmoid(2.0) + 1e-6, "exp": 1.0, "additive": 1.0}[kind]
        half = dim // 2
        np.testing.assert_array_equal(z[..., :half], x[..., :half])
        np.testing.assert_allclose(z[..., half:], x[..., half:] * s, rtol=1e-12)
        np.testing.assert_allclose(ld, (dim - half) * np.log(s), rtol=1e-12, atol=1e-12)


def test_lu_init_is_a_rotation_and_log_det_is_sum_log_abs_s(x64):
    layer = flows.LULinear(9)
    params = layer.init(jax.random.PRNGKey(0), jnp.zeros((2, 9)))
    w = layer.weight(params)
    np.testing.assert_allclose(w @ w.T, np.eye(9), atol=1e-12)
    p = perturb(params, jax.random.PRNGKey(1))
    np.testing.assert_allclose(jnp.linalg.slogdet(layer.weight(p))[1], jnp.sum(p["log_abs_s"]), rtol=1e-12)
    # Frozen leaves get exactly zero gradient.
    g = jax.grad(lambda q: jnp.sum(layer.inverse(q, jnp.ones((3, 9)))[0] ** 2))(p)
    # Exactly zero by construction (lax.stop_gradient), on any CPU.
    np.testing.assert_array_equal(g["permutation"], 0.0)
    np.testing.assert_array_equal(g["sign"], 0.0)
    mask = flows.trainable_mask(p)
    assert mask["lower"] and not mask["permutation"] and not mask["sign"]


def test_paper_size_float32_round_trip():
    """D = 63, K = 16 in float32: the round trip stays below 1e-4 relative."""
    dim, k, c = 63, 16, 20
    flow = flows.glow(dim, k, c, hidden=(64,))
    key = jax.random.PRNGKey(0)
    x = jax.random.normal(key, (32, dim)) * 2 + 1
    ctx = jax.random.normal(key, (32, c))
    params = perturb(flow.init(key, x, ctx), jax.random.PRNGKey(1), scale=0.05)
    z, _ = jax.jit(flow.inverse)(params, x, ctx)
    x_back, _ = jax.jit(flow.forward)(params, z, ctx)
    err = float(jnp.max(jnp.abs(x_back - x)) / jnp.max(jnp.abs(x)))
    assert err < 1e-4, err


@pytest.mark.parametrize("name", sorted(BIJECTORS))
def test_bad_input_raises_named_value_error(name):
    build, uses_context = BIJECTORS[name]
    bij = build(6, 2 if uses_context else 0)
    x = jnp.ones((3, 6))
    ctx = jnp.ones((3, 2)) if uses_context else None
    params = bij.init(jax.random.PRNGKey(0), x, ctx)
    with pytest.raises(ValueError, match=r"\(6,\)"):
        bij.inverse(params, jnp.ones((3, 5)), ctx)
    with pytest.raises(ValueError, match="floating"):
        bij.forward(params, jnp.ones((3, 6), jnp.int32), ctx)
    if uses_context:
        with pytest.raises(ValueError, match=r"context.*\(2,\)"):
            bij.inverse(params, x, jnp.ones((3, 4)))
        with pytest.raises(ValueError, match="context batch shape"):
            bij.inverse(params, x, jnp.ones((4, 2)))
        with pytest.raises(ValueError, match="needs a context"):
            bij.inverse(params, x, None)
    # Under jit the error is raised at trace time, not by XLA.
    with pytest.raises(ValueError, match=r"\(6,\)"):
        jax.jit(bij.inverse)(params, jnp.ones((3, 7)), ctx)
    # Parameters of a 6-dimensional layer given to a 5-dimensional one: the layer, the parameter, both shapes.
    if jax.tree_util.tree_leaves(params):
        other = build(5, 2 if uses_context else 0)
        for fn in (other.inverse, other.forward, jax.jit(other.inverse)):
            with pytest.raises(ValueError, match=r"\(dim=5\): parameter '[\w/]+' has shape \(.*\), the layer expects"):
                fn(params, jnp.ones((3, 5)), ctx)


def test_construction_and_parameter_errors_are_named(x64):
    with pytest.raises(ValueError, match="dim must be an integer >= 2"):
        flows.AffineCoupling.with_mlp(1)
    with pytest.raises(ValueError, match="dim must be an integer >= 2"):
        flows.glow(1, 2)
    with pytest.raises(ValueError, match="scale_kind must be 'sigmoid', 'exp' or 'additive'"):
        flows.AffineCoupling.with_mlp(4, scale_kind="softplus")
    x = jax.random.normal(jax.random.PRNGKey(0), (8, 4), jnp.float64)
    three = flows.glow(4, 3, hidden=(8,))
    params = three.init(jax.random.PRNGKey(1), x)
    # The Flax conditioner's parameters follow the data's dtype (float64 here), like every other layer's.
    assert {a.dtype for a in jax.tree_util.tree_leaves(params)} == {jnp.dtype("float64")}
    with pytest.raises(ValueError, match=r"ActNorm.inverse \(dim=5\): parameter 'bias' has shape \(4,\), the layer "
                                         r"expects \(5,\)"):
        flows.glow(5, 3, hidden=(8,)).inverse(params, jnp.ones((2, 5)))
    with pytest.raises(ValueError, match=r"stacked for \[3\] steps, the stack has num_steps=2"):
        flows.glow(4, 2, hidden=(8,)).inverse(params, x)
    with pytest.raises(ValueError, match="parameters are float64 but the input is float32"):
        three.inverse(params, x.astype(jnp.float32))
    with pytest.raises(ValueError, match="expected a tuple of 2 parameter entries"):
        flows.Chain([flows.ActNorm(4), flows.Permute.reverse(4)]).inverse((params,), x)
    with pytest.raises(ValueError, match="at least two examples"):
        flows.ActNorm(4).init(None, x[:1])
    with pytest.raises(ValueError, match="NaN or infinite"):
        flows.ActNorm(4).init(None, x.at[3, 1].set(jnp.nan))
    coupling = flows.AffineCoupling.with_mlp(4, context_dim=2, hidden=(8,))
    p = coupling.init(jax.random.PRNGKey(2), x, jnp.zeros((8, 2)))
    with pytest.raises(ValueError, match=r"context batch shape \(3,\) does not broadcast to the input's batch shape \(1,\)"):
        coupling.inverse(p, x[:1], jnp.zeros((3, 2)))


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_as_distribution_is_a_complete_distrax_distribution(dtype):
    with x64_context():
        dim, c = 5, 3
        flow = flows.glow(dim, 2, c, hidden=(8,))
        x = jax.random.normal(jax.random.PRNGKey(0), (4, dim), dtype)
        ctx = jax.random.normal(jax.random.PRNGKey(1), (4, c), dtype)
        params = flow.init(jax.random.PRNGKey(2), x, ctx)
        dist = flows.as_distribution(flow, params, ctx)
        assert dist.event_shape == (dim,) and dist.batch_shape == (4,) and dist.dtype == jnp.dtype(dtype)
        samples, log_p = dist.sample_and_log_prob(seed=jax.random.PRNGKey(3), sample_shape=(6,))
        assert samples.shape == (6, 4, dim) and log_p.shape == (6, 4) and samples.dtype == jnp.dtype(dtype)
        # Each sample's density is the flow's own, with the context of its batch entry.
        ours = flows.log_prob(flow, params, samples, jnp.broadcast_to(ctx, (6, 4, c)))
        np.testing.assert_allclose(log_p, ours, rtol=1e-5 if dtype == "float32" else 1e-12)
        np.testing.assert_allclose(dist.log_prob(samples), ours, rtol=1e-5 if dtype == "float32" else 1e-12)
        # A sample is the flow's forward map of a standard normal draw.
        unconditioned = flows.as_distribution(flows.glow(dim, 2, hidden=(8,)),
                                              flows.glow(dim, 2, hidden=(8,)).init(jax.random.PRNGKey(4), x))
        assert unconditioned.batch_shape == () and unconditioned.sample(seed=jax.random.PRNGKey(5)).shape == (dim,)
