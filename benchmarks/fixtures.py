"""The fixed inputs of a controlled experiment (``mechanism.py``): data, model and evaluation.

- a real buffer saved once: the real transitions of one short recipe run
  (:func:`recipe_buffer`) or random ones (``torchrl_demorl.data.random_transitions``);
- a world model fitted on it once, for a fixed number of epochs (:func:`fit_world_model`,
  seeded, no early stop: the fit repeats), loaded by every run;
- evaluation episodes with fixed reset seeds (:class:`SeededEvaluator`), so that every run
  is scored on the same initial states.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import torch
from provenance import ROOT
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_demorl.data import TRANSITION_KEYS
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel, WorldModelTrainer


def recipe_buffer(overrides: list[str], run_dir: Path) -> tuple[TensorDictBase, dict]:
    """The real buffer of ``recipes/demorl.py <overrides>`` (run unless its checkpoint exists).

    Returns the transitions and where they come from: the command (relative to the
    repository) and the recipe run's eval steps and returns.
    """
    cmd = [sys.executable, str(ROOT / "recipes" / "demorl.py"), *overrides]
    cmd += [f"run_dir={run_dir}", "overwrite=true"]
    if not (run_dir / "checkpoint.pt").exists():
        print(" ".join(cmd), flush=True)
        subprocess.run(cmd, check=True, cwd=ROOT)
    ckpt = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    source = {
        "command": " ".join(["python", *cmd[1:]]).replace(str(ROOT) + "/", ""),
        "recipe_eval_steps": list(ckpt["progress"]["eval_steps"]),
        "recipe_eval_returns": [round(float(r), 2) for r in ckpt["progress"]["eval_returns"]],
    }
    return ckpt["real_buffer"]["data"], source


def save_buffer(path: Path, data: TensorDictBase, source: dict) -> None:
    """The transitions (float32) and their ``source`` in one file."""
    data = data.select(*TRANSITION_KEYS).apply(lambda x: x.float() if x.is_floating_point() else x)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"transitions": data.clone(), **source}, path)


def load_buffer(path: Path) -> dict:
    """What :func:`save_buffer` wrote: ``transitions`` and the source's entries."""
    return torch.load(path, weights_only=False)


def build_world_model(env_id: str, obs_dim: int, act_dim: int, *, seed: int) -> WorldModel:
    """The default ensemble, seeded, with the termination function of ``env_id``."""
    torch.manual_seed(seed)
    ensemble = ProbabilisticEnsemble(obs_dim + act_dim, obs_dim + 1)
    return WorldModel(ensemble, observation_dim=obs_dim, action_dim=act_dim, termination_fn=env_id)


def fit_world_model(
    path: Path, env_id: str, data: TensorDictBase, *, epochs: int, lr: float, seed: int
) -> dict:
    """Fit :func:`build_world_model` on ``data`` for exactly ``epochs`` epochs; save it to ``path``.

    Returns the fit's summary (epochs, elites, elite holdout MSE, transitions, seconds).
    """
    obs_dim, act_dim = data["observation"].shape[-1], data["action"].shape[-1]
    model = build_world_model(env_id, obs_dim, act_dim, seed=seed)
    trainer = WorldModelTrainer(
        model,
        lr=lr,
        max_epochs=epochs,
        patience=epochs,  # never stops early: exactly `epochs` epochs
        generator=torch.Generator().manual_seed(seed),
    )
    metrics = trainer.fit(data)
    summary = {k: metrics[k] for k in ("epochs", "elites", "elite_holdout_mse", "num_transitions")}
    summary["seconds"] = round(metrics["seconds"], 1)
    torch.save({"state_dict": model.state_dict(), "fit": summary}, path)
    return summary


def load_world_model(path: Path, env_id: str, obs_dim: int, act_dim: int, *, seed: int):
    """The model :func:`fit_world_model` saved (eval mode) and its fit's summary."""
    saved = torch.load(path, weights_only=False)
    model = build_world_model(env_id, obs_dim, act_dim, seed=seed)
    model.load_state_dict(saved["state_dict"])
    return model.eval(), saved["fit"]


class SeededEvaluator:
    """Deterministic-actor returns in the real env, all episodes stepped in lockstep.

    Episode ``i`` resets with seed ``seed + i`` in every evaluation, so every run and
    arm is scored on the same initial states; one batched actor call per step.

    Args:
        env_id: the gymnasium env.

    Keyword Args:
        episodes: episodes per evaluation.
        max_steps: steps at most per episode.
        seed: reset seed of the first episode.
    """

    def __init__(self, env_id: str, *, episodes: int, max_steps: int, seed: int) -> None:
        import gymnasium as gym

        self.envs = [gym.make(env_id) for _ in range(episodes)]
        self.max_steps = max_steps
        self.seed = seed

    @torch.no_grad()
    def __call__(self, actor) -> list[float]:
        n = len(self.envs)
        obs = np.stack([env.reset(seed=self.seed + i)[0] for i, env in enumerate(self.envs)])
        returns = np.zeros(n)
        alive = np.ones(n, dtype=bool)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            for _ in range(self.max_steps):
                idx = np.flatnonzero(alive)
                td = TensorDict({"observation": torch.as_tensor(obs[idx], dtype=torch.float32)})
                td.batch_size = [len(idx)]
                actions = actor(td)["action"].numpy()
                for j, i in enumerate(idx):
                    o, r, terminated, truncated, _ = self.envs[i].step(actions[j])
                    obs[i] = o
                    returns[i] += r
                    if terminated or truncated:
                        alive[i] = False
                if not alive.any():
                    break
        return [round(float(r), 3) for r in returns]
