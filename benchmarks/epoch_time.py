"""Wall time of one training epoch per preset, split by stage (HalfCheetah settings).

    python benchmarks/epoch_time.py [--task halfcheetah] [--epoch-steps 250] [--presets demorl mbpo sac]

Runs the recipe for ``--init-steps`` random steps plus ``--epoch-steps`` real
learning steps with the task's own settings (updates per step, start states,
horizon, model), then reads the recipe's ``time/*`` logs:
``env`` (real interaction), ``model`` (world-model fits), ``imagine``
(planner / policy rollouts on the model) and ``sac`` (gradient updates), so
that the slowest stage is visible. ``per_epoch`` scales them to the task's
epoch (``task.epoch_steps``, 1,000 for HalfCheetah): with the default 250
steps the run holds exactly one model fit and one planner round, a quarter
of an epoch's (MBPO's model period is 250 steps), so a quarter epoch times
four is an epoch at the start-state and horizon settings of the first
learning epoch (2,000 x 5 for HalfCheetah; the full 10,000 x 15 round is
``benchmarks/planner.py``'s). Extra recipe overrides can follow ``--``.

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
    parser.add_argument("--task-epoch-steps", type=int, default=1000, help="to scale to")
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
            # env time covers the random steps too; the other stages only the learning steps.
            steps = {"env": args.init_steps + args.epoch_steps}
            split["per_epoch"] = {
                s: round(split[s] * args.task_epoch_steps / steps.get(s, args.epoch_steps), 1)
                for s in STAGES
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
