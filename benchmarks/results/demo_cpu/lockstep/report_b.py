"""Candidate B (``model.max_epochs=7 preset.start_states=350``) against A, seeds 1-6.

    python benchmarks/results/demo_cpu/lockstep/report_b.py [RUN_ROOT]

Reads ``RUN_ROOT/demoB_s{S}/eval.csv`` (default ``/work/diag``) and copies each to
``B_seed{S}.csv`` beside this file (works on the copies alone when ``RUN_ROOT`` is gone);
A's finals are its re-scored actors in ``reeval.csv`` (the same lockstep evaluator and initial
states, so the pairs share them). Prints the table, the rule's verdict on seeds 1-5 and the
paired bootstrap of ``B - A`` (``benchmarks/stats.py``: 10,000 resamples, seed 0).
"""

from __future__ import annotations

import csv
import shutil
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2]))  # benchmarks/
from stats import paired_bootstrap  # noqa: E402

SEEDS, CONFIRM = range(1, 7), range(1, 6)


def b_final(seed: int, root: Path) -> float:
    copy, run = HERE / f"B_seed{seed}.csv", root / f"demoB_s{seed}" / "eval.csv"
    if run.exists():
        shutil.copyfile(run, copy)
    with open(copy) as f:
        rows = list(csv.DictReader(f))
    assert int(rows[-1]["env_steps"]) == 1200, f"seed {seed} did not finish"
    return float(rows[-1]["eval_return"])


def main() -> None:
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("/work/diag")
    with open(HERE / "reeval.csv") as f:
        a = {
            int(r["seed"]): float(r["lockstep_final"]) for r in csv.DictReader(f) if r["arm"] == "A"
        }
    b = {s: b_final(s, root) for s in SEEDS}
    print("| seed | " + " | ".join(map(str, SEEDS)) + " |")
    print("|---|" + "---|" * len(SEEDS))
    print("| A final | " + " | ".join(f"{a[s]:.1f}" for s in SEEDS) + " |")
    print("| B final | " + " | ".join(f"{b[s]:.1f}" for s in SEEDS) + " |")
    passed = sum(b[s] >= -200 for s in CONFIRM)
    print(f"B >= -200 on {passed} of {len(CONFIRM)} of seeds 1-5")
    for name, seeds in (("seeds 1-5", CONFIRM), ("seeds 1-6", SEEDS)):
        st = paired_bootstrap([b[s] - a[s] for s in seeds])
        print(
            f"B - A, {name}: {st['mean']:+.1f} [{st['low']:+.1f}, {st['high']:+.1f}] (n={st['n']})"
        )


if __name__ == "__main__":
    main()
