"""How long the matrix products of one MoGlow training gradient take alone: a floor for the whole gradient.

    python benchmarks/product_bound.py --preset paper --batch 100 --out benchmarks/results/product_bound_paper.json
    taskset -c 0 python benchmarks/product_bound.py --preset paper --set hidden=128 --set flow_steps=8 --batch 16

Every matrix product of the gradient (LSTM conditioner; forward, weight gradients, input gradients; none for
the conditioning input, which is data) is timed alone at its own shape and layout, after warm-up, and summed
with its count: K steps, and T iterations for the products inside the time loops (timed as the loop itself,
with a ``tanh`` so the loop cannot be folded away). The sum is what the gradient would take if it did nothing
but its products, one after another, each at the rate it gets alone on this machine now (at tiny sizes each
call's dispatch overhead dominates and the sum can exceed the gradient: it is a floor only for real sizes). The real gradient
(``jax.grad`` of ``moglow.nll`` with a data-dropout mask) is timed in the same run, next to the machine's
2048^3 float32 matrix-multiply rate, so the share of time outside the products is stated.

The second command is the per-device view of the default H 128 training step (two XLA devices, batch 16 each,
one core each). ``--batch`` is the batch of one gradient.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def product_flops(kind: str, args, frames: int) -> float:
    """FLOPs (multiply-adds x 2) of one call, from the argument shapes: ``mm`` is ``x @ w``, ``wt`` is ``x^T dy``,
    ``loop`` is ``frames`` products ``(B, m) @ (m, n)``."""
    a, b = args[0].shape, args[1].shape
    if kind in ("mm", "wt"):  # x (rows, in) with w (in, out), or x (rows, in) with dy (rows, out)
        return 2.0 * a[0] * a[1] * b[1]
    if kind == "loop":  # args (w (m, n), state (B, m))
        return 2.0 * frames * b[0] * a[0] * a[1]
    raise ValueError(kind)


def products(cfg, batch: int, frames: int):
    """``(name, count, kind, fn, args)`` for every matrix product of one training gradient, in the code's layouts
    (``kind`` as in :func:`product_flops`)."""
    import jax
    import jax.numpy as jnp
    from jax import lax

    h, g, t = cfg.hidden, 4 * cfg.hidden, frames
    n = t * batch
    d, dc, da, do = cfg.pose_dim, cfg.cond_dim, cfg.split, cfg.out_dim
    k, layers = cfg.flow_steps, cfg.num_layers
    key = jax.random.PRNGKey(0)
    r = lambda *s: jax.random.normal(key, s, jnp.float32)
    mm = lambda x, w: x @ w
    w_t = lambda x, dy: x.T @ dy  # the weight gradient on flattened (rows, .) operands, as layers.flat_weight_gradient

    def loop_forward(w, h0):
        return lax.scan(lambda hh, _: (jnp.tanh(hh @ w)[:, :h], None), h0, None, length=t)[0]

    def loop_backward(w, d0):
        return lax.scan(lambda dd, _: (jnp.tile(jnp.tanh(dd @ w), (1, 4)), None), d0, None, length=t)[0]

    return [
        ("forward: conditioning projection (N, cond) @ (cond, 4H)", k, "mm", mm, (r(n, dc), r(dc, g))),
        ("forward: z_a projection (N, D/2) @ (D/2, 4H)", k, "mm", mm, (r(n, da), r(da, g))),
        ("forward: inter-layer projection (N, H) @ (H, 4H)", k * (layers - 1), "mm", mm, (r(n, h), r(h, g))),
        ("forward: output layer (N, H) @ (H, out)", k, "mm", mm, (r(n, h), r(h, do))),
        ("forward: LU map (N, D) @ (D, D)", k, "mm", mm, (r(n, d), r(d, d))),
        ("forward: recurrent loop, T x (B, H) @ (H, 4H)", k * layers, "loop", loop_forward, (r(h, g) * 0.01, r(batch, h))),
        ("backward: recurrent loop, T x (B, 4H) @ (4H, H)", k * layers, "loop", loop_backward, (r(g, h) * 0.01, r(batch, g))),
        ("backward: output layer dh (N, out) @ (out, H)", k, "mm", mm, (r(n, do), r(do, h))),
        ("backward: output layer dW (H, N) @ (N, out)", k, "wt", w_t, (r(n, h), r(n, do))),
        ("backward: recurrent dW (H, N) @ (N, 4H)", k * layers, "wt", w_t, (r(n, h), r(n, g))),
        ("backward: inter-layer dW (H, N) @ (N, 4H)", k * (layers - 1), "wt", w_t, (r(n, h), r(n, g))),
        ("backward: inter-layer dx (N, 4H) @ (4H, H)", k * (layers - 1), "mm", mm, (r(n, g), r(g, h))),
        ("backward: conditioning dW (cond, N) @ (N, 4H)", k, "wt", w_t, (r(n, dc), r(n, g))),
        ("backward: z_a dW (D/2, N) @ (N, 4H)", k, "wt", w_t, (r(n, da), r(n, g))),
        ("backward: z_a dx (N, 4H) @ (4H, D/2)", k, "mm", mm, (r(n, g), r(g, da))),
        ("backward: LU map dx and dW (N, D) @ (D, D), (D, N) @ (N, D)", 2 * k, "mm", mm, (r(n, d), r(d, d))),
    ]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="paper")
    p.add_argument("--set", action="append", default=[], help="model override key=value (hidden=128, ...)")
    p.add_argument("--batch", type=int, default=100, help="batch of one gradient")
    p.add_argument("--frames", type=int, default=70, help="predicted frames per window")
    p.add_argument("--repeats", type=int, default=9)
    p.add_argument("--out", type=Path, default=None, help="JSON output file")
    args = p.parse_args()
    import jax
    from harness import result as report
    from harness import summary, timed, write
    from run import matmul_gflops, model_cfg, random_model, train_flops_per_frame

    from moglow_jax.models import moglow

    cfg = model_cfg(args.preset, args.set)
    if cfg.network != "lstm":
        raise SystemExit(f"product_bound: only the LSTM conditioner is listed, got network={cfg.network!r}")
    rows, floor = [], 0.0
    for name, count, kind, fn, fn_args in products(cfg, args.batch, args.frames):
        if count == 0:
            continue
        f = jax.jit(fn)
        jax.block_until_ready(f(*fn_args))
        s = statistics.median(timed(f, *fn_args, repeats=args.repeats))
        floor += count * s
        gflops = product_flops(kind, fn_args, args.frames) / s / 1e9
        rows.append({"product": name, "count": count, "seconds_each": s, "seconds_total": count * s, "gflops": gflops})
        print(f"{s * 1e3:9.2f} ms x {count:4d} = {count * s:7.3f} s  {gflops:5.0f} GFLOP/s  {name}", flush=True)

    n = args.frames + cfg.tau + cfg.lookahead
    key = jax.random.PRNGKey(0)
    poses, controls, params = random_model(cfg, args.batch, args.frames)
    keep = moglow.dropout_mask(cfg, key, args.batch, n)
    grad = jax.jit(jax.value_and_grad(lambda q: moglow.nll(cfg, q, poses, controls, pose_keep=keep)))
    jax.block_until_ready(grad(params))
    whole = summary(timed(grad, params, repeats=max(3, args.repeats // 3)))
    rate = matmul_gflops()
    result = {
        "model": cfg.to_dict(), "batch": args.batch, "frames": args.frames,
        "matmul_gflops_2048": rate, "products": rows, "products_alone_s": floor, "gradient": whole,
        "share_outside_products": 1.0 - floor / whole["median_s"],
        "gradient_gflops": train_flops_per_frame(cfg) * args.batch * args.frames / whole["median_s"] / 1e9,
    }
    print(f"products alone {floor:.3f} s; whole gradient {whole['median_s']:.3f} s (median of {whole['n']}); "
          f"2048^3 matmul {rate:.0f} GFLOP/s")
    write(args.out, report(result), indent=2)


if __name__ == "__main__":
    main()
