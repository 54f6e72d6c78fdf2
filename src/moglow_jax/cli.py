"""``moglow-jax``: train, sample, evaluate and download from the command line."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


def _add_config_args(p):
    p.add_argument("--preset", default="small",
                   help="model and training preset: demo (minutes), cpu (the best 2-core recipe), small, "
                        "paper (for an accelerator) or tiny (tests); default small")
    p.add_argument("--model-type", default="moglow",
                   help="moglow (default), fixed (fixed-length Glow), lstm_mse or lstm_gauss (baselines)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a training setting (steps=1000) or a model setting (hidden=64, flow_steps=4: "
                        "the model's flow steps, not training steps); repeatable")
    p.add_argument("--data", default=None, help="dataset folder (default $MOGLOW_DATA, else ../shared/data/bandai-locomotion)")


def cmd_train(args) -> int:
    from .runs import Run, build_config, resume_config
    from .training import devices, trainer

    run = Path(args.run)
    if args.resume:
        cfg = resume_config(Run(run).config(), args.overrides)
    else:
        cfg = build_config(args.preset, args.overrides, args.model_type)
    distributed = bool(args.coordinator or os.environ.get("JAX_COORDINATOR_ADDRESS"))
    # Before any JAX operation: the CPU as several devices for data parallelism (no effect on accelerators).
    if not distributed or args.cpu_devices != "auto":
        processes = int(args.num_processes or os.environ.get("JAX_NUM_PROCESSES", 1)) if distributed else 1
        hidden = getattr(cfg.model, "hidden", None)
        devices.split_cpu_into_devices(devices.cpu_devices_for(cfg.batch_size, args.cpu_devices, processes, hidden))
    devices.initialize_distributed(args.coordinator, args.num_processes, args.process_id)
    print(f"training {cfg.model_type} ({cfg.preset}) for {cfg.steps} steps into {run}", file=sys.stderr)
    out = trainer.train(cfg, run, args.data, resume=args.resume, progress=not args.quiet)
    print(json.dumps({k: v for k, v in out.items() if k != "state"}))
    return 0 if out["status"] in ("finished", "interrupted") else 1


def cmd_sample(args) -> int:
    from .synthesis.generate import generate

    out = generate(args.run, args.out, args.path, args.frames, args.temperature, args.samples, args.seed, args.speed,
                   args.csv, args.render_frames, args.style, bvh=args.bvh, bvh_fps=args.bvh_fps,
                   foot_locking=not args.no_foot_locking, start=args.start, style_strength=args.style_strength)
    print(json.dumps(out, indent=2))
    return 0


def cmd_export(args) -> int:
    import numpy as np

    from .data.rig import Rig, capture_rig, load_rig
    from .synthesis.bvh_export import export_samples

    npz = Path(args.npz)
    if not npz.exists():
        raise FileNotFoundError(f"{npz} does not exist")
    data = np.load(npz)
    for key in ("world_positions", "fps"):
        if key not in data:
            raise ValueError(f"{npz} holds no '{key}' (write it with `moglow-jax sample`)")
    if args.rig_bvh:
        rig = capture_rig(args.rig_bvh)
    elif args.run:
        rig = load_rig(args.run)
    elif "rig_json" in data:
        rig = Rig.from_dict(json.loads(str(data["rig_json"])))
    else:
        raise ValueError(f"{npz} carries no rig; pass --run (a run directory) or --rig-bvh (a capture file)")
    if "joints" in data and list(data["joints"]) != list(rig.pose_joints):
        raise ValueError(f"{npz}: its joints {list(data['joints'])[:4]}... are not the rig's pose joints "
                         f"{list(rig.pose_joints)[:4]}...")
    world = data["world_positions"]
    if not args.no_foot_locking:
        if "world_positions_locked" in data:
            world = data["world_positions_locked"]
        else:  # an npz written without locking: lock it now, with its contacts or those found in the positions
            from .synthesis.generate import lock_samples

            world, _ = lock_samples(world, list(rig.pose_joints), float(data["fps"]),
                                    data["contacts"] if "contacts" in data else None)
    out = export_samples(world, float(data["fps"]), rig, args.out, args.fps)
    print(json.dumps({"files": out["files"], "fps": out["fps"],
                      "fits": [{k: v for k, v in f.items() if k != "bones"} for f in out["fits"]]}, indent=2))
    return 0


def cmd_judge(args) -> int:
    from .evaluation.style_judge import JudgeConfig, train_judge

    cfg = JudgeConfig(steps=args.steps, seed=args.seed, controls=not args.poses_only)
    report = train_judge(args.out, args.data, cfg, args.max_clips, progress=not args.quiet)
    print(json.dumps({"out": args.out, "chosen_step": report["chosen_step"], "val_accuracy": report["val"]["accuracy"],
                      "test_accuracy": (report["test"] or {}).get("accuracy")}, indent=2))
    return 0


def _style_section(args) -> None:
    """With --judge, the style evaluation of the style-conditioned runs; without, say that it was not measured."""
    from .evaluation.style_eval import evaluate_style, is_style_conditioned
    from .runs import Run

    styled = [r for r in args.runs if is_style_conditioned(Run(r).config())]
    if not styled:
        if args.judge:
            print("evaluate --judge: none of the runs is style-conditioned; no style evaluation", file=sys.stderr)
        return
    if not args.judge:
        print(f"evaluate: {', '.join(styled)} style-conditioned: style control not measured (give --judge, a folder "
              f"written by `moglow-jax judge`)", file=sys.stderr)
        return
    evaluate_style(styled, Path(args.out) / "style", args.judge, args.split, args.data, max(1, min(args.samples, 3)),
                   args.max_clips, args.seed, args.temperature, start="style" if args.start == "real" else "mean",
                   style_strength=args.style_strength)


def cmd_evaluate(args) -> int:
    from .synthesis.generate import DEFAULT_TEMPERATURE

    given = args.temperature  # None: the default (a deterministic model is then not warned about it)
    args.temperature = DEFAULT_TEMPERATURE if given is None else given
    if not args.judge and args.style_strength != "1":
        raise ValueError("--style-strength applies to the style evaluation only: give --judge (a folder written by "
                         "`moglow-jax judge`) with it")
    if args.judge:  # before an evaluation that may take long, not after it
        from .evaluation.style_judge import StyleJudge
        from .synthesis.styles import style_strengths

        style_strengths(args.style_strength)
        StyleJudge.load(args.judge)
    if args.paths is not None or args.csv_paths:
        from .evaluation.paths import evaluate_paths

        names = args.paths if args.paths else ([] if args.csv_paths else None)
        summary = evaluate_paths(args.runs, args.out, *(() if names is None else (names,)), csv_files=args.csv_paths,
                                 frames=args.path_frames, samples=args.samples, temperature=args.temperature,
                                 seed=args.seed, rollout_frames=args.rollout_frames, data_dir=args.data,
                                 split=args.split, start=args.start, lock=not args.no_foot_locking,
                                 max_clips=args.max_clips)
        print(json.dumps({"paths": summary["paths"], "rows": len(summary["rows"]), "out": args.out}, indent=2))
        return 0
    from .evaluation.evaluate import evaluate_runs

    out = evaluate_runs(args.runs, args.out, args.split, args.data, args.bvh_dir, args.samples, args.max_clips, args.seed,
                        given, args.on_mismatch, lock=not args.no_foot_locking)
    print(json.dumps(out["summary"], indent=2))
    if not args.bvh_dir:
        _style_section(args)
    if args.naturalness:
        from .evaluation.naturalness import format_table
        from .evaluation.naturalness_eval import evaluate_naturalness

        judged = evaluate_naturalness(args.runs, Path(args.out) / "naturalness", args.split, args.data, args.bvh_dir,
                                      args.temperature, args.max_clips, args.naturalness_train_clips, args.seed,
                                      on_mismatch=args.on_mismatch)
        print("\n".join(format_table(judged["rows"])))
    return 0


def _serve(app, args, what: str) -> int:
    from .live.server import serve

    print(f"moglow-jax {what}: open http://{args.host}:{args.port}/ in a browser (Ctrl+C stops)", file=sys.stderr,
          flush=True)
    serve(app, args.host, args.port)
    return 0


def cmd_serve(args) -> int:
    from .live.character import LiveModel
    from .live.server import ServerSettings, check_port, create_app

    check_port(args.host, args.port)
    print(f"loading {args.run} and compiling its step ...", file=sys.stderr, flush=True)
    settings = ServerSettings(args.host, args.port, args.max_viewers, args.idle_timeout, args.seed)
    return _serve(create_app(LiveModel.load(args.run), settings=settings), args, "serve")


def cmd_view(args) -> int:
    from .live.recorded import load_motions
    from .live.server import ServerSettings, check_port, create_app

    check_port(args.host, args.port)
    return _serve(create_app(motions=load_motions(args.files), settings=ServerSettings(args.host, args.port)), args, "view")


def _add_server_args(p) -> None:
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8765, help="port (default 8765)")


def cmd_download(args) -> int:
    from .data.download import download

    print(json.dumps(download(args.dest)))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="moglow-jax", description="MoGlow motion synthesis in JAX")
    sub = parser.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train a model; checkpoints, metrics and curves go to --run")
    _add_config_args(t)
    t.add_argument("--run", required=True, help="run directory (created)")
    t.add_argument("--resume", action="store_true", help="continue the run in --run exactly where it stopped, with its saved "
                   "settings; --set may change only steps (e.g. steps=15000 to train it on), checkpoint_every, "
                   "val_every and log_every")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.add_argument("--cpu-devices", default="auto", metavar="N|auto",
                   help="on a CPU, train data-parallel over N XLA devices, one batch slice each (default auto: the "
                        "largest divisor of the batch up to the number of cores while batch x hidden <= 16384, "
                        "else 1; 1 for a single device). Ignored on GPUs")
    t.add_argument("--hugepages", action="store_true",
                   help="ask glibc for huge pages for XLA's CPU buffers (Linux, glibc >= 2.35): the command re-executes "
                        "itself once; a few per cent faster per step (benchmarks/README.md). Or MOGLOW_JAX_HUGEPAGES=1")
    t.add_argument("--coordinator", default=None, help="multi-host: coordinator address host:port (or $JAX_COORDINATOR_ADDRESS)")
    t.add_argument("--num-processes", type=int, default=None, help="multi-host: number of processes (or $JAX_NUM_PROCESSES)")
    t.add_argument("--process-id", type=int, default=None, help="multi-host: this process's index (or $JAX_PROCESS_ID)")
    t.set_defaults(func=cmd_train)

    s = sub.add_parser("sample", help="generate motion along a control path from a trained run")
    s.add_argument("--run", required=True, help="run directory of a trained moglow model (RUN@STEP: at a kept checkpoint)")
    s.add_argument("--out", required=True, help="output folder (npz, GIF/MP4, PNG)")
    s.add_argument("--path", default="figure-eight", help="straight, circle, figure-eight or stop-and-go (default figure-eight)")
    s.add_argument("--csv", default=None, help="CSV of waypoints 'x,z' in metres (overrides --path)")
    s.add_argument("--speed", type=float, default=1.2, help="walking speed along the path, m/s (default 1.2)")
    s.add_argument("--frames", type=int, default=600, help="frames to generate at the run's frame rate (any number)")
    s.add_argument("--temperature", type=float, default=None,
                   help="scale of the prior's standard deviation, >= 0 (default 0.3, chosen on validation by the "
                        "naturalness judge; 1.0 samples the model's own distribution)")
    s.add_argument("--samples", type=int, default=1, help="independent samples along the same path")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--style", default=None,
                   help="style-conditioned runs: a style (elderly) or a mixture (elderly=0.5,youthful=0.5); default normal")
    s.add_argument("--style-strength", type=float, default=1.0,
                   help="style-conditioned runs: how far the request is pushed from the even mixture of the seven "
                        "styles (1: the request; 2-6 exaggerate it, which some styles need to be read along a path)")
    s.add_argument("--render-frames", type=int, default=300,
                   help="frames of the motion to animate (default 300: 15 s at 20 fps; the GIF shows 10 per second; "
                        "0: no animation, the still picture only)")
    s.add_argument("--bvh", action="store_true",
                   help="also write one BVH file per sample on the capture's rig (joint names, hierarchy, units)")
    s.add_argument("--bvh-fps", type=float, default=None, help="frame rate of the BVH files (default: the capture's)")
    s.add_argument("--no-foot-locking", action="store_true",
                   help="render and export the raw samples; by default each foot is pinned while in contact "
                        "(samples.npz keeps them all: world_positions_raw, the model's output; world_positions, on the rig's "
                        "bone lengths; world_positions_locked)")
    s.add_argument("--start", choices=("walk", "mean"), default=None,
                   help="the first tau frames: walk (the default where the run has one: real walking from the training "
                        "data, saved with the run as start.json) or mean (the mean pose)")
    s.set_defaults(func=cmd_sample)

    x = sub.add_parser("export", help="turn a samples.npz written by `sample` into BVH files")
    x.add_argument("--npz", required=True, help="samples.npz from `moglow-jax sample`")
    x.add_argument("--out", required=True, help="output folder for sample_<i>.bvh")
    x.add_argument("--run", default=None, help="take the rig from this run directory (default: the rig in the npz)")
    x.add_argument("--rig-bvh", default=None, help="take the rig from this capture file instead")
    x.add_argument("--fps", type=float, default=None, help="output frame rate (default: the rig's, the capture's)")
    x.add_argument("--no-foot-locking", action="store_true",
                   help="export the raw samples (default: the foot-locked ones, locked now if the npz has none)")
    x.set_defaults(func=cmd_export)

    e = sub.add_parser("evaluate", help="held-out NLL and motion metrics of one or more runs, with a report")
    e.add_argument("--runs", nargs="+", required=True, help="run directories (RUN@STEP: a run at one of its kept checkpoints)")
    e.add_argument("--out", required=True, help="output folder (metrics.json, report.md, plots)")
    e.add_argument("--split", default="test", help="train, val or test (default test)")
    e.add_argument("--bvh-dir", default=None, help="evaluate on a folder of BVH files instead of a split")
    e.add_argument("--on-mismatch", choices=("stop", "skip"), default="stop",
                   help="with --bvh-dir: stop at a file whose skeleton, units or axes do not fit the model (default), "
                        "or skip it with a warning")
    e.add_argument("--data", default=None, help="dataset folder")
    e.add_argument("--samples", type=int, default=3, help="samples per real clip's controls (for diversity)")
    e.add_argument("--temperature", type=float, default=None,
                   help="scale of the sampled latents (default 0.3, as `sample`; the deterministic LSTM ignores it)")
    e.add_argument("--max-clips", type=int, default=0,
                   help="limit the clips, spread over the split (0: all); with --paths, the real clips compared with")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--no-foot-locking", action="store_true", help="skip the metrics after foot locking (*_locked)")
    e.add_argument("--paths", nargs="*", default=None, metavar="PATH",
                   help="evaluate along paths instead of a split's controls: straight circle figure-eight stop-and-go "
                        "(no names: all four), at walking and running speeds, next to the split's real clips")
    e.add_argument("--csv-paths", nargs="*", default=[], metavar="CSV", help="CSV files of waypoints 'x,z' as more paths")
    e.add_argument("--path-frames", type=int, default=400, help="frames per sample along each path (default 400)")
    e.add_argument("--rollout-frames", type=int, default=10_000,
                   help="frames of one long rollout per path and speed (non-finite frames, poses outside the data; 0: none)")
    e.add_argument("--start", choices=("real", "mean"), default="real",
                   help="start each path from a real clip's first frames (default; as `sample` starts from a real walk) "
                        "or from the mean pose; with --judge, each requested style's path samples start from a "
                        "training walk of that style (real, as `sample --style` does) or from the mean pose")
    e.add_argument("--naturalness", action="store_true",
                   help="also the naturalness judge (into OUT/naturalness/): a fixed classifier trained to tell the train "
                        "split's real 2 s windows from the runs' windows along the same controls, scored on --split (or "
                        "--bvh-dir): ROC AUC overall and per aspect, with its sanity rows and per-joint ratios")
    e.add_argument("--naturalness-train-clips", type=int, default=0,
                   help="with --naturalness: train the judge on this many train clips, spread over the split (0: all)")
    e.add_argument("--judge", default=None,
                   help="a style judge's folder (`moglow-jax judge`): also score style-conditioned runs' style control")
    e.add_argument("--style-strength", default="1",
                   help="with --judge: each request's strength, one number (2) or one per style (elderly=6,active=1)")
    e.set_defaults(func=cmd_evaluate)

    j = sub.add_parser("judge", help="train a style (and content) classifier on the train split, to judge samples' style")
    j.add_argument("--out", required=True, help="folder for the judge (config.json, params.npz, report.json)")
    j.add_argument("--data", default=None, help="dataset folder")
    j.add_argument("--steps", type=int, default=3000)
    j.add_argument("--max-clips", type=int, default=0, help="limit the training clips (0: all)")
    j.add_argument("--seed", type=int, default=0)
    j.add_argument("--poses-only", action="store_true",
                   help="read the poses alone, not the control beside them (along a drawn path the control is the "
                        "path's, whatever style was asked for)")
    j.add_argument("--quiet", action="store_true")
    j.set_defaults(func=cmd_judge)

    v = sub.add_parser("serve", help="a web page where a person steers a trained MoGlow run live (keys, gamepad, drawn paths)")
    v.add_argument("--run", required=True, help="run directory of a trained moglow model (RUN@STEP, pretrained:cpu)")
    _add_server_args(v)
    v.add_argument("--max-viewers", type=int, default=16, help="characters live at once (default 16)")
    v.add_argument("--idle-timeout", type=float, default=300.0, help="close a page silent for this many seconds (300)")
    v.add_argument("--seed", type=int, default=0, help="random seed of the first character (each next one: +1)")
    v.set_defaults(func=cmd_serve)

    w = sub.add_parser("view", help="the same page playing recorded motion: samples.npz files and BVH files, side by side")
    w.add_argument("files", nargs="+", help="samples.npz (from sample or a live recording) or .bvh / .bvh.gz files")
    _add_server_args(w)
    w.set_defaults(func=cmd_view)

    d = sub.add_parser("download", help="fetch the Bandai-Namco dataset 2 (verified, resumable)")
    d.add_argument("--dest", required=True, help="destination folder")
    d.set_defaults(func=cmd_download)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, RuntimeError, OSError) as e:
        print(f"moglow-jax {args.command}: error: {e}", file=sys.stderr)
        return 2


def console_main() -> int:
    """The ``moglow-jax`` command: :func:`main`, after re-executing itself with huge pages for XLA's CPU buffers
    when asked (``--hugepages`` or ``MOGLOW_JAX_HUGEPAGES=1``; :mod:`moglow_jax.hugepages`)."""
    if "--hugepages" in sys.argv[1:] or os.environ.get("MOGLOW_JAX_HUGEPAGES") == "1":
        from . import hugepages

        hugepages.reexec_with_hugepages()
    return main()


if __name__ == "__main__":
    sys.exit(console_main())
