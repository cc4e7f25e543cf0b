"""Stored-label bias of each labels option of ``D_MPC``, on one batch of planned transitions.

    python benchmarks/stored_labels.py                         # HalfCheetah, then Hopper
    python benchmarks/stored_labels.py --tasks hopper --updates 1000 --start-states 200

Issue 18, cause 2 (the optimiser's curse): the stored rollout of the plan is labelled by the
elite that scored the candidates. On the mechanism experiment's fixed inputs (the committed
10k real buffer of ``benchmarks/results/mechanism``, the world model fitted on it as there:
25 epochs, seed 0, cached under ``--cache``), SAC makes ``--updates`` updates on the real
buffer alone (the mechanism's SAC, seed 0), the ``demorl`` planner of
``benchmarks/mechanism_run.py`` plans from ``--start-states`` real states, and the *same* stored
batch is labelled by every option of :mod:`torchrl_demorl.collectors.stored_data`
(``selecting``, ``independent``, ``elite_mean``, ``pessimistic`` with penalty 1, and the two
first with ``PolicyNoiseActions``). Each is compared with MuJoCo stepped from the same
``(s, a)`` (:func:`~torchrl_demorl.evaluation.label_errors`): the mean reward bias per step
(label minus true), its standard error and the next-observation RMSE. A JSON line last.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import experiment
import mechanism_run
import torch
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv

from torchrl_demorl.collectors import PolicyNoiseActions, make_labels
from torchrl_demorl.data import TRANSITION_KEYS, MixedReplayBuffer
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.evaluation import SimulatorReplay, label_errors
from torchrl_demorl.objectives import (
    SACUpdate,
    make_sac_loss,
    make_sac_modules,
    make_sac_optimizers,
)

LABELS = ("selecting", "independent", "elite_mean", "pessimistic")


def measure(name: str, *, updates: int, start_states: int, cache: Path, seed: int = 0) -> dict:
    """The label errors of every option on one planned batch of task ``name``."""
    experiment.quiet()
    t0 = time.perf_counter()
    task = mechanism_run.TASKS[name]
    cache.mkdir(parents=True, exist_ok=True)
    buffer, model = experiment.input_files(cache, name)
    if not buffer.exists():
        buffer.write_bytes(experiment.input_files(mechanism_run.RESULTS, name)[0].read_bytes())
    experiment.prepare_inputs(
        buffer,
        model,
        task.env_id,
        recipe=None,
        random_steps=mechanism_run.REAL_STEPS,
        epochs=mechanism_run.MODEL_EPOCHS,
        lr=mechanism_run.MODEL_LR,
        seed=mechanism_run.BUFFER_SEED,
    )
    real, world_model = experiment.load_inputs(
        buffer, model, task.env_id, seed=mechanism_run.BUFFER_SEED
    )
    world_model.generator = torch.Generator().manual_seed(seed)
    spec_env = TransformedEnv(GymEnv(task.env_id), DoubleToFloat())
    model_env = EnsembleModelEnv.from_env(
        spec_env, world_model, generator=torch.Generator().manual_seed(seed)
    )
    torch.manual_seed(seed)
    obs_dim = spec_env.observation_spec["observation"].shape[-1]
    actor, qvalue = make_sac_modules(obs_dim, spec_env.action_spec)
    loss, target_updater = make_sac_loss(
        actor,
        qvalue,
        gamma=mechanism_run.GAMMA,
        polyak=mechanism_run.POLYAK,
        target_entropy=task.target_entropy,
    )
    update = SACUpdate(loss, target_updater, make_sac_optimizers(loss, lr=mechanism_run.LR))
    mixed = MixedReplayBuffer(real, None, real_ratio=1.0, batch_size=mechanism_run.BATCH_SIZE)
    for _ in range(updates):
        update(mixed.sample())
    planner = mechanism_run.make_planner(mechanism_run.ARMS["demorl"], model_env, actor, loss, seed)
    torch.manual_seed(seed + 1)
    rollout = planner.plan_rollout(real.sample(start_states).select("observation"))
    batch = rollout.select(*TRANSITION_KEYS, model_env.member_key)[rollout["valid"]]
    batches = {label: make_labels(label).relabel(model_env, batch) for label in LABELS}
    noisy = PolicyNoiseActions(policy=actor).resample(model_env, batch)
    batches["selecting+policy_noise"] = noisy
    batches["independent+policy_noise"] = make_labels("independent").relabel(model_env, noisy)
    replay = SimulatorReplay(task.env_id, gamma=1.0)
    out = {"task": name, "updates": updates, "start_states": start_states}
    out["transitions"] = batch.shape[0]
    for label, labelled in batches.items():
        errors = label_errors(labelled, replay)
        out[label] = {
            "reward_bias": round(errors["reward_bias"], 4),
            "reward_bias_stderr": round(errors["reward_bias_stderr"], 4),
            "next_observation_rmse": round(errors["next_observation_rmse"], 4),
        }
        print(name, label, out[label], flush=True)
    out["seconds"] = round(time.perf_counter() - t0, 1)
    return out


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["halfcheetah", "hopper"])
    parser.add_argument("--updates", type=int, default=1000, help="SAC updates on real data")
    parser.add_argument("--start-states", type=int, default=200)
    parser.add_argument("--cache", type=Path, default=Path("/tmp/stored_labels"))
    args = parser.parse_args(argv)
    results = {
        name: measure(name, updates=args.updates, start_states=args.start_states, cache=args.cache)
        for name in args.tasks
    }
    print(json.dumps(results))
    return results


if __name__ == "__main__":
    main()
