"""Wall time of one training epoch per preset, split by stage (HalfCheetah settings).

    python benchmarks/epoch_time.py [--task halfcheetah] [--epoch-steps 1000] [--presets demorl mbpo sac]

Runs the recipe for ``--init-steps`` random steps plus one learning epoch of
``--epoch-steps`` real steps with the task's own settings (updates per step,
start states, horizon, model), then reads the recipe's ``time/*`` logs:
``env`` (real interaction), ``model`` (world-model fits), ``imagine``
(planner / policy rollouts on the model) and ``sac`` (gradient updates), so
that the slowest stage is visible. Extra recipe overrides can follow ``--``.

Prints the figures last as one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("env", "model", "imagine", "sac")


def last_value(csv: Path) -> float:
    return float(csv.read_text().strip().splitlines()[-1].split(",")[1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="halfcheetah")
    parser.add_argument("--presets", nargs="+", default=["demorl", "mopac", "mbpo", "sac"])
    parser.add_argument("--epoch-steps", type=int, default=1000)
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
                f"task.epoch_steps={args.epoch_steps}",
                f"task.total_steps={args.init_steps + args.epoch_steps}",
                "task.eval_episodes=1",
                f"run_dir={run_dir}",
                *args.overrides,
            ]
            subprocess.run(cmd, check=True, cwd=ROOT, env={**os.environ, "WANDB_MODE": "offline"})
            scalars = next((run_dir / "logs").glob("*/scalars"))
            split = {s: round(last_value(scalars / "time" / f"{s}.csv"), 2) for s in STAGES}
            split["slowest"] = max(STAGES, key=lambda s: split[s])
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
                "machine": platform.processor() or platform.machine(),
                "cores": os.cpu_count(),
            }
        )
    )


if __name__ == "__main__":
    main()
