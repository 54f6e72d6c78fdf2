"""Build the shipped pretrained model (``pretrained:cpu``) from a trained run, with its test-split table.

    moglow-jax train --preset cpu --run ~/runs/cpu
    python experiments/pretrained/make_pretrained.py --run ~/runs/cpu --name cpu

Writes ``src/moglow_jax/pretrained/NAME/`` (float16 parameters and the run's files, ``manifest.json`` with the
commit, the commands and the table, ``LICENSE.txt`` and ``README.md``). The table: ``moglow-jax evaluate`` of the
shipped parameters on the test split (:data:`TABLE_CLIPS` clips, 2 samples each, the default temperature) with
seeds 0, 1 and 2, each metric's mean and standard deviation over the seeds (the test that checks the shipped model
draws another seed), and the same metrics of the run's float32 parameters (seed 0): what float16 changes.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import warnings
from pathlib import Path

import numpy as np

from moglow_jax.evaluation.evaluate import evaluate_runs
from moglow_jax.runs import pretrained

TABLE_CLIPS = 24
KEYS = ("nll_nats_per_dim", "stance_fraction", "skate_fraction", "jerk_ms3", "skate_fraction_locked", "diversity_m")
DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "bandai-locomotion"


def measure(run, seed: int, data=None) -> dict:
    with tempfile.TemporaryDirectory() as out, warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        table = evaluate_runs([run], out, "test", data, samples=2, max_clips=TABLE_CLIPS, seed=seed)["summary"]["table"]
    row = next(v for k, v in table.items() if k != "real data")
    return {k: row[k] for k in KEYS} | {"real_" + k: table["real data"][k] for k in KEYS if table["real data"].get(k)}


README = """# `pretrained:{name}`: MoGlow trained on the Bandai-Namco locomotion capture

```bash
moglow-jax sample --run pretrained:{name} --out out/ --path circle --bvh
moglow-jax evaluate --runs pretrained:{name} --split test --out eval/
```

Made at commit `{commit}` by

```bash
{command}
```

(the `{preset}` preset, {steps} training steps; float16 parameters, read as float32). Test split, {clips} clips, 2
samples each, temperature {temperature} (the default), mean ± standard deviation over seeds 0-2; float32: the run's
own parameters, seed 0:

| metric | shipped (float16) | float32 | real clips |
|---|---|---|---|
{rows}

## Licence

The parameters are derived from the Bandai-Namco-Research-Motiondataset (dataset 2, © 2022 Bandai Namco Research
Inc.) and are licensed, like the data, under CC BY-NC 4.0 (`LICENSE.txt`): non-commercial use, with attribution.
Cite Kobayashi et al., "Motion Capture Dataset for Practical Use of AI-based Motion Editing and Stylization",
arXiv:2306.08861 (2023). The code of moglow-jax is MIT-licensed; this folder is not.
"""


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--run", required=True)
    p.add_argument("--name", default="cpu")
    p.add_argument("--data", default=str(DATA))
    p.add_argument("--train-command", default="moglow-jax train --preset cpu --run ~/runs/cpu")
    a = p.parse_args()
    from moglow_jax.runs.run_dir import Run
    from moglow_jax.synthesis.generate import DEFAULT_TEMPERATURE

    folder = pretrained.HERE / a.name
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    command = f"{a.train_command}\npython experiments/pretrained/make_pretrained.py --run {a.run} --name {a.name}"
    run = Run(a.run)
    pretrained.export(run.load()[1], run.path, folder, command=command, commit=commit, licence_dir=a.data)
    seeds = [measure(f"pretrained:{a.name}", s, a.data) for s in (0, 1, 2)]
    full = measure(a.run, 0, a.data)
    table = {k: {"mean": float(np.mean([s[k] for s in seeds])), "std": float(np.std([s[k] for s in seeds])),
                 "float32": full[k], "real": seeds[0].get("real_" + k)} for k in KEYS}
    cfg = Run(a.run).config()
    manifest = json.loads((folder / pretrained.MANIFEST).read_text())
    manifest["table"] = {"split": "test", "clips": TABLE_CLIPS, "samples": 2, "temperature": DEFAULT_TEMPERATURE,
                         "seeds": [0, 1, 2], "metrics": table}
    fmt = lambda v: "–" if v is None else f"{v:.4g}"
    rows = "\n".join(f"| {k} | {fmt(v['mean'])} ± {fmt(v['std'])} | {fmt(v['float32'])} | {fmt(v['real'])} |"
                     for k, v in table.items())
    (folder / "README.md").write_text(README.format(name=a.name, commit=commit, command=command, preset=cfg.preset,
                                                    steps=cfg.steps, clips=TABLE_CLIPS, temperature=DEFAULT_TEMPERATURE,
                                                    rows=rows))
    manifest["files"]["README.md"] = pretrained._sha256(folder / "README.md")
    (folder / pretrained.MANIFEST).write_text(json.dumps(manifest, indent=2))
    print(json.dumps(manifest["table"], indent=2))


if __name__ == "__main__":
    main()
