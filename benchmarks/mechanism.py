"""The mechanism experiment: does SAC learn faster from the planner's imagined data than from MBPO's?

    python benchmarks/mechanism.py                                # everything missing, then the report
    python benchmarks/mechanism.py --updates 4000 --workers 2     # the budget, two runs side by side
    python benchmarks/mechanism.py --report-only                  # tables, figures, JSON from the runs

The claim of the paper, isolated from exploration and budgets: the real data
is the same for every arm (one fixed buffer of 10,000 HalfCheetah-v5 / Hopper-v5
steps from ONE short SAC recipe run, saved under ``--out``), and so is the
world model (one ensemble fitted on that buffer for a fixed number of epochs,
:data:`MODEL_EPOCHS`, termination function of the env id, cached under
``--out``). From identical initial SAC weights per seed (``torch.manual_seed(seed)``
before building), SAC (TorchRL's ``SACLoss`` via ``make_sac_loss``, ``SoftUpdate``
polyak 0.995, Adam 3e-4 for actor, critics and entropy, batch 256, gamma 0.99,
MBPO's target entropy) is trained for ``--updates`` gradient updates on
``MixedReplayBuffer(D_ENV, D_MPC, real_ratio=0.05)`` (MBPO's ratio), where the
imagined data ``D_MPC`` is refreshed every ``--refresh-every`` updates (one
"model round", with the current actor) by one of the arms:

- ``mbpo``: MBPO's policy rollouts (``ModelRolloutCollector(policy=actor)``,
  actions sampled), MBPO's rollout length for the task at 10k steps: 1 on both
  (HalfCheetah ``rollout_schedule [20, 150, 1, 1]``; Hopper ``[20, 150, 1, 15]``,
  still 1 before epoch 20; jannerm/mbpo ``examples/config/*/0.py``);
- ``demorl``: the DMD-MPC planner with the CEM elite utility (:data:`PLANNERS`),
  horizon 5 (the paper's schedule starts at 5), through the same collector;
- ``mopac``: the same planner with the MPPI utility, temperature 1;
- ``none``: no imagined data (``real_ratio`` 1): what the real buffer alone gives.

Every round draws the same number of start states (``--start-states``) from
``D_ENV`` in every arm, and the *same* states (the round's draw is seeded by
seed and round, outside SAC's random stream). MBPO makes one transition per
start state (length 1), the planners up to 5 (``H = 5``, fewer after a predicted
termination): the planners' ``D_MPC`` holds up to 5x as many transitions, of
the same start states. ``D_MPC`` keeps the last :data:`RETAIN_ROUNDS` rounds
(MBPO keeps one epoch, 4 model rounds). MBPO itself makes 100,000 rollouts per
round for 10,000 (HalfCheetah) / 5,000 (Hopper) updates, 10 / 20 start states
per update; the budget here is scaled down (the report states the ratio).

Each run evaluates the actor (deterministic) in the real env at
``--eval-points`` evenly spaced update counts (0 to ``--updates``),
``--eval-episodes`` episodes with fixed seeds (the same in every run), capped
at ``--max-episode-steps`` steps. The planner arms also log the planner's true
gain per round (``true_gain=SimulatorReplay(env_id)``, first 32 start states:
the plan's true 5-step return minus the policy's own, replayed in MuJoCo).

The report (``table.md``, one PNG per task, ``README.md``, one JSON line last)
gives per task the mean eval return per arm at each update count; the paired
differences demorl - mbpo, mopac - mbpo and demorl - none with a bootstrap 95%
interval over seeds (`stats.BOOTSTRAP_RESAMPLES` resamples, fixed RNG), at each
update count and for the mean over the eval points after 0 (at 0 every arm has
the same weights: the difference is 0 by construction); and the planners' mean
true gain. The target (:data:`TARGET`) is fixed here, before the runs.

Sizing of the committed results (the defaults): 2 tasks x 4 arms x 5 seeds =
40 runs on 2 shared CPU cores, two runs side by side with one thread each, in
about 80 minutes. The design was kept whole; what was cut is the SAC budget
(:data:`SIZING`): 2,500 updates per run, a ``D_MPC`` round every 625 updates
(4 rounds) of 250 start states, 5 eval points, the full 10 episodes of up to
1,000 steps.

Resumable: each run writes ``runs/<task>_<arm>_seed<k>.json`` when it ends; a
rerun skips the runs whose file exists with the same settings.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import torch
from provenance import ROOT, provenance
from stats import excludes_zero_above, paired_bootstrap
from tensordict import TensorDict
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_demorl.collectors import ModelRolloutCollector
from torchrl_demorl.data import (
    TRANSITION_KEYS,
    MixedReplayBuffer,
    make_transition_buffer,
    random_transitions,
)
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.evaluation import SimulatorReplay
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel, WorldModelTrainer
from torchrl_demorl.objectives import SoftStateValue, make_sac_loss, make_sac_modules
from torchrl_demorl.planners import DMDMPCPlanner, DMDMPCPlannerConfig

RESULTS = ROOT / "benchmarks" / "results" / "mechanism"

# ---------------------------------------------------------------- frozen settings
# Fixed before the runs; the planner settings were chosen on the planner-gain diagnostic
# (benchmarks/planner_gain.py), not on this experiment.
REAL_STEPS = 10_000  # real transitions in the fixed buffer
BUFFER_SEED = 0  # the one recipe run that makes the buffer, and the model fit
MODEL_EPOCHS = 25  # fixed number of epochs (no early stop): the fit repeats; ~1,600 steps
MODEL_LR = 3e-3  # the recipe's model learning rate
REAL_RATIO = 0.05  # MBPO's share of real transitions in each SAC batch
BATCH_SIZE = 256
GAMMA = 0.99
POLYAK = 0.995
LR = 3e-4  # actor, critics and entropy coefficient
PLANNER_HORIZON = 5  # the paper's horizon schedule starts at 5
RETAIN_ROUNDS = 4  # D_MPC keeps the last 4 rounds (MBPO: one epoch = 4 model rounds)
TRUE_GAIN_STATES = 32  # start states per round replayed in the simulator
EVAL_SEED = 10_000  # episode i of every evaluation resets with seed EVAL_SEED + i

PLANNERS = {
    "demorl": dict(
        utility="cem",
        elite_fraction=0.1,
        alpha=1.0,
        optim_steps=5,
        action_std=0.5,
        num_candidates=100,
        sample_shift=False,
        scoring="mean",
        execution="open_loop",
        never_worse=True,
    ),
}
# the same planner with MPPI's exponential utility (not the mopac preset's own settings)
PLANNERS["mopac"] = {**PLANNERS["demorl"], "utility": "mppi", "temperature": 1.0}
ARMS = ("mbpo", "demorl", "mopac", "none")
COMPARISONS = (("demorl", "mbpo"), ("mopac", "mbpo"), ("demorl", "none"))
TARGET = (
    "at equal updates (the full budget, the last eval point), SAC trained on the demorl "
    "planner's data beats SAC trained on MBPO's rollouts: the bootstrap 95% interval of the "
    "paired difference demorl - mbpo above zero on at least one of the two tasks"
)


@dataclass(frozen=True)
class Task:
    env_id: str
    target_entropy: float  # MBPO's: -|A| rounded as in its configs
    mbpo_rollout_length: int  # MBPO's rollout length at 10k real steps
    mbpo_updates_per_round: int  # 250 env steps x MBPO's updates per step
    recipe_task: str | None  # recipe task that makes the buffer; None: random transitions
    max_episode_steps: int


TASKS = {
    "halfcheetah": Task("HalfCheetah-v5", -3.0, 1, 250 * 40, "halfcheetah", 1000),
    "hopper": Task("Hopper-v5", -1.0, 1, 250 * 20, "hopper", 1000),
    # for the tests: random transitions, no recipe run
    "pendulum": Task("Pendulum-v1", -1.0, 1, 250 * 20, None, 200),
}
MBPO_ROLLOUTS_PER_ROUND = 100_000
SIZING = (
    "The whole design was kept (2 tasks x 4 arms x 5 paired seeds, 10 eval episodes of up to "
    "1,000 steps); the SAC budget was cut to fit about 80 minutes on the 2 shared CPU cores "
    "with two runs side by side, one thread each. A timing run (HalfCheetah, 1,500 updates, "
    "3 rounds of 200 start states) took 66 s for mbpo and 88 s for demorl: SAC ~34 ms an "
    "update, the planner ~50 ms a start state (100 candidates x 5 steps x 5 iterations), an "
    "evaluation ~5 s. Hence 2,500 updates per run (MBPO makes 10,000 / 5,000 updates per "
    "model round alone), 4 rounds of 250 start states (0.4 start states per update; MBPO: "
    "10 on HalfCheetah, 20 on Hopper), evaluated at 0, 625, 1,250, 1,875 and 2,500 updates."
)


@dataclass(frozen=True)
class RunSpec:
    task: str
    arm: str
    seed: int
    updates: int
    refresh_every: int
    start_states: int
    eval_points: int
    eval_episodes: int
    max_episode_steps: int
    out: str

    @property
    def path(self) -> Path:
        return Path(self.out) / "runs" / f"{self.task}_{self.arm}_seed{self.seed}.json"

    def settings(self) -> dict:
        s = asdict(self)
        s.pop("out")
        return s


# ---------------------------------------------------------------- data and model
def recipe_command(task: Task, run_dir: Path) -> list[str]:
    """The short SAC recipe run whose real buffer becomes ``D_ENV`` (UTD 1, 1,000 random steps)."""
    return [
        sys.executable,
        str(ROOT / "recipes" / "demorl.py"),
        f"task={task.recipe_task}",
        "preset=sac",
        "scale=cpu",
        f"task.total_steps={REAL_STEPS}",
        "task.utd_ratio=1",
        "task.epoch_steps=1000",
        f"seed={BUFFER_SEED}",
        "threads=1",
        "logger.backend=none",
        f"run_dir={run_dir}",
        "overwrite=true",
    ]


def real_buffer_path(out: Path, name: str) -> Path:
    return out / f"{name}_real_buffer.pt"


def make_real_buffer(name: str, out: Path, *, steps: int = REAL_STEPS, run_dir: Path | None = None):
    """Save the fixed real buffer of ``name``: the recipe run, or ``steps`` random transitions."""
    task = TASKS[name]
    path = real_buffer_path(out, name)
    if path.exists():
        return
    out.mkdir(parents=True, exist_ok=True)
    if task.recipe_task is None:
        data = random_transitions(task.env_id, steps, seed=BUFFER_SEED)
        source = {"command": f"random_transitions({task.env_id!r}, {steps}, seed={BUFFER_SEED})"}
    else:
        run_dir = run_dir or Path("/tmp/mechanism_buffers") / name
        checkpoint = run_dir / "checkpoint.pt"
        cmd = recipe_command(task, run_dir)
        if not checkpoint.exists():
            print(" ".join(cmd), flush=True)
            subprocess.run(cmd, check=True, cwd=ROOT)
        ckpt = torch.load(checkpoint, weights_only=False)
        data = ckpt["real_buffer"]["data"]
        source = {
            "command": " ".join(["python", *cmd[1:]]).replace(str(ROOT) + "/", ""),
            "recipe_eval_steps": list(ckpt["progress"]["eval_steps"]),
            "recipe_eval_returns": [round(float(r), 2) for r in ckpt["progress"]["eval_returns"]],
        }
    data = data.select(*TRANSITION_KEYS)
    data = data.apply(lambda x: x.float() if x.is_floating_point() else x)
    torch.save({"transitions": data.clone(), **source}, path)


def load_real_buffer(out: Path, name: str) -> dict:
    return torch.load(real_buffer_path(out, name), weights_only=False)


def build_world_model(task: Task, obs_dim: int, act_dim: int) -> WorldModel:
    torch.manual_seed(BUFFER_SEED)
    ensemble = ProbabilisticEnsemble(obs_dim + act_dim, obs_dim + 1)
    return WorldModel(
        ensemble, observation_dim=obs_dim, action_dim=act_dim, termination_fn=task.env_id
    )


def fit_world_model(name: str, out: Path, *, epochs: int = MODEL_EPOCHS) -> None:
    """Fit the task's ensemble on its fixed buffer once (``<task>_world_model.pt``)."""
    path = out / f"{name}_world_model.pt"
    if path.exists():
        return
    task = TASKS[name]
    data = load_real_buffer(out, name)["transitions"]
    model = build_world_model(task, data["observation"].shape[-1], data["action"].shape[-1])
    trainer = WorldModelTrainer(
        model,
        lr=MODEL_LR,
        max_epochs=epochs,
        patience=epochs,  # never stops early: exactly `epochs` epochs
        generator=torch.Generator().manual_seed(BUFFER_SEED),
    )
    metrics = trainer.fit(data)
    summary = {k: metrics[k] for k in ("epochs", "elites", "elite_holdout_mse", "num_transitions")}
    summary["seconds"] = round(metrics["seconds"], 1)
    torch.save({"state_dict": model.state_dict(), "fit": summary}, path)
    print(f"# {name}: world model fit {summary}", flush=True)


def load_world_model(name: str, out: Path, obs_dim: int, act_dim: int) -> tuple[WorldModel, dict]:
    saved = torch.load(out / f"{name}_world_model.pt", weights_only=False)
    model = build_world_model(TASKS[name], obs_dim, act_dim)
    model.load_state_dict(saved["state_dict"])
    model.eval()
    return model, saved["fit"]


def quiet() -> None:
    """One thread per process; no per-buffer INFO lines from torchrl."""
    import logging
    import warnings

    torch.set_num_threads(1)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", message=".*settotalmass.*")


def prepare_task(
    name: str, out: str, model_epochs: int = MODEL_EPOCHS, real_steps: int = REAL_STEPS
) -> str:
    quiet()
    make_real_buffer(name, Path(out), steps=real_steps)
    fit_world_model(name, Path(out), epochs=model_epochs)
    return name


# ---------------------------------------------------------------- evaluation
class Evaluator:
    """Deterministic-actor returns in the real env, all episodes stepped in lockstep.

    Episode ``i`` resets with seed ``EVAL_SEED + i`` in every evaluation, so every run
    and arm is scored on the same initial states; one batched actor call per step.
    """

    def __init__(self, env_id: str, *, episodes: int, max_steps: int) -> None:
        import gymnasium as gym

        self.envs = [gym.make(env_id) for _ in range(episodes)]
        self.max_steps = max_steps

    @torch.no_grad()
    def __call__(self, actor) -> list[float]:
        n = len(self.envs)
        obs = np.stack([env.reset(seed=EVAL_SEED + i)[0] for i, env in enumerate(self.envs)])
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


# ---------------------------------------------------------------- one run
def make_planner(arm: str, model_env, actor, loss, seed: int) -> DMDMPCPlanner:
    return DMDMPCPlannerConfig.from_config(PLANNERS[arm]).make(
        model_env,
        actor,
        SoftStateValue.from_sac_loss(loss),
        horizon=PLANNER_HORIZON,
        generator=torch.Generator().manual_seed(seed),
    )


def eval_schedule(updates: int, points: int) -> list[int]:
    """``points`` evenly spaced update counts from 0 to ``updates``.

    Examples:
        >>> eval_schedule(4000, 5)
        [0, 1000, 2000, 3000, 4000]
    """
    if points < 2:
        return [updates]
    return sorted({round(i * updates / (points - 1)) for i in range(points)})


def initial_returns(spec: RunSpec, evaluator: Evaluator, actor) -> list[float]:
    """Eval returns of the seed's initial actor, cached per (task, seed, eval settings)."""
    path = (
        Path(spec.out)
        / "runs"
        / "initial"
        / f"{spec.task}_seed{spec.seed}_{spec.eval_episodes}x{spec.max_episode_steps}.json"
    )
    if path.exists():
        return json.loads(path.read_text())
    with torch.random.fork_rng(devices=[]):
        returns = evaluator(actor)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{id(actor)}.tmp")
    tmp.write_text(json.dumps(returns))
    tmp.replace(path)
    return returns


def run_one(spec: RunSpec) -> dict:
    """Train one SAC from the seed's initial weights on one arm's data; write its JSON."""
    quiet()
    t_start = time.perf_counter()
    task = TASKS[spec.task]
    out = Path(spec.out)
    data = load_real_buffer(out, spec.task)["transitions"]
    obs_dim, act_dim = data["observation"].shape[-1], data["action"].shape[-1]
    world_model, _ = load_world_model(spec.task, out, obs_dim, act_dim)
    world_model.generator = torch.Generator().manual_seed(spec.seed)
    spec_env = TransformedEnv(GymEnv(task.env_id), DoubleToFloat())
    model_env = EnsembleModelEnv.from_env(
        spec_env, world_model, generator=torch.Generator().manual_seed(spec.seed)
    )
    real_buffer = make_transition_buffer(len(data))
    real_buffer.extend(data)

    # identical initial weights in every arm of a seed
    torch.manual_seed(spec.seed)
    actor, qvalue = make_sac_modules(obs_dim, spec_env.action_spec)
    loss, target_updater = make_sac_loss(
        actor, qvalue, gamma=GAMMA, polyak=POLYAK, target_entropy=task.target_entropy
    )
    # fused Adam, as the recipe: one kernel per parameter group
    optimizers = [
        torch.optim.Adam(loss.actor_network_params.values(True, True), lr=LR, fused=True),
        torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=LR, fused=True),
        torch.optim.Adam([loss.log_alpha], lr=LR, fused=True),
    ]

    collector, imagined = None, None
    if spec.arm == "mbpo":
        horizon = task.mbpo_rollout_length
        collector = ModelRolloutCollector(
            model_env,
            real_buffer,
            policy=actor,
            num_start_states=spec.start_states,
            horizon=horizon,
        )
    elif spec.arm in PLANNERS:
        horizon = PLANNER_HORIZON
        planner = make_planner(spec.arm, model_env, actor, loss, spec.seed)
        collector = ModelRolloutCollector(
            model_env,
            real_buffer,
            planner=planner,
            num_start_states=spec.start_states,
            horizon=horizon,
            true_gain=SimulatorReplay(task.env_id, gamma=GAMMA, seed=spec.seed),
            true_gain_states=min(TRUE_GAIN_STATES, spec.start_states),
        )
    elif spec.arm != "none":
        raise ValueError(f"unknown arm {spec.arm!r}; expected one of {ARMS}")
    if collector is not None:
        imagined = make_transition_buffer(RETAIN_ROUNDS * spec.start_states * horizon)
    mixed = MixedReplayBuffer(
        real_buffer,
        imagined,
        real_ratio=REAL_RATIO if collector is not None else 1.0,
        batch_size=BATCH_SIZE,
    )
    evaluator = Evaluator(
        task.env_id, episodes=spec.eval_episodes, max_steps=spec.max_episode_steps
    )

    eval_at = eval_schedule(spec.updates, spec.eval_points)
    evals, rounds = [], []
    timers = {"sac": 0.0, "imagine": 0.0, "eval": 0.0}
    for update in range(spec.updates + 1):
        if update in eval_at:
            t0 = time.perf_counter()
            if update == 0:  # the seed's initial weights: the same in every arm, scored once
                returns = initial_returns(spec, evaluator, actor)
            else:
                with torch.random.fork_rng(devices=[]):
                    returns = evaluator(actor)
            evals.append({"updates": update, "returns": returns, "mean": float(np.mean(returns))})
            timers["eval"] += time.perf_counter() - t0
        if update == spec.updates:
            break
        if collector is not None and update % spec.refresh_every == 0:
            t0 = time.perf_counter()
            round_index = update // spec.refresh_every
            # The round's start states (and MBPO's sampled actions) come from a stream seeded
            # by (seed, round), so every arm of a seed plans from the same states, and SAC's
            # own sampling stream is not shifted by how much randomness an arm's round used.
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(1_000_003 * spec.seed + round_index)
                batch = collector.next_batch()
            imagined.extend(batch)
            stats = {k: float(v) for k, v in collector.last_stats.items()}
            stats.update(updates=update, seconds=round(time.perf_counter() - t0, 2))
            rounds.append(stats)
            timers["imagine"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        losses = loss(mixed.sample())
        total = losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]
        for opt in optimizers:
            opt.zero_grad(set_to_none=True)
        total.backward()
        for opt in optimizers:
            opt.step()
        target_updater.step()
        timers["sac"] += time.perf_counter() - t0

    result = {
        **spec.settings(),
        "env_id": task.env_id,
        "horizon": horizon if collector is not None else 0,
        "evals": evals,
        "rounds": rounds,
        "final_alpha": float(loss.log_alpha.detach().exp()),
        "seconds": {k: round(v, 1) for k, v in timers.items()}
        | {"total": round(time.perf_counter() - t_start, 1)},
    }
    spec.path.parent.mkdir(parents=True, exist_ok=True)
    tmp = spec.path.with_suffix(".tmp")
    tmp.write_text(json.dumps(result))
    tmp.replace(spec.path)  # atomic: a stopped run leaves no half-written file
    return result


def is_done(spec: RunSpec) -> bool:
    if not spec.path.exists():
        return False
    try:
        saved = json.loads(spec.path.read_text())
    except json.JSONDecodeError:
        return False
    return all(saved.get(k) == v for k, v in spec.settings().items())


# ---------------------------------------------------------------- report
def load_runs(out: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))]


def summarise(runs: list[dict]) -> dict:
    """Per task: mean return per arm and eval point, paired differences, true gains."""
    summary = {}
    for name in sorted({r["task"] for r in runs}):
        task_runs = [r for r in runs if r["task"] == name]
        # Only seeds that every arm of the task has finished: every figure is over the
        # same paired seeds (a stopped sweep leaves its last seed out, listed as partial).
        arm_names = {r["arm"] for r in task_runs}
        seed_sets = [{r["seed"] for r in task_runs if r["arm"] == a} for a in arm_names]
        complete = set.intersection(*seed_sets)
        partial = sorted(set.union(*seed_sets) - complete)
        task_runs = [r for r in task_runs if r["seed"] in complete]
        by_arm = {
            arm: {r["seed"]: r for r in task_runs if r["arm"] == arm}
            for arm in ARMS
            if any(r["arm"] == arm for r in task_runs)
        }
        points = sorted({e["updates"] for r in task_runs for e in r["evals"]})
        curve = {
            arm: {s: {e["updates"]: e["mean"] for e in r["evals"]} for s, r in seeds.items()}
            for arm, seeds in by_arm.items()
        }

        def score(arm, seed, point, curve=curve):
            if point == "mean":  # mean over the eval points after 0
                values = [v for u, v in curve[arm][seed].items() if u > 0]
                return float(np.mean(values)) if values else math.nan
            return curve[arm][seed].get(point, math.nan)

        arms = {}
        for arm, seeds in by_arm.items():
            arms[arm] = {
                "seeds": sorted(seeds),
                "mean_return": {
                    str(p): float(np.nanmean([score(arm, s, p) for s in seeds])) for p in points
                },
                "std_return": {
                    str(p): float(np.nanstd([score(arm, s, p) for s in seeds])) for p in points
                },
                "mean_over_points": float(np.nanmean([score(arm, s, "mean") for s in seeds])),
            }
            gains = [
                [g["true_gain"] for g in r["rounds"] if "true_gain" in g] for r in seeds.values()
            ]
            if any(gains):
                per_seed = [float(np.mean(g)) for g in gains if g]
                data_gain = [
                    float(np.mean([g["true_data_gain"] for g in r["rounds"]]))
                    for r in seeds.values()
                    if r["rounds"]
                ]
                used = [
                    float(np.mean([g["plan_used_fraction"] for g in r["rounds"]]))
                    for r in seeds.values()
                    if r["rounds"]
                ]
                arms[arm]["true_gain"] = paired_bootstrap(per_seed)
                num_rounds = min(len(g) for g in gains if g)
                arms[arm]["true_gain_by_round"] = [
                    float(np.mean([g[i] for g in gains if g])) for i in range(num_rounds)
                ]
                arms[arm]["true_data_gain"] = float(np.mean(data_gain))
                arms[arm]["plan_used_fraction"] = float(np.mean(used))
                arms[arm]["predicted_gain"] = float(
                    np.mean([g["predicted_gain"] for r in seeds.values() for g in r["rounds"]])
                )
            transitions = [g["transitions"] for r in seeds.values() for g in r["rounds"]]
            if transitions:
                arms[arm]["imagined_per_round"] = float(np.mean(transitions))
        comparisons = {}
        for a, b in COMPARISONS:
            if a not in by_arm or b not in by_arm:
                continue
            paired = sorted(set(by_arm[a]) & set(by_arm[b]))
            comparisons[f"{a}-{b}"] = {
                "seeds": paired,
                **{
                    str(p): paired_bootstrap([score(a, s, p) - score(b, s, p) for s in paired])
                    for p in [*points, "mean"]
                },
            }
        summary[name] = {
            "env_id": task_runs[0]["env_id"],
            "seeds": sorted(complete),
            "partial_seeds_left_out": partial,
            "eval_points": points,
            "arms": arms,
            "differences": comparisons,
        }
        if "demorl-mbpo" in comparisons and points:
            summary[name]["target_met"] = excludes_zero_above(
                comparisons["demorl-mbpo"][str(points[-1])]
            )
    return summary


def fmt_interval(s: dict, digits: int = 1) -> str:
    if s["n"] == 0 or math.isnan(s["mean"]):
        return "n/a"
    return f"{s['mean']:+.{digits}f} [{s['low']:+.{digits}f}, {s['high']:+.{digits}f}]"


def markdown_table(summary: dict) -> str:
    lines = []
    for s in summary.values():
        arms = list(s["arms"])
        lines += [f"### {s['env_id']}", ""]
        header = ["updates", *arms, *s["differences"]]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for p in [*s["eval_points"], "mean"]:
            label = "mean (after 0)" if p == "mean" else str(p)
            cells = [label]
            for arm in arms:
                a = s["arms"][arm]
                if p == "mean":
                    cells.append(f"{a['mean_over_points']:.1f}")
                else:
                    cells.append(f"{a['mean_return'][str(p)]:.1f} ({a['std_return'][str(p)]:.1f})")
            cells += [fmt_interval(d[str(p)]) for d in s["differences"].values()]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        left_out = (
            f" Seeds {s['partial_seeds_left_out']} are left out (not finished in every arm)."
            if s["partial_seeds_left_out"]
            else ""
        )
        lines.append(
            f"Seeds {s['seeds']}. Return: mean (std) over seeds of the mean over the eval "
            "episodes. Differences: paired mean [bootstrap 95% interval] over seeds." + left_out
        )
        lines.append("")
        gain_rows = [
            (arm, a)
            for arm, a in s["arms"].items()
            if "true_gain" in a or "imagined_per_round" in a
        ]
        if gain_rows:
            lines += [
                "| arm | true 5-step gain of the plan over the policy [95%] | by round | true "
                "gain of the data kept | predicted gain | plans kept | imagined transitions "
                "per round |",
                "|---|---|---|---|---|---|---|",
            ]
            for arm, a in gain_rows:
                if "true_gain" in a:
                    by_round = ", ".join(f"{g:+.2f}" for g in a["true_gain_by_round"])
                    lines.append(
                        f"| {arm} | {fmt_interval(a['true_gain'], 3)} | {by_round} "
                        f"| {a['true_data_gain']:+.3f} | {a['predicted_gain']:+.3f} "
                        f"| {a['plan_used_fraction']:.0%} | {a.get('imagined_per_round', 0):.0f} |"
                    )
                else:
                    lines.append(
                        f"| {arm} | (policy rollouts) | | | | | {a['imagined_per_round']:.0f} |"
                    )
            lines.append("")
        if "target_met" in s:
            lines.append(
                f"Target (demorl - mbpo > 0 at the last eval point): **{s['target_met']}**"
            )
            lines.append("")
    return "\n".join(lines)


def plot(runs: list[dict], summary: dict, out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"mbpo": "C0", "demorl": "C3", "mopac": "C2", "none": "C7"}
    paths = []
    for name, s in summary.items():
        fig, ax = plt.subplots(figsize=(6, 4))
        for arm in s["arms"]:
            for r in (r for r in runs if r["task"] == name and r["arm"] == arm):
                xs = [e["updates"] for e in r["evals"]]
                ax.plot(xs, [e["mean"] for e in r["evals"]], color=colours[arm], alpha=0.25, lw=0.8)
            xs = s["eval_points"]
            ys = [s["arms"][arm]["mean_return"][str(p)] for p in xs]
            ax.plot(xs, ys, color=colours[arm], lw=2.2, marker="o", label=arm)
        ax.set_xlabel("SAC updates")
        ax.set_ylabel("eval return (deterministic actor)")
        ax.set_title(f"{s['env_id']}: fixed real buffer, imagined data by arm")
        ax.legend()
        fig.tight_layout()
        path = out / f"{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path.name)
    return paths


def write_readme(
    out: Path, runs: list[dict], summary: dict, table: str, command: str, note: str | None = None
) -> None:
    settings = {
        k: sorted({r[k] for r in runs})
        for k in (
            "updates",
            "refresh_every",
            "start_states",
            "eval_points",
            "eval_episodes",
            "max_episode_steps",
        )
    }
    buffers = []
    for name in summary:
        path = real_buffer_path(out, name)
        if path.exists():
            saved = load_real_buffer(out, name)
            line = f"- `{path.name}`: `{saved['command']}`"
            if "recipe_eval_returns" in saved:
                line += f" (recipe eval returns {saved['recipe_eval_returns']})"
            buffers.append(line)
        model = out / f"{name}_world_model.pt"
        if model.exists():
            fit = torch.load(model, weights_only=False)["fit"]
            buffers.append(f"- `{model.name}`: {fit}")
    seconds = [r["seconds"]["total"] for r in runs]
    prov = provenance()
    history = out / "commands.txt"
    commands = history.read_text().strip().splitlines() if history.exists() else []
    ran = "\n".join(f"    {c}" for c in commands) or "    (not recorded)"
    one = {k: v[0] if len(v) == 1 else v for k, v in settings.items()}
    text = f"""# The mechanism experiment

`benchmarks/mechanism.py` (read its docstring for the design). {TARGET[0].upper() + TARGET[1:]}.

The runs (UTC date, commit, command; from the repository root, with
`PYTHONPATH=.:benchmarks OMP_NUM_THREADS=1`):

{ran}

This report: `{command}`

Sizing: {note or SIZING}

Settings of the runs: {one}; real ratio {REAL_RATIO}, batch {BATCH_SIZE}, planner horizon
{PLANNER_HORIZON}, D_MPC keeps {RETAIN_ROUNDS} rounds, model {MODEL_EPOCHS} epochs. MBPO makes
{MBPO_ROLLOUTS_PER_ROUND:,} rollouts per model round for
{TASKS["halfcheetah"].mbpo_updates_per_round:,} (HalfCheetah) /
{TASKS["hopper"].mbpo_updates_per_round:,} (Hopper) updates; here every arm draws
{one["start_states"]} start states per {one["refresh_every"]} updates.

Data and model:
{chr(10).join(buffers)}

{len(runs)} runs, {sum(seconds) / 60:.0f} process-minutes ({min(seconds):.0f}-{max(seconds):.0f} s per run).
Commit {prov["commit"]}, {prov["machine"]}, one thread per run, torch {prov["torch"]}, {prov["date"]}.

{table}
"""
    (out / "README.md").write_text(text)


def report(out: Path, command: str, note: str | None = None) -> dict:
    runs = load_runs(out)
    if not runs:
        raise SystemExit(f"no runs under {out / 'runs'}")
    summary = summarise(runs)
    table = markdown_table(summary)
    (out / "table.md").write_text(table + "\n")
    figures = plot(runs, summary, out)
    write_readme(out, runs, summary, table, command, note)
    print(table, flush=True)
    return {
        "benchmark": "mechanism",
        "target": TARGET,
        "target_met_on": [n for n, s in summary.items() if s.get("target_met")],
        "runs": len(runs),
        "figures": figures,
        "summary": summary,
        **provenance(),
    }


# ---------------------------------------------------------------- CLI
def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["halfcheetah", "hopper"], choices=TASKS)
    parser.add_argument("--arms", nargs="+", default=list(ARMS), choices=ARMS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--updates", type=int, default=2500, help="SAC updates per run")
    parser.add_argument("--refresh-every", type=int, default=625, help="updates per D_MPC round")
    parser.add_argument("--start-states", type=int, default=250, help="start states per round")
    parser.add_argument("--eval-points", type=int, default=5)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--max-episode-steps", type=int, default=None, help="default: the task's")
    parser.add_argument("--workers", type=int, default=2, help="runs side by side, 1 thread each")
    parser.add_argument("--out", type=Path, default=RESULTS)
    # for the tests only: a smaller model fit and random buffer
    parser.add_argument("--model-epochs", type=int, default=MODEL_EPOCHS, help=argparse.SUPPRESS)
    parser.add_argument("--real-steps", type=int, default=REAL_STEPS, help=argparse.SUPPRESS)
    parser.add_argument("--report-only", action="store_true")
    parser.add_argument("--no-report", action="store_true")
    parser.add_argument("--note", help="the README's sizing paragraph (default: the defaults')")
    return parser.parse_args(argv)


def main(argv=None) -> dict | None:
    args = parse_args(argv)
    command = "python benchmarks/mechanism.py " + " ".join(sys.argv[1:] if argv is None else argv)
    out = args.out.resolve()
    torch.set_num_threads(1)
    if not args.report_only:
        specs = [
            RunSpec(
                task=name,
                arm=arm,
                seed=seed,
                updates=args.updates,
                refresh_every=args.refresh_every,
                start_states=args.start_states,
                eval_points=args.eval_points,
                eval_episodes=args.eval_episodes,
                max_episode_steps=args.max_episode_steps or TASKS[name].max_episode_steps,
                out=str(out),
            )
            for seed in args.seeds  # seed-major: a stopped sweep leaves whole seeds
            for name in args.tasks
            for arm in args.arms
        ]
        todo = [s for s in specs if not is_done(s)]
        if todo:
            out.mkdir(parents=True, exist_ok=True)
            with open(out / "commands.txt", "a") as history:
                prov = provenance()
                history.write(f"{prov['date']}, {prov['commit']}: {command}\n")
        print(
            f"# {len(specs) - len(todo)} of {len(specs)} runs done; {len(todo)} to run", flush=True
        )
        if args.workers <= 1:
            for name in args.tasks:
                prepare_task(name, str(out), args.model_epochs, args.real_steps)
            for spec in todo:
                r = run_one(spec)
                print(f"# {spec.task}/{spec.arm}/seed{spec.seed}: {r['seconds']}", flush=True)
        else:
            with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as pool:
                list(
                    pool.map(
                        prepare_task,
                        args.tasks,
                        [str(out)] * len(args.tasks),
                        [args.model_epochs] * len(args.tasks),
                        [args.real_steps] * len(args.tasks),
                    )
                )
                futures = {pool.submit(run_one, s): s for s in todo}
                for future, spec in futures.items():
                    r = future.result()
                    finals = r["evals"][-1]["mean"]
                    print(
                        f"# {spec.task}/{spec.arm}/seed{spec.seed}: final {finals:.1f}, "
                        f"{r['seconds']}",
                        flush=True,
                    )
    if args.no_report:
        return None
    result = report(out, command, args.note)
    print(json.dumps(result), flush=True)
    return result


if __name__ == "__main__":
    main()
