"""The 2026-12-18 demo runs' final actors scored by the recipe's new lockstep evaluator.

    python benchmarks/results/demo_cpu/lockstep/reeval.py [RUN_ROOT]

The recipe's evaluation became ``SeededEvaluator`` (episode ``i`` resets with seed
``10_000 + 1_000 * seed + i``, all 50 stepped in lockstep) instead of 50 episodes one after
another from ``GymEnv.set_seed(seed + 10_000)``. Evaluation draws nothing from the training
streams, so a run's training is unchanged and its final actor is the one in
``RUN_ROOT/demo50_{A,M}_s{S}/checkpoint.pt`` (default ``/work/diag``): this scores each with
the new evaluator, beside the old evaluator's final figure, and times both evaluators on it.
Writes ``reeval.csv`` beside this file.
"""

from __future__ import annotations

import csv
import sys
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[3] / "recipes"))
from run_files import load_checkpoint  # noqa: E402
from utils import make_env, make_evaluator, make_sac  # noqa: E402

ARMS, SEEDS = ("A", "M"), range(7)


def main() -> None:
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("/work/diag")
    cpu, rows = torch.device("cpu"), []
    for arm in ARMS:
        for seed in SEEDS:
            ckpt = load_checkpoint(root / f"demo50_{arm}_s{seed}" / "checkpoint.pt")
            cfg = OmegaConf.create(ckpt["config"])
            actor, loss, _, _ = make_sac(cfg, make_env(cfg, seed=0, device=cpu), cpu)
            loss.load_state_dict(ckpt["sac"])
            evaluator = make_evaluator(cfg, seed=10_000 + 1_000 * seed, device=cpu)
            start = time.perf_counter()
            new = evaluator.mean(actor)
            seconds = time.perf_counter() - start
            old = ckpt["progress"]["eval_returns"][-1]
            rows.append(
                {
                    "arm": arm,
                    "seed": seed,
                    "old_final": round(old, 1),
                    "lockstep_final": round(new, 1),
                    "lockstep_seconds": round(seconds, 2),
                }
            )
            print(rows[-1], flush=True)
    with open(HERE / "reeval.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    a = [r for r in rows if r["arm"] == "A"]
    print(
        "A >= -200:",
        sum(r["lockstep_final"] >= -200 for r in a),
        "of",
        len(a),
        "; fresh seeds 1-5:",
        sum(r["lockstep_final"] >= -200 for r in a if r["seed"] in range(1, 6)),
    )


if __name__ == "__main__":
    main()
