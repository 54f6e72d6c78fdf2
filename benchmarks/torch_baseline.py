"""The same MoGlow training step in PyTorch, timed against moglow-jax's on this machine, alternating in one process.

    .venv/bin/pip install torch          # benchmark-only; the library and its tests never import torch
    .venv/bin/python benchmarks/torch_baseline.py --preset paper --set hidden=128 --set flow_steps=8 --batch 32 --pairs 20
    .venv/bin/python benchmarks/torch_baseline.py --preset paper --batch 100 --pairs 4

The PyTorch reference's times are given for "a machine like this one", but this machine's speed drifts by
up to 2x between minutes (other tenants), so a ratio against figures measured elsewhere, or minutes apart, is
mostly noise. This script measures the ratio the way `paired_ab.py` compares two versions of our code: both
training steps in one process, timed call by call in alternating order (ABBA...), so drift hits both alike.

The PyTorch model is written here from the paper's maths with stock PyTorch layers (no code of the reference
implementation, which we do not read): per flow step an actnorm, an LU-parametrised 1x1 map and an affine
coupling whose conditioner is ``torch.nn.LSTM`` over ``concat(z_a, cond_t)`` plus a linear output layer, the
sigmoid scale, the data-dropout mask on every past-pose slot; the loss is the mean negative log-likelihood in
nats per dimension, and the step is backward, clipping (each entry to 5, then the global norm to 100) and Adam,
as `moglow_jax.training.optim.make_optimizer` (at a constant learning rate: the schedule costs nothing). As in
any straightforward PyTorch version, autograd forms the gradient of the LSTM's whole input, conditioning
included. It is a stand-in for the reference, not the reference: the README says so wherever its figures appear.

Before timing, the script loads the JAX model's parameters into the PyTorch model and checks that both give the
same loss and the same gradients on one batch with one dropout mask (float32; it stops if they differ by more
than the stated tolerance), so the two timed steps compute the same function.

Runs itself in a subprocess with the same huge-page setting the harness uses (``--hugepages``), which applies to
both libraries' allocations alike. ``--only torch`` / ``--only jax`` time one side alone; its peak resident memory
is an upper bound for that side (the process also holds the JAX parameters the PyTorch model was loaded from, and
both libraries' runtimes). ``--what conditioner`` times one flow step's LSTM conditioner, forward and backward,
instead of the whole step.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys

import harness
import run


def by_layer(params) -> dict:
    """A MoGlow parameter (or gradient) tree as ``actnorm``, ``linear``, ``net`` and ``out``, the names the
    PyTorch modules below are filled from."""
    return {"actnorm": params["actnorm"], "linear": params["linear"], **params["coupling"]["conditioner"]}

def _torch_model(cfg, jax_params):
    """A ``torch.nn.Module`` with the JAX model's parameters (copied), and its ``nll(poses, controls, keep)``."""
    import numpy as np
    import torch
    from torch import nn

    class Step(nn.Module):
        def __init__(self, p):
            super().__init__()
            p = by_layer(p)
            t = lambda a: torch.from_numpy(np.array(a, dtype=np.float32))
            d = cfg.pose_dim
            self.an_bias, self.an_logs = nn.Parameter(t(p["actnorm"]["bias"])), nn.Parameter(t(p["actnorm"]["logs"]))
            lu = p["linear"]
            self.register_buffer("perm", t(lu["permutation"]))
            self.register_buffer("sign", t(lu["sign"]))
            self.lower, self.upper = nn.Parameter(t(lu["lower"])), nn.Parameter(t(lu["upper"]))
            self.log_abs_s = nn.Parameter(t(lu["log_abs_s"]))
            self.register_buffer("eye", torch.eye(d))
            self.lstm = nn.LSTM(cfg.split + cfg.cond_dim, cfg.hidden, cfg.num_layers, batch_first=True)
            with torch.no_grad():
                for layer, lp in enumerate(p["net"]):
                    getattr(self.lstm, f"weight_ih_l{layer}").copy_(t(lp["w_ih"]).T)
                    getattr(self.lstm, f"weight_hh_l{layer}").copy_(t(lp["w_hh"]).T)
                    getattr(self.lstm, f"bias_ih_l{layer}").copy_(t(lp["b_ih"]))
                    getattr(self.lstm, f"bias_hh_l{layer}").copy_(t(lp["b_hh"]))
            self.out = nn.Linear(cfg.hidden, cfg.out_dim)
            with torch.no_grad():
                self.out.weight.copy_(t(p["out"]["w"]).T)
                self.out.bias.copy_(t(p["out"]["b"]))

        def forward(self, x, cond):
            x = (x + self.an_bias) * torch.exp(self.an_logs)
            lower = torch.tril(self.lower, -1) + self.eye
            upper = torch.triu(self.upper, 1) + torch.diag(self.sign * torch.exp(self.log_abs_s))
            x = x @ (self.perm @ lower @ upper).T
            z_a, x_b = x[..., : cfg.split], x[..., cfg.split :]
            h, _ = self.lstm(torch.cat([z_a, cond], dim=-1))
            out = self.out(h)
            scale = torch.sigmoid(out[..., 1::2] + 2.0) + 1e-6
            z_b = (x_b + out[..., 0::2]) * scale
            log_det = torch.log(scale).sum(-1) + self.an_logs.sum() + self.log_abs_s.sum()
            return torch.cat([z_a, z_b], dim=-1), log_det

    class MoGlowTorch(nn.Module):
        def __init__(self):
            super().__init__()
            k = cfg.flow_steps
            per_step = [{name: _index(value, i) for name, value in jax_params.items()} for i in range(k)]
            self.steps = nn.ModuleList([Step(p) for p in per_step])

        def nll(self, poses, controls, keep):
            b, n, d = poses.shape
            t = n - cfg.tau - cfg.lookahead
            past = torch.stack([poses[:, j : j + t] for j in range(cfg.tau)], dim=2) * keep[..., None]
            ctrl = torch.cat([controls[:, j : j + t] for j in range(cfg.tau + cfg.lookahead + 1)], dim=-1)
            cond = torch.cat([past.reshape(b, t, cfg.tau * d), ctrl], dim=-1)
            x = poses[:, cfg.tau : cfg.tau + t]
            log_det = torch.zeros(b, t)
            for step in self.steps:
                x, ld = step(x, cond)
                log_det = log_det + ld
            log_prob = -0.5 * (x * x).sum(-1) - 0.5 * d * float(np.log(2 * np.pi))
            return -(log_prob + log_det).mean() / d

    return MoGlowTorch()


def _index(tree, i):
    import jax

    return jax.tree_util.tree_map(lambda a: a[i], tree)


def check_same_function(cfg, model, jax_params, poses, controls, keep, rtol: float) -> dict:
    """Loss and gradients of both models on one batch and mask; raises if any differs by more than ``rtol``
    (relative to the largest magnitude of that array). The fresh model's output layers are zero, which would make
    every LSTM gradient zero, so the caller perturbs them first."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import torch

    from moglow_jax.models import moglow

    loss_j, g = jax.value_and_grad(lambda p: moglow.nll(cfg, p, poses, controls, pose_keep=keep))(jax_params)
    model.zero_grad(set_to_none=True)
    loss_t = model.nll(torch.from_numpy(np.asarray(poses)), torch.from_numpy(np.asarray(controls)),
                       torch.from_numpy(np.asarray(keep, np.float32)))
    loss_t.backward()
    pairs = {"loss": (float(loss_j), loss_t.item())}
    g = by_layer(g)
    last = cfg.num_layers - 1
    for k in (0, cfg.flow_steps - 1):
        s = model.steps[k]
        pairs[f"step {k} out.w"] = (g["out"]["w"][k], s.out.weight.grad.T)
        pairs[f"step {k} lstm w_hh layer {last}"] = (g["net"][last]["w_hh"][k], getattr(s.lstm, f"weight_hh_l{last}").grad.T)
        pairs[f"step {k} lstm w_ih layer 0"] = (g["net"][0]["w_ih"][k], s.lstm.weight_ih_l0.grad.T)
        pairs[f"step {k} actnorm logs"] = (g["actnorm"]["logs"][k], s.an_logs.grad)
        pairs[f"step {k} LU upper"] = (jnp.triu(g["linear"]["upper"][k], 1), torch.triu(s.upper.grad, 1))
    errors = {}
    for name, (a, b) in pairs.items():
        a, b = np.asarray(a, np.float64), np.asarray(b.detach().numpy() if hasattr(b, "detach") else b, np.float64)
        errors[name] = float(np.max(np.abs(a - b)) / max(np.max(np.abs(a)), 1e-30))
    worst = max(errors, key=errors.get)
    if errors[worst] > rtol:
        raise SystemExit(f"torch_baseline: the PyTorch model differs from moglow-jax in {worst}: relative error "
                         f"{errors[worst]:.2e} > {rtol:.0e}; not timing two different functions ({errors})")
    return errors


def child(args) -> dict:
    from moglow_jax.training import devices

    cfg = run.model_cfg(args.preset, args.set)
    if cfg.network != "lstm" or cfg.scale_kind != "sigmoid" or cfg.global_dim != 0 or cfg.num_layers < 1:
        raise SystemExit("torch_baseline: the PyTorch model covers the paper's LSTM conditioner with the sigmoid scale "
                         f"and no global conditioning; got network={cfg.network}, scale_kind={cfg.scale_kind}, "
                         f"global_dim={cfg.global_dim}")
    devices.split_cpu_into_devices(devices.cpu_devices_for(args.batch, args.devices, hidden=cfg.hidden))
    import jax
    import numpy as np
    import torch

    from moglow_jax.models import moglow

    torch.set_num_threads(args.threads or os.cpu_count())
    n = args.frames + cfg.tau + cfg.lookahead
    t_frames = args.frames
    poses, controls, params = run.random_model(cfg, args.batch, args.frames)
    # Non-zero output layers, so that every gradient the check compares is non-zero.
    out_layer = params["coupling"]["conditioner"]["out"]
    out_layer["w"] = 0.01 * jax.random.normal(jax.random.PRNGKey(2), out_layer["w"].shape)
    model = _torch_model(cfg, params)
    out = {"config": cfg.to_dict(), "batch": args.batch, "frames": args.frames, "only": args.only,
           "torch_version": torch.__version__, "torch_threads": torch.get_num_threads(),
           "torch_mkldnn": bool(torch.backends.mkldnn.is_available()), "jax_devices": len(jax.devices())}
    if args.check_batch:
        b = min(args.check_batch, args.batch)
        keep = moglow.dropout_mask(cfg, jax.random.PRNGKey(3), b, n)
        out["check_relative_errors"] = check_same_function(cfg, model, params, poses[:b], controls[:b], keep, args.rtol)

    if args.what == "conditioner":
        timers = conditioner_timers(cfg, params, model, args.batch, args.frames, args.only)
        return {**out, **time_alternating(timers, args.pairs, args.batch * args.frames)}

    poses_t, controls_t = torch.from_numpy(np.asarray(poses)), torch.from_numpy(np.asarray(controls))
    torch_params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(torch_params, lr=1e-3, betas=(0.9, 0.999), eps=1e-8)

    def torch_step():
        keep = (torch.rand(args.batch, t_frames, cfg.tau) >= cfg.dropout).float()
        opt.zero_grad(set_to_none=True)
        loss = model.nll(poses_t, controls_t, keep)
        loss.backward()
        torch.nn.utils.clip_grad_value_(torch_params, 5.0)
        torch.nn.utils.clip_grad_norm_(torch_params, 100.0)
        opt.step()
        return float(loss)

    timers = {}
    if args.only in ("both", "jax"):
        # The same parameters and windows as the PyTorch model, so both timed steps start from one state.
        compiled, state, batch, t_lower, t_compile = run.build_train_step(cfg, args.batch, args.frames, params)
        out["jax_compile_s"] = t_lower + t_compile
        holder = [state]

        def jax_step():
            holder[0], loss, _ = compiled(holder[0], batch)
            return float(jax.block_until_ready(loss))

        timers["jax"] = jax_step
    if args.only in ("both", "torch"):
        timers["torch"] = torch_step
    return {**out, **time_alternating(timers, args.pairs, args.batch * args.frames)}


def time_alternating(timers: dict, pairs: int, frames: int) -> dict:
    """Each timer warmed up twice, then ``pairs`` calls of each in ABBA order; per-call times, their summary and
    the per-pair speedup (torch time / jax time) when both sides run."""
    times = harness.alternating(timers, pairs, warmup=2)  # warm-up: compile / allocator and thread-pool start
    out = {}
    for name, ts in times.items():
        out[name] = {**harness.summary(ts), "frames_per_s": frames / statistics.median(ts), "calls_s": ts}
    if len(times) == 2:
        ratios = sorted(a / b for a, b in zip(times["torch"], times["jax"]))
        out["speedup_jax_over_torch"] = {"median": statistics.median(ratios), "p25": ratios[len(ratios) // 4],
                                         "p75": ratios[(3 * len(ratios)) // 4], "pairs": len(ratios)}
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def conditioner_timers(cfg, jax_params, model, batch: int, frames: int, only: str) -> dict:
    """One flow step's conditioner alone, forward and backward: the layer-0 input projection of
    ``concat(z_a, cond)`` and the LSTM layers over ``frames`` frames, loss ``sum(h)``; gradients for the weights and
    ``z_a`` (not the conditioning, in JAX, as in training; PyTorch's LSTM forms its whole input's gradient). JAX:
    the trainer's code path (``layers.project``/``project_data`` and the fused LSTM layers), time-major."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import torch

    from moglow_jax.flows.sequence_conditioners import layers
    from moglow_jax.flows.sequence_conditioners.lstm import run_layers

    net = _index(by_layer(jax_params)["net"], 0)
    x = jax.random.normal(jax.random.PRNGKey(7), (frames, batch, cfg.split + cfg.cond_dim))
    z_a, cond = x[..., : cfg.split], x[..., cfg.split :]

    def loss(net, z_a):
        w = net[0]["w_ih"]
        gates = layers.project(z_a, w[: cfg.split]) + layers.project_data(cond, w[cfg.split :]) + net[0]["b_ih"]
        return run_layers(net, gates).sum()

    grad = jax.jit(jax.grad(loss, argnums=(0, 1)))
    lstm = model.steps[0].lstm
    x_t = torch.from_numpy(np.asarray(jnp.swapaxes(x, 0, 1)))
    z_a_t = x_t[..., : cfg.split].clone().requires_grad_(True)

    def torch_conditioner():
        lstm.zero_grad(set_to_none=True)
        h, _ = lstm(torch.cat([z_a_t, x_t[..., cfg.split :]], dim=-1))
        h.sum().backward()

    timers = {}
    if only in ("both", "jax"):
        timers["jax"] = lambda: jax.block_until_ready(grad(net, z_a))
    if only in ("both", "torch"):
        timers["torch"] = torch_conditioner
    return timers


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="paper", help="MoGlow preset (tiny, small, paper)")
    p.add_argument("--set", action="append", default=[], help="model override key=value (hidden=128, flow_steps=8, ...)")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--frames", type=int, default=70, help="predicted frames per window")
    p.add_argument("--pairs", type=int, default=10, help="timed calls of each side, alternating")
    p.add_argument("--what", choices=("train", "conditioner"), default="train",
                   help="train: the whole training step; conditioner: one flow step's LSTM conditioner, forward and backward")
    p.add_argument("--only", choices=("both", "jax", "torch"), default="both", help="time one side alone (its peak memory)")
    p.add_argument("--devices", default="auto", help="JAX CPU devices, as `moglow-jax train --cpu-devices`")
    p.add_argument("--threads", type=int, default=0, help="PyTorch threads (default: all cores)")
    p.add_argument("--check-batch", type=int, default=4, help="windows for the same-function check (0: skip it)")
    p.add_argument("--rtol", type=float, default=2e-3, help="largest relative difference the check accepts (float32)")
    p.add_argument("--hugepages", choices=("on", "off"), default="on", help="as benchmarks/run.py")
    p.add_argument("--out", default=None, help="JSON output file")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        print(json.dumps(child(args)))
        return
    import importlib.util

    from moglow_jax import hugepages

    if importlib.util.find_spec("torch") is None:
        raise SystemExit("torch_baseline: PyTorch is not installed in this environment (.venv/bin/pip install torch)")
    env = hugepages.environment(dict(os.environ), enable=args.hugepages == "on")
    res = subprocess.run([sys.executable, __file__, "--child", *sys.argv[1:]], capture_output=True, text=True, env=env)
    if res.returncode != 0:
        raise SystemExit(f"torch_baseline: the timed run failed:\n{res.stderr[-3000:]}")
    result = json.loads(res.stdout.strip().splitlines()[-1])
    result = harness.result({"hugepages": args.hugepages, "matmul_f32_gflops": run.matmul_gflops(), **result})
    harness.write(args.out, result)


if __name__ == "__main__":
    main()
