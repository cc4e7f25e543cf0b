"""Parts of a controlled experiment (``mechanism.py``): fixed inputs, seeded evaluation, runs.

- a real buffer saved once (:func:`prepare_inputs`): the real transitions of one short
  recipe run (:func:`recipe_buffer`) or random ones (``random_transitions``);
- a world model fitted on it once, for a fixed number of epochs (:func:`fit_world_model`,
  seeded, no early stop: the fit repeats), loaded by every run (:func:`load_model_env`);
- evaluation episodes with fixed reset seeds (the library's ``SeededEvaluator``), so that every run
  is scored on the same initial states, at evenly spaced points (:func:`eval_schedule`),
  outside the run's random stream (:func:`evaluate`);
- the figures of a round's imagined data (:func:`round_data_figures`);
- recipe runs as one resumable Hydra multirun, two side by side (:func:`recipe_sweep`);
- runs side by side in spawned processes, one thread each (:func:`side_by_side`, :func:`quiet`),
  their time per part (:class:`Stopwatch`), each result written atomically (:func:`write_json`).
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from multiprocessing import get_context
from pathlib import Path

import torch
from provenance import ROOT
from tensordict import TensorDictBase
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv

from torchrl_demorl.data import TRANSITION_KEYS, make_transition_buffer, random_transitions
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.evaluation import label_errors, newest_transitions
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


def describe_inputs(out: Path, names: Iterable[str]) -> list[str]:
    """Markdown list items: per task of ``names``, where its saved buffer under ``out`` came
    from (:func:`input_files`), and its model's fit."""
    lines = []
    for buffer, model in (input_files(out, name) for name in names):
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


def load_model_env(buffer: Path, model: Path, env_id: str, *, fit_seed: int, seed: int):
    """:func:`load_inputs`, and the model env on the world model, its sampling seeded.

    Args:
        buffer: the buffer's file (:func:`input_files`).
        model: the world model's file.
        env_id: the gymnasium env (its specs).

    Keyword Args:
        fit_seed: the seed :func:`prepare_inputs` fitted the model with.
        seed: the seed of the model's and the model env's sampling.

    Returns ``D_ENV``, the real env (``DoubleToFloat``: its specs) and the model env.
    """
    real_buffer, world_model = load_inputs(buffer, model, env_id, seed=fit_seed)
    world_model.generator = torch.Generator().manual_seed(seed)
    spec_env = TransformedEnv(GymEnv(env_id), DoubleToFloat())
    model_env = EnsembleModelEnv.from_env(
        spec_env, world_model, generator=torch.Generator().manual_seed(seed)
    )
    return real_buffer, spec_env, model_env


def eval_schedule(updates: int, points: int) -> list[int]:
    """``points`` evenly spaced update counts from 0 to ``updates``.

    Examples:
        >>> eval_schedule(4000, 5)
        [0, 1000, 2000, 3000, 4000]
    """
    if points < 2:
        return [updates]
    return sorted({round(i * updates / (points - 1)) for i in range(points)})


def evaluate(evaluator, actor, *, cache: Path | None = None) -> list[float]:
    """``evaluator(actor)``'s returns, outside the caller's random stream.

    Args:
        evaluator: a ``torchrl_demorl.evaluation.SeededEvaluator`` (or any ``actor -> returns``).
        actor: the policy scored.

    Keyword Args:
        cache: a JSON file holding these returns: read if it exists, else written (the
            same initial weights in every arm of a seed are scored once).
    """
    if cache is not None and (cached := read_json(cache)) is not None:
        return cached
    with torch.random.fork_rng(devices=[]):
        returns = [round(float(r), 3) for r in evaluator(actor)]
    if cache is not None:
        write_json(cache, returns)
    return returns


def round_data_figures(d_mpc, new: int, *, imagined_draws: float, label_replay, count: int):
    """Issue 18's figures of a round's data: draws per imagined transition until the next
    round, and the one-step label bias of ``count`` of the newest transitions against the
    simulator at the same ``(s, a)`` (evenly spaced: no random draw).

    Args:
        d_mpc: the imagined replay buffer after the round.
        new: the transitions the round added.

    Keyword Args:
        imagined_draws: imagined rows SAC draws until the next round.
        label_replay: a ``SimulatorReplay`` with ``gamma=1`` (one step).
        count: newest transitions checked against the simulator (at most ``new``).
    """
    figures = {"imagined_draws_per_transition": imagined_draws / max(1, len(d_mpc))}
    if new:
        newest = newest_transitions(d_mpc, new, count=min(count, new))
        errors = label_errors(newest, label_replay)
        figures |= {f"label_{k}": float(v) for k, v in errors.items() if k != "transitions"}
    return figures


class Stopwatch:
    """Seconds spent in each named part of a run: ``with clock("sac"): ...``.

    Args:
        *parts: the parts' names, in the order of :meth:`seconds`.
    """

    def __init__(self, *parts: str) -> None:
        self.start = time.perf_counter()
        self.parts = dict.fromkeys(parts, 0.0)

    @contextmanager
    def __call__(self, part: str):
        """Add the block's time to ``part``; yields the block's seconds so far (a function)."""
        t0 = time.perf_counter()
        try:
            yield lambda: time.perf_counter() - t0
        finally:
            self.parts[part] += time.perf_counter() - t0

    def seconds(self) -> dict:
        """Each part's seconds and the ``total`` since the start, to 0.1 s."""
        total = round(time.perf_counter() - self.start, 1)
        return {k: round(v, 1) for k, v in self.parts.items()} | {"total": total}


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


def critic_figures(loss, real_buffer, replay, *, count: int = 16) -> dict:
    """SAC's ``min Q(s, pi(s))`` minus the policy's soft Monte-Carlo return in the simulator.

    From ``count`` real states evenly spaced in ``D_ENV`` (the same in every arm), outside
    SAC's random stream: positive, the critic promises more than its policy earns (issue 18:
    a critic trained on the planner's actions, judged at the policy's own).
    """
    from torchrl_demorl.evaluation import critic_overestimation

    data = real_buffer[:]
    index = torch.linspace(0, len(data) - 1, count).round().long()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        out = critic_overestimation(loss, data["observation"][index], replay)
    return {k: out[k] for k in ("q", "soft_return", "overestimation", "overestimation_stderr")}


def recipe_sweep(root: str, *, seeds: list[int], overrides: list[str], sub: str) -> None:
    """One ``recipes/demorl.py --multirun`` over ``seeds`` (the command printed first), two runs
    side by side with one thread each, resumable (``resume=auto``), into
    ``<root>/<sub>/seed<seed>``."""
    cmd = [
        sys.executable, str(ROOT / "recipes" / "demorl.py"), "--multirun",
        "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={root}/.hydra",
        f"seed={','.join(map(str, seeds))}", "threads=1", "resume=auto", "logger.backend=csv",
        f"run_dir={root}/{sub}/seed${{seed}}", *overrides,
    ]  # fmt: skip
    print(shlex.join(cmd), flush=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline"}
    subprocess.run(cmd, check=True, cwd=ROOT, env=env)


def env_overrides(kwargs: dict) -> list[str]:
    """``+task.env_kwargs.<k>=<v>`` recipe overrides of env keyword arguments (nested dicts
    as Hydra's ``{k: v}``)."""

    def value(v) -> str:
        if isinstance(v, dict):
            return "{" + ",".join(f"{k}:{value(x)}" for k, x in v.items()) + "}"
        if v is None:
            return "null"
        return str(v).lower() if isinstance(v, bool) else str(v)

    return [f"+task.env_kwargs.{k}={value(v)}" for k, v in kwargs.items()]
