"""Where each arm's first D_MPC round puts its states: the same actor, the same start states.

    PYTHONPATH=.:benchmarks OMP_NUM_THREADS=1 python benchmarks/results/mechanism_states/round0_states.py \
        --task hopper --seeds 0 1 2 --arms mbpo policy_h5_sampled demorl demorl_first_step

Round 0 of the mechanism experiment (``benchmarks/mechanism.py``: its fixed real buffer and
world model, the seed's initial SAC actor and critic, the round's seeded start states) for
every arm, without any SAC update: the stored states' ``state_shift`` from the round's real
start states (:func:`torchrl_demorl.evaluation.state_shift`), the mean stored reward and the
terminal share. Prints one JSON line per (arm, seed), then a Markdown table of the means.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import experiment
import numpy as np
import torch
from mechanism_design import DEFAULT_IMAGINED_PER_UPDATE
from mechanism_run import (
    BUFFER_SEED,
    GAMMA,
    POLYAK,
    TASKS,
    RunSpec,
    imagine_round,
    make_imagination,
)

from torchrl_demorl.evaluation import SimulatorReplay
from torchrl_demorl.objectives import make_sac_loss, make_sac_modules

OUT = Path(__file__).resolve().parents[1] / "mechanism_fair"
FIGURES = ("state_shift", "mean_reward", "terminal_share", "transitions")


def round0(task: str, arm: str, seed: int) -> dict:
    spec = RunSpec(task, arm, seed, 2500, 625, DEFAULT_IMAGINED_PER_UPDATE, 5, 10, 1000, str(OUT))
    real_buffer, spec_env, model_env = experiment.load_model_env(
        *experiment.input_files(OUT, task), TASKS[task].env_id, fit_seed=BUFFER_SEED, seed=seed
    )
    torch.manual_seed(seed)  # the seed's initial weights, as in every arm of the experiment
    actor, qvalue = make_sac_modules(
        spec_env.observation_spec["observation"].shape[-1], spec_env.action_spec
    )
    loss, _ = make_sac_loss(
        actor, qvalue, gamma=GAMMA, polyak=POLYAK, target_entropy=TASKS[task].target_entropy
    )
    imagination = make_imagination(spec, model_env, real_buffer, actor, loss)
    label_replay = SimulatorReplay(TASKS[task].env_id, gamma=1.0, seed=seed)
    stats = imagine_round(imagination, spec, 0, label_replay)
    return {"task": task, "arm": arm, "seed": seed} | {k: stats.get(k) for k in FIGURES}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="hopper")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--arms", nargs="+", required=True)
    args = parser.parse_args()
    torch.set_num_threads(1)
    experiment.quiet()
    rows = []
    for arm in args.arms:
        for seed in args.seeds:
            rows.append(round0(args.task, arm, seed))
            print(json.dumps(rows[-1]), flush=True)
    print("\n| arm | seeds | state shift | stored reward | terminal share | transitions |")
    print("|---|---|---|---|---|---|")
    for arm in args.arms:
        mine = [r for r in rows if r["arm"] == arm]
        mean = {k: float(np.mean([r[k] for r in mine])) for k in FIGURES}
        print(
            f"| {arm} | {','.join(str(r['seed']) for r in mine)} | {mean['state_shift']:.3f} | "
            f"{mean['mean_reward']:.3f} | {mean['terminal_share']:.2%} | "
            f"{mean['transitions']:.0f} |"
        )


if __name__ == "__main__":
    main()
