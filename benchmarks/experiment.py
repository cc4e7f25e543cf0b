"""Parts of a controlled experiment (``mechanism.py``): fixed inputs, seeded evaluation, runs.

- a real buffer saved once (:func:`prepare_inputs`): the real transitions of one short
  recipe run (:func:`recipe_buffer`) or random ones (``random_transitions``);
- a world model fitted on it once, for a fixed number of epochs (:func:`fit_world_model`,
  seeded, no early stop: the fit repeats), loaded by every run;
- evaluation episodes with fixed reset seeds (:class:`SeededEvaluator`), so that every run
  is scored on the same initial states;
- runs side by side in spawned processes, one thread each (:func:`side_by_side`, :func:`quiet`),
  each result written atomically (:func:`write_json`).
"""

from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import torch
from provenance import ROOT
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_demorl.data import TRANSITION_KEYS, make_transition_buffer, random_transitions
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel, WorldModelTrainer


def input_files(out: Path, name: str) -> tuple[Path, Path]:
    """Where a task's fixed real buffer and world model are saved under ``out``."""
    return out / f"{name}_real_buffer.pt", out / f"{name}_world_model.pt"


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


def prepare_inputs(
    buffer: Path,
    model: Path,
    env_id: str,
    *,
    recipe: list[str] | None,
    run_dir: Path | None = None,
    random_steps: int,
    epochs: int,
    lr: float,
    seed: int,
) -> None:
    """Save the real buffer, then fit the world model on it, each unless its file exists.

    Args:
        buffer: the buffer's file (:func:`save_buffer`).
        model: the world model's file (:func:`fit_world_model`).
        env_id: the env (the model's termination function).

    Keyword Args:
        recipe: the overrides of the recipe run whose real buffer is saved, in ``run_dir``;
            ``None``: ``random_steps`` random transitions.
        run_dir: the recipe run's directory.
        random_steps: transitions of the random buffer.
        epochs: the model's epochs (exactly).
        lr: the model's learning rate.
        seed: the recipe run's, the random transitions' and the model fit's seed.
    """
    if not buffer.exists() and recipe is None:
        data = random_transitions(env_id, random_steps, seed=seed)
        command = f"random_transitions({env_id!r}, {random_steps}, seed={seed})"
        save_buffer(buffer, data, {"command": command})
    elif not buffer.exists():
        save_buffer(buffer, *recipe_buffer(recipe, run_dir))
    if not model.exists():
        data = load_buffer(buffer)["transitions"]
        fit = fit_world_model(model, env_id, data, epochs=epochs, lr=lr, seed=seed)
        print(f"# {model.name}: world model fit {fit}", flush=True)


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


def describe_inputs(buffer: Path, model: Path) -> list[str]:
    """Markdown list items: where the saved buffer came from, and the model's fit."""
    lines = []
    if buffer.exists():
        saved = load_buffer(buffer)
        recipe = saved.get("recipe_eval_returns")
        recipe = f" (recipe eval returns {recipe})" if recipe is not None else ""
        lines.append(f"- `{buffer.name}`: `{saved['command']}`{recipe}")
    if model.exists():
        lines.append(f"- `{model.name}`: {torch.load(model, weights_only=False)['fit']}")
    return lines


def load_inputs(buffer: Path, model: Path, env_id: str, *, seed: int):
    """What :func:`prepare_inputs` saved: ``D_ENV`` as a replay buffer, and the world model."""
    data = load_buffer(buffer)["transitions"]
    obs_dim, act_dim = data["observation"].shape[-1], data["action"].shape[-1]
    world_model, _ = load_world_model(model, env_id, obs_dim, act_dim, seed=seed)
    d_env = make_transition_buffer(len(data))
    d_env.extend(data)
    return d_env, world_model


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


def quiet() -> None:
    """One thread per process; no per-buffer INFO lines from torchrl."""
    import logging
    import warnings

    torch.set_num_threads(1)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", message=".*settotalmass.*")


def side_by_side(fn, items: list, workers: int):
    """``map(fn, items)``, in ``workers`` spawned processes when more than one."""
    if workers <= 1:
        yield from map(fn, items)
        return
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        yield from pool.map(fn, items)


def write_json(path: Path, value) -> None:
    """Atomically: a stopped run leaves no half-written file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{id(value)}.tmp")
    tmp.write_text(json.dumps(value))
    tmp.replace(path)


def read_json(path: Path):
    """What :func:`write_json` wrote; ``None`` when there is none (or it is not JSON)."""
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None
