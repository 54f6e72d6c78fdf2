"""moglow-jax benchmark harness: training and sampling throughput, streaming latency, compile time, memory.

    python benchmarks/run.py --preset small --what all --out benchmarks/results/small.json
    python benchmarks/run.py --preset paper --what train --set hidden=128 --set flow_steps=8 --batch 32 --frames 70
    python benchmarks/run.py --preset small --what scaling --out benchmarks/results/scaling.json

Every figure is measured after warm-up, with ``block_until_ready``; compile time (lower + compile) is
reported separately. Each workload runs in a fresh subprocess so that its peak resident memory is its own.
See benchmarks/README.md for what each figure means.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import harness
from harness import summary, timed  # noqa: F401  (the workloads' timing, also used by product_bound.py)


class CpuUsage:
    """Process CPU time and page faults over a timed loop (``resource.getrusage``, all threads): per call, and how
    many cores were busy on average (user + system CPU time over wall time; thread pools that spin count as busy)."""

    def __enter__(self):
        self.start, self.t = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
        return self

    def __exit__(self, *exc):
        end, wall = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter() - self.t
        self.user, self.system = end.ru_utime - self.start.ru_utime, end.ru_stime - self.start.ru_stime
        self.faults, self.wall = end.ru_minflt - self.start.ru_minflt, wall

    def per_call(self, calls: int) -> dict:
        return {"cpu_user_s_per_call": self.user / calls, "cpu_system_s_per_call": self.system / calls,
                "minor_page_faults_per_call": self.faults / calls, "cores_busy": (self.user + self.system) / self.wall}


def matmul_gflops(n: int = 2048, repeats: int = 10) -> float:
    """The machine's own float32 matrix-multiply rate, measured now."""
    import jax
    import jax.numpy as jnp

    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
    f = jax.jit(lambda a: a @ a)
    jax.block_until_ready(f(a))
    return 2 * n**3 / statistics.median(timed(f, a, repeats=repeats)) / 1e9


def flops_per_frame(cfg) -> float:
    """Forward FLOPs of one frame through the K steps (multiply-adds x 2), from the shapes."""
    g = {"lstm": 4, "gru": 3, "ff": 1}[cfg.network]
    h, d = cfg.hidden, cfg.pose_dim
    in_dim = cfg.split + cfg.cond_dim
    if cfg.network == "ff":
        net = in_dim * h + h * h
    else:
        net = in_dim * g * h + h * g * h + (cfg.num_layers - 1) * 2 * h * g * h
    per_step = net + h * cfg.out_dim + d * d
    return 2.0 * cfg.flow_steps * per_step


def train_flops_per_frame(cfg) -> float:
    """Forward + backward FLOPs of one training frame: every product is done three times (forward, weight
    gradient, input gradient) except the conditioning part of the first layer, whose input (controls and
    past poses) needs no gradient: 3 x forward minus the one product never formed, ``g @ w_c^T``."""
    g = {"lstm": 4, "gru": 3, "ff": 1}[cfg.network]
    cond_product = 2.0 * cfg.flow_steps * cfg.cond_dim * g * cfg.hidden
    return 3 * flops_per_frame(cfg) - cond_product


def model_cfg(preset: str, overrides: list[str]):
    from moglow_jax.models import moglow

    cfg = moglow.preset(preset)
    for item in overrides:
        k, v = item.split("=", 1)
        cur = getattr(cfg, k)
        cfg = replace(cfg, **{k: type(cur)(v) if not isinstance(cur, bool) else v.lower() == "true"})
    return cfg


def random_model(cfg, batch: int, frames: int):
    """``(poses, controls, params)``: ``batch`` random windows of ``tau + frames + lookahead`` frames and the model
    initialised on them (fixed keys, so every script times the same inputs)."""
    import jax

    from moglow_jax.models import moglow

    n = frames + cfg.tau + cfg.lookahead
    key = jax.random.PRNGKey(0)
    poses = jax.random.normal(key, (batch, n, cfg.pose_dim))
    controls = jax.random.normal(jax.random.PRNGKey(1), (batch, n, cfg.control_dim))
    return poses, controls, jax.jit(lambda k: moglow.init(cfg, k, poses, controls))(key)


def build_train_step(cfg, batch: int, frames: int, params=None):
    """The compiled training step the trainer runs (data parallel over the process's CPU devices when there are
    several), its state and the batch of :func:`random_model` (``params``: start from these instead of its
    initialisation): ``(compiled, state, batch, lower_s, compile_s)``. ``compiled(state, batch)`` donates ``state``."""
    import jax
    import jax.numpy as jnp

    from moglow_jax.runs.config import TrainConfig
    from moglow_jax.training.optim import make_optimizer
    from moglow_jax.training.steps import data_parallel_step, make_train_step

    poses, controls, fresh = random_model(cfg, batch, frames)
    params = fresh if params is None else params
    key = jax.random.PRNGKey(0)
    opt = make_optimizer(1e-3, 1000, 1e-4, 5.0, 100.0)
    tc = TrainConfig(model_type="moglow", model=cfg)
    state = {"params": params, "opt_state": opt.init(params), "step": jnp.zeros((), jnp.int32), "key": key}
    b = {"poses": poses, "controls": controls}
    devices = jax.devices()
    if len(devices) > 1:  # as the trainer does: replicated state, the batch split over the devices
        step, rep, split = data_parallel_step(tc, opt, devices)
        state, b = jax.device_put(state, rep), jax.device_put(b, split)
    else:
        step = jax.jit(make_train_step(tc, opt), donate_argnums=0)
    t = time.perf_counter()
    lowered = step.lower(state, b)
    t_lower = time.perf_counter() - t
    t = time.perf_counter()
    compiled = lowered.compile()
    return compiled, state, b, t_lower, time.perf_counter() - t


def bench_train(cfg, batch: int, frames: int, steps: int) -> dict:
    import jax

    compiled, state, b, t_lower, t_compile = build_train_step(cfg, batch, frames)
    fpf = counted_train_flops_per_frame(cfg, state, b)  # before the first call donates the state
    state, loss, _ = compiled(state, b)  # warm-up
    jax.block_until_ready(loss)
    ts = []
    with CpuUsage() as usage:
        for _ in range(steps):
            t = time.perf_counter()
            state, loss, _ = compiled(state, b)
            jax.block_until_ready(loss)
            ts.append(time.perf_counter() - t)
    s = summary(ts)
    formula = {"train_flops_per_frame_formula": train_flops_per_frame(cfg)} if cfg.network in ("lstm", "gru", "ff") else {}
    return {"batch": batch, "frames": frames, "devices": len(jax.devices()), "lower_s": t_lower, "compile_s": t_compile, **s,
            **usage.per_call(steps),
            "frames_per_s": batch * frames / s["median_s"], "train_flops_per_frame": fpf, **formula,
            "achieved_gflops": fpf * batch * frames / s["median_s"] / 1e9}


def counted_train_flops_per_frame(cfg, state, batch: dict) -> float:
    """Matrix-product FLOPs of one training step per predicted frame, counted from the step's jaxpr on this state
    and batch (``flops.py``: any conditioner; the LU weights' products per window included)."""
    from flops import matmul_flops

    from moglow_jax.runs.config import TrainConfig
    from moglow_jax.training.optim import make_optimizer
    from moglow_jax.training.steps import make_train_step

    step = make_train_step(TrainConfig(model_type="moglow", model=cfg), make_optimizer(1e-3, 1000, 1e-4, 5.0, 100.0))
    b, n = batch["poses"].shape[:2]
    return matmul_flops(step, state, batch) / (b * (n - cfg.tau - cfg.lookahead))


def bench_sample(cfg, batch: int, frames: int, repeats: int) -> dict:
    import jax

    from moglow_jax.models import moglow

    key = jax.random.PRNGKey(0)
    n = cfg.tau + frames + cfg.lookahead
    poses = jax.random.normal(key, (batch, n, cfg.pose_dim))
    controls = jax.random.normal(jax.random.PRNGKey(1), (batch, n, cfg.control_dim))
    params = jax.jit(lambda k: moglow.init(cfg, k, poses, controls))(key)
    fn = jax.jit(lambda p, k, c, x0: moglow.sample(cfg, p, k, c, x0, 1.0, frames))
    t = time.perf_counter()
    compiled = fn.lower(params, key, controls, poses[:, : cfg.tau]).compile()
    t_compile = time.perf_counter() - t
    jax.block_until_ready(compiled(params, key, controls, poses[:, : cfg.tau]))
    with CpuUsage() as usage:
        s = summary(timed(compiled, params, key, controls, poses[:, : cfg.tau], repeats=repeats))
    fpf = flops_per_frame(cfg)
    return {"batch": batch, "frames": frames, "compile_s": t_compile, **s, **usage.per_call(repeats),
            "frames_per_s": batch * frames / s["median_s"],
            "ms_per_frame_step": 1000 * s["median_s"] / frames, "flops_per_frame": fpf,
            "achieved_gflops": fpf * batch * frames / s["median_s"] / 1e9}


def bench_stream(cfg, calls: int) -> dict:
    import jax

    from moglow_jax.models import moglow

    key = jax.random.PRNGKey(0)
    n = cfg.tau + 2 + cfg.lookahead
    poses = jax.random.normal(key, (1, n, cfg.pose_dim))
    controls = jax.random.normal(jax.random.PRNGKey(1), (1, n, cfg.control_dim))
    params = jax.jit(lambda k: moglow.init(cfg, k, poses, controls))(key)
    state = moglow.initial_state(cfg, poses[:, : cfg.tau], controls[:, : cfg.tau + cfg.lookahead])
    # The documented streaming loop: the generation plan is computed once, then passed to every step.
    plan = jax.block_until_ready(jax.jit(lambda p: moglow.generation_plan(cfg, p))(params))
    step = jax.jit(lambda p, s, c, k, plan: moglow.step(cfg, p, s, c, k, 1.0, plan), donate_argnums=1)
    control = controls[:, -1]
    keys = jax.random.split(key, calls + 5)
    t = time.perf_counter()
    compiled = step.lower(params, state, control, keys[0], plan).compile()
    t_compile = time.perf_counter() - t
    for i in range(5):
        pose, state = compiled(params, state, control, keys[i], plan)
    jax.block_until_ready(pose)
    ts = []
    with CpuUsage() as usage:
        for i in range(calls):
            t = time.perf_counter()
            pose, state = compiled(params, state, control, keys[5 + i], plan)
            jax.block_until_ready(pose)
            ts.append(time.perf_counter() - t)
    s = summary(ts)
    return {"compile_s": t_compile, **s, **usage.per_call(calls), "median_ms": 1000 * s["median_s"], "p99_ms": 1000 * s["p99_s"]}


def child(args) -> dict:
    from moglow_jax.training import devices

    cfg = model_cfg(args.preset, args.set)
    if args.what == "train":  # before any JAX operation, as the CLI does
        devices.split_cpu_into_devices(devices.cpu_devices_for(args.batch, args.devices, hidden=cfg.hidden))
    import jax

    from moglow_jax.models import moglow

    n = cfg.tau + cfg.lookahead + 2  # two predicted frames: actnorm's init needs two examples
    shapes = jax.eval_shape(lambda: moglow.init(cfg, jax.random.PRNGKey(0), jax.numpy.zeros((1, n, cfg.pose_dim)),
                                                jax.numpy.zeros((1, n, cfg.control_dim))))
    out = {"workload": args.what, "config": cfg.to_dict(), "parameters": moglow.count_parameters(shapes)}
    if args.what == "train":
        out["result"] = bench_train(cfg, args.batch, args.frames, args.repeats)
    elif args.what == "sample":
        out["result"] = bench_sample(cfg, args.batch, args.frames, args.repeats)
    elif args.what == "stream":
        out["result"] = bench_stream(cfg, args.calls)
    elif args.what == "matmul":
        out["result"] = {"gflops": matmul_gflops()}
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def run_child(preset, what, overrides, hugepages_on: bool = True, **kw) -> dict:
    """One workload in a fresh subprocess; ``hugepages_on``: with huge pages for XLA's buffers, as the
    ``moglow-jax`` command runs (see :mod:`moglow_jax.hugepages`)."""
    cmd = [sys.executable, __file__, "--child", "--preset", preset, "--what", what]
    for o in overrides:
        cmd += ["--set", o]
    for k, v in kw.items():
        cmd += [f"--{k}", str(v)]
    from moglow_jax import hugepages

    env = hugepages.environment(dict(os.environ), enable=hugepages_on)
    res = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if res.returncode != 0:
        raise RuntimeError(f"benchmark child failed: {' '.join(cmd)}\n{res.stderr[-3000:]}")
    result = json.loads(res.stdout.strip().splitlines()[-1])
    print(json.dumps({k: v for k, v in result.items() if k != "config"}), file=sys.stderr)
    return result


def scaling(preset, overrides, repeats, devices="auto", hugepages_on: bool = True) -> dict:
    common = {"repeats": repeats, "devices": devices, "hugepages_on": hugepages_on}
    return {
        "window": [run_child(preset, "train", overrides, batch=32, frames=f, **common) for f in (35, 70, 140)],
        "batch": [run_child(preset, "train", overrides, batch=b, frames=70, **common) for b in (16, 32, 100)],
        "flow_steps": [run_child(preset, "train", [*overrides, f"flow_steps={k}"], batch=32, frames=70, **common)
                      for k in (4, 8, 16)],
    }


def plot_scaling(rows: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(15, 3.3))
    for ax, (key, label, xs) in zip(axes, [("window", "window (frames)", [35, 70, 140]), ("batch", "batch", [16, 32, 100]),
                                            ("flow_steps", "K (flow steps)", [4, 8, 16])]):
        ax.plot(xs, [r["result"]["median_s"] for r in rows[key]], "o-")
        ax.set_xlabel(label)
        ax.set_ylabel("train step (s)")
        ax.grid(alpha=0.3)
    axes[3].plot([4, 8, 16], [r["result"]["compile_s"] + r["result"]["lower_s"] for r in rows["flow_steps"]], "o-")
    axes[3].set_xlabel("K (flow steps)")
    axes[3].set_ylabel("trace + compile (s)")
    axes[3].set_ylim(bottom=0)
    axes[3].grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="small", help="tiny, small or paper (MoGlow presets)")
    p.add_argument("--set", action="append", default=[], help="model override key=value (hidden=128, flow_steps=8, ...)")
    p.add_argument("--what", default="all", help="train, sample, stream, scaling or all")
    p.add_argument("--out", default=None, help="JSON output file")
    p.add_argument("--batch", type=int, default=32, help="training batch (train)")
    p.add_argument("--frames", type=int, default=70, help="predicted frames per window (train) or sampled frames (sample)")
    p.add_argument("--repeats", type=int, default=10, help="timed repetitions after warm-up")
    p.add_argument("--calls", type=int, default=300, help="streaming calls timed")
    p.add_argument("--sample-batches", default="1,100", help="batches for the sampling benchmark")
    p.add_argument("--devices", default="auto", help="training: CPU devices for data parallelism, as `moglow-jax train "
                   "--cpu-devices` (default auto, the same rule; 1: a single device)")
    p.add_argument("--hugepages", choices=("on", "off"), default="on",
                   help="run the workloads with transparent huge pages for XLA's buffers, as `moglow-jax` does "
                        "(default on; a no-op where unsupported, see moglow_jax.hugepages)")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        print(json.dumps(child(args)))
        return
    from moglow_jax import hugepages
    from moglow_jax.models import moglow  # noqa: F401  (fail early on a bad install)

    pages_on = args.hugepages == "on"
    pages = {"requested": args.hugepages, "thp_mode": hugepages.thp_mode(),
             "applied": hugepages.active(hugepages.environment(enable=pages_on))}
    result = {"hugepages": pages, "preset": args.preset, "overrides": args.set}
    result["matmul_f32_gflops"] = run_child(args.preset, "matmul", args.set, pages_on)["result"]["gflops"]
    whats = ["train", "sample", "stream"] if args.what == "all" else [args.what]
    for what in whats:
        if what == "train":
            result["train"] = run_child(args.preset, "train", args.set, pages_on, batch=args.batch, frames=args.frames,
                                        repeats=args.repeats,
                                        devices=args.devices)
            r = result["train"]["result"]
            r["utilisation_of_matmul_peak"] = r["achieved_gflops"] / result["matmul_f32_gflops"]
        elif what == "sample":
            frames = max(args.frames, 200)
            repeats = max(2, args.repeats // 3)
            result["sample"] = [run_child(args.preset, "sample", args.set, pages_on, batch=int(b), frames=frames,
                                          repeats=repeats) for b in args.sample_batches.split(",")]
        elif what == "stream":
            result["stream"] = run_child(args.preset, "stream", args.set, pages_on, calls=args.calls)
        elif what == "scaling":
            result["scaling"] = scaling(args.preset, args.set, max(3, args.repeats // 2), args.devices, pages_on)
            if args.out:
                plot_scaling(result["scaling"], Path(args.out).with_suffix(".png"))
    harness.write(args.out, harness.result(result), indent=2)


if __name__ == "__main__":
    main()
