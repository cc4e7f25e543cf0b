"""Wall time of one training epoch per preset, split by stage (HalfCheetah settings).

    python benchmarks/epoch_time.py [--task halfcheetah] [--epoch-steps 250] [--presets demorl mbpo sac]

Runs the recipe for ``--init-steps`` random steps plus ``--epoch-steps`` real
learning steps with the task's own settings (updates per step, start states,
horizon, model), then reads the recipe's ``time/*`` logs:
``env`` (real interaction), ``model`` (world-model fits), ``imagine``
(planner / policy rollouts on the model) and ``sac`` (gradient updates), so
that the slowest stage is visible. ``per_epoch`` scales them to one of the
task's epochs (``task.epoch_steps``, 1,000 real steps for HalfCheetah) from
what the run did: seconds per SAC update x ``utd_ratio`` x epoch steps,
seconds per model fit (each followed by one planner round) x fits per epoch
(``epoch_steps / model_train_every``), env seconds per step x epoch steps.
The planner's rounds here use the start-state and horizon settings of the
first learning epoch (2,000 x 5 for HalfCheetah); the full 10,000 x 15 round
is ``benchmarks/planner.py``'s. Extra recipe overrides can follow ``--``.

Prints the figures last as one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import torch
from provenance import provenance

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("env", "model", "imagine", "sac")


def last_value(csv: Path) -> float:
    return float(csv.read_text().strip().splitlines()[-1].split(",")[1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="halfcheetah")
    parser.add_argument("--presets", nargs="+", default=["demorl", "mopac", "mbpo", "sac"])
    parser.add_argument("--epoch-steps", type=int, default=250)
    parser.add_argument("--init-steps", type=int, default=1000)
    parser.add_argument("overrides", nargs="*", help="extra recipe overrides")
    args = parser.parse_args()
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for preset in args.presets:
            run_dir = Path(tmp) / preset
            cmd = [
                sys.executable,
                str(ROOT / "recipes" / "demorl.py"),
                f"task={args.task}",
                f"preset={preset}",
                f"task.init_random_steps={args.init_steps}",
                f"task.total_steps={args.init_steps + args.epoch_steps}",
                "task.eval_episodes=1",
                f"run_dir={run_dir}",
                *args.overrides,
            ]
            subprocess.run(cmd, check=True, cwd=ROOT, env={**os.environ, "WANDB_MODE": "offline"})
            scalars = next((run_dir / "logs").glob("*/scalars"))
            split = {s: round(last_value(scalars / "time" / f"{s}.csv"), 2) for s in STAGES}
            split["slowest"] = max(STAGES, key=lambda s: split[s])
            # Scale by what the run did: updates, model fits (one planner round each), env steps.
            ckpt = torch.load(run_dir / "checkpoint.pt", weights_only=False)
            task, preset_cfg = ckpt["config"]["task"], ckpt["config"]["preset"]
            fits_csv = scalars / "model" / "epochs.csv"
            fits = len(fits_csv.read_text().strip().splitlines()) if fits_csv.exists() else 0
            updates, steps = ckpt["progress"]["updates"], ckpt["progress"]["env_steps"]
            epoch, per_fit = (
                task["epoch_steps"],
                task["epoch_steps"] / preset_cfg["model_train_every"],
            )
            split["counts"] = {"env_steps": steps, "updates": updates, "model_fits": fits}
            split["ms_per_update"] = round(1000 * split["sac"] / max(updates, 1), 2)
            split["per_epoch"] = {
                "env": round(split["env"] / steps * epoch, 1),
                "model": round(split["model"] / max(fits, 1) * per_fit, 1),
                "imagine": round(split["imagine"] / max(fits, 1) * per_fit, 1),
                "sac": round(split["sac"] / max(updates, 1) * preset_cfg["utd_ratio"] * epoch, 1),
            }
            split["per_epoch"]["total"] = round(sum(split["per_epoch"].values()), 1)
            results[preset] = split
            print(preset, split)
    print(
        json.dumps(
            {
                "benchmark": "epoch_time",
                "task": args.task,
                "epoch_steps": args.epoch_steps,
                "init_steps": args.init_steps,
                "seconds": results,
                **provenance(),
            }
        )
    )


if __name__ == "__main__":
    main()
