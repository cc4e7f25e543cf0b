"""One run of the mechanism experiment (``mechanism.py``): its settings, inputs and SAC loop.

- the settings fixed before the runs, the tasks and a run's description (:class:`RunSpec`,
  its settings compared on a rerun: a run with the same settings is done);
- the fixed inputs (:func:`prepare_task`): the task's real buffer from one short SAC recipe
  run (or a uniform random subset of it, :func:`subset_buffer`) and the model fitted on it;
- the arm's ``D_MPC`` filler on that model (:func:`make_imagination`), one round of it from a
  stream seeded by (seed, round) (:func:`imagine_round`), and the run (:func:`run_one`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import experiment
import numpy as np
import torch
from mechanism_design import ARMS, PLANNERS, Arm
from provenance import ROOT

from torchrl_demorl.collectors import ModelRolloutCollector, make_labels, make_stored_actions
from torchrl_demorl.data import MixedReplayBuffer
from torchrl_demorl.evaluation import SeededEvaluator, SimulatorReplay
from torchrl_demorl.model_based import ModelBasedImagination
from torchrl_demorl.models import WorldModelTrainer
from torchrl_demorl.objectives import (
    PlannedActionConstraint,
    SACUpdate,
    make_sac_loss,
    make_sac_modules,
    make_sac_optimizers,
)
from torchrl_demorl.planners import DMDMPCPlanner, DMDMPCPlannerConfig

RESULTS = ROOT / "benchmarks" / "results" / "mechanism_fair"

# ---------------------------------------------------------------- frozen settings
# Fixed before the runs; the planner's on the planner-gain diagnostic (planner_gain.py).
REAL_STEPS = 10_000  # real transitions in the fixed buffer
BUFFER_SEED = 0  # the one recipe run that makes the buffer, and the model fit
MODEL_EPOCHS = 25  # fixed number of epochs (no early stop): the fit repeats; ~1,600 steps
MODEL_LR = 3e-3  # the recipe's model learning rate
BATCH_SIZE = 256
GAMMA = 0.99
POLYAK = 0.995
LR = 3e-4  # actor, critics and entropy coefficient
RETAIN_ROUNDS = 4  # D_MPC keeps the last 4 rounds (MBPO: one epoch = 4 model rounds)
TRUE_GAIN_STATES = 32  # start states per round replayed in the simulator
LABEL_STATES = 32  # newest imagined transitions per round checked against the simulator
TAIL_STEPS = 50  # policy steps after a plan's H in its true_tail_gain (planner_gain.py's)
EVAL_SEED = 10_000  # episode i of every evaluation resets with seed EVAL_SEED + i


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
    "Fair volume (issue 18 item 3): every imagined arm gets the same imagined transitions per "
    "SAC update; 2,500 updates per run, a D_MPC round every 625 updates (4 rounds), evaluated at "
    "0, 625, 1,250, 1,875 and 2,500 updates on 10 episodes of up to 1,000 steps."
)

RUN_SETTINGS = ("updates", "refresh_every", "imagined_per_update", "eval_points", "eval_episodes")


# Arm fields added after runs were saved: left out of a run's settings at their default, so
# that the runs made before them still count as done (and match what they ran).
ARM_FIELDS_ADDED_LATER = {"branch_steps": 0}


@dataclass(frozen=True)
class RunSpec:
    task: str
    arm: str
    seed: int
    updates: int
    refresh_every: int
    imagined_per_update: float
    eval_points: int
    eval_episodes: int
    max_episode_steps: int
    out: str

    @property
    def path(self) -> Path:
        return Path(self.out) / "runs" / f"{self.task}_{self.arm}_seed{self.seed}.json"

    @property
    def initial_eval_path(self) -> Path:
        """The seed's initial actor's eval returns (the same weights in every arm)."""
        name = f"{self.task}_seed{self.seed}_{self.eval_episodes}x{self.max_episode_steps}.json"
        return Path(self.out) / "runs" / "initial" / name

    @property
    def start_states(self) -> int:
        """Start states per round: the arm's volume over the transitions each one stores."""
        arm, task = ARMS[self.arm], TASKS[self.task]
        # MBPO's own volume: 100,000 rollouts per model round over its updates
        mbpo_per_update = MBPO_ROLLOUTS_PER_ROUND / task.mbpo_updates_per_round
        per_update = mbpo_per_update if arm.volume == "mbpo" else self.imagined_per_update
        return max(1, round(per_update * self.refresh_every / arm.stored_per_start))

    def settings(self) -> dict:
        arm = asdict(ARMS[self.arm])
        for name, default in ARM_FIELDS_ADDED_LATER.items():  # runs made before they existed
            if arm[name] == default:
                del arm[name]
        return {k: v for k, v in asdict(self).items() if k != "out"} | {
            "arm_settings": arm
            | {"planner_overrides": [list(o) for o in ARMS[self.arm].planner_overrides]},
            "start_states": self.start_states,
        }

    def done(self) -> bool:
        """Its result exists, with these settings."""
        saved = experiment.read_json(self.path) or {}
        return bool(saved) and all(saved.get(k) == v for k, v in self.settings().items())


# ---------------------------------------------------------------- data and model
def subset_buffer(name: str, out: Path, count: int, *, source_dir: Path = RESULTS) -> None:
    """Save under ``out`` a uniform random ``count`` of the task's full buffer in ``source_dir``.

    The scarce-data leg (:data:`mechanism_design.SCARCE`): the same state distribution as the
    full buffer, fewer transitions; the subset is drawn once with :data:`BUFFER_SEED` and its
    indices saved beside it. Nothing is done if ``out``'s buffer exists.
    """
    if Path(out).resolve() == Path(source_dir).resolve():
        raise ValueError(
            f"--real-subset needs an --out of its own: {source_dir} holds the full buffer"
        )
    buffer = experiment.input_files(out, name)[0]
    if buffer.exists():
        return
    full_path = experiment.input_files(source_dir, name)[0]
    if not full_path.exists():
        raise FileNotFoundError(
            f"--real-subset draws from the full buffer {full_path}; make it first "
            f"(python benchmarks/mechanism.py --tasks {name} --arms none --seeds 0 --out {source_dir})"
        )
    full = experiment.load_buffer(full_path)
    data = full["transitions"]
    if not 0 < count < len(data):
        raise ValueError(f"--real-subset must lie in [1, {len(data) - 1}]; got {count}")
    picked = torch.randperm(len(data), generator=torch.Generator().manual_seed(BUFFER_SEED))
    picked = picked[:count].sort().values
    source = {
        "command": f"{count} of {len(data)} transitions (uniform, seed {BUFFER_SEED}) of "
        f"{full_path.relative_to(ROOT) if full_path.is_relative_to(ROOT) else full_path}: "
        f"{full['command']}",
        "subset_indices": picked.tolist(),
    }
    experiment.save_buffer(buffer, data[picked], source)


def prepare_task(
    name: str, out: str, model_epochs: int, real_steps: int, real_subset: int | None = None
) -> str:
    """The task's real buffer (one short SAC recipe run, UTD 1) and the model fitted on it.

    With ``real_subset``, the buffer is :func:`subset_buffer`'s of the full one in
    :data:`RESULTS`, and the model is fitted on the subset.
    """
    experiment.quiet()
    task = TASKS[name]
    if real_subset is not None:
        subset_buffer(name, Path(out), real_subset)
    recipe = (
        f"task={task.recipe_task} preset=sac scale=cpu task.total_steps={REAL_STEPS} "
        f"task.utd_ratio=1 task.epoch_steps=1000 seed={BUFFER_SEED} threads=1 logger.backend=none"
    )
    experiment.prepare_inputs(
        *experiment.input_files(Path(out), name),
        task.env_id,
        recipe=recipe.split() if task.recipe_task else None,  # None: random transitions (tests)
        run_dir=Path("/tmp/mechanism_buffers") / name,
        random_steps=real_steps,
        epochs=model_epochs,
        lr=MODEL_LR,
        seed=BUFFER_SEED,
    )
    return name


# ---------------------------------------------------------------- one run
def make_planner(arm: Arm, model_env, actor, loss, seed: int) -> DMDMPCPlanner:
    settings = {**PLANNERS[arm.planner], **dict(arm.planner_overrides)}
    config = DMDMPCPlannerConfig.from_config(settings)
    return config.make(
        model_env,
        actor,
        config.make_value(loss),
        horizon=arm.horizon,
        generator=torch.Generator().manual_seed(seed),
    )


def make_imagination(spec: RunSpec, model_env, real_buffer, actor, loss):
    """The arm's ``D_MPC`` filler on the fixed model (``None`` for ``none``)."""
    arm = ARMS[spec.arm]
    if not arm.imagined:
        return None
    task = TASKS[spec.task]
    planned = arm.planner is not None
    planner = make_planner(arm, model_env, actor, loss, spec.seed) if planned else None
    collector = ModelRolloutCollector(
        model_env,
        real_buffer,  # D_ENV: the start states
        planner=planner,
        policy=actor,
        num_start_states=spec.start_states,
        horizon=arm.horizon if planned else task.mbpo_rollout_length,
        true_gain=SimulatorReplay(task.env_id, gamma=GAMMA, seed=spec.seed)
        if planned and PLANNERS[arm.planner]["alpha"] > 0
        else None,
        true_gain_states=min(TRUE_GAIN_STATES, spec.start_states),
        true_gain_tail_steps=TAIL_STEPS,
        # the stored-data options (None: the rollout's own labels, the planned actions, all steps)
        labels=make_labels(arm.labels, penalty=arm.label_penalty) if arm.labels else None,
        stored_actions=make_stored_actions(arm.stored_actions) if arm.stored_actions else None,
        store_steps=arm.store_steps,
        branch_steps=arm.branch_steps,
    )
    return ModelBasedImagination(
        WorldModelTrainer(model_env.world_model),  # never fitted here: the model is fixed
        collector,
        rounds_per_epoch=RETAIN_ROUNDS,  # D_MPC keeps one "epoch" of RETAIN_ROUNDS rounds
    )


def imagine_round(imagination, spec: RunSpec, round_index: int, label_replay) -> dict:
    """One ``D_MPC`` round from a stream seeded by (seed, round): every arm of a seed plans
    from the same start states, and SAC's own stream is not shifted by the round's draws.

    Args:
        imagination: the arm's ``ModelBasedImagination`` (:func:`make_imagination`).
        spec: the run.
        round_index: the round's index (0, 1, ...).
        label_replay: the one-step ``SimulatorReplay`` of the stored labels.

    Returns the round's ``last_stats`` and :func:`experiment.round_data_figures`.
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(1_000_003 * spec.seed + round_index)
        imagination.imagine(epoch=round_index)
    stats = {k: float(v) for k, v in imagination.last_stats.items()}
    return stats | experiment.round_data_figures(
        imagination.d_mpc,
        int(imagination.last_stats.get("transitions", 0)),
        imagined_draws=spec.refresh_every * BATCH_SIZE * (1 - ARMS[spec.arm].real_ratio),
        label_replay=label_replay,
        count=LABEL_STATES,
    )


def run_one(spec: RunSpec, *, observe=None, stop_after_round: int | None = None) -> dict:
    """Train one SAC from the seed's initial weights on one arm's data; write its JSON.

    Args:
        spec: the run.

    Keyword Args:
        observe: ``observe(round_index, imagination, loss, stats)`` after each ``D_MPC``
            round, for a diagnostic of the round's data with the critic that will learn from
            it (it must draw no random number from the global stream, or fork it).
        stop_after_round: stop right after this round's ``observe`` (a diagnostic's partial
            run; no JSON is written).
    """
    experiment.quiet()
    clock = experiment.Stopwatch("sac", "imagine", "eval")
    task, out = TASKS[spec.task], Path(spec.out)
    real_buffer, spec_env, model_env = experiment.load_model_env(
        *experiment.input_files(out, spec.task), task.env_id, fit_seed=BUFFER_SEED, seed=spec.seed
    )

    torch.manual_seed(spec.seed)  # identical initial weights in every arm of a seed
    obs_dim = spec_env.observation_spec["observation"].shape[-1]
    actor, qvalue = make_sac_modules(obs_dim, spec_env.action_spec)
    loss, target_updater = make_sac_loss(
        actor, qvalue, gamma=GAMMA, polyak=POLYAK, target_entropy=task.target_entropy
    )
    arm = ARMS[spec.arm]
    constrained = arm.planned_action_weight > 0  # TD3+BC's term on the imagined rows
    constraint = PlannedActionConstraint(weight=arm.planned_action_weight) if constrained else None
    optimizers = make_sac_optimizers(loss, lr=LR)
    sac_update = SACUpdate(loss, target_updater, optimizers, constraint=constraint)
    imagination = make_imagination(spec, model_env, real_buffer, actor, loss)
    d_mpc = imagination.d_mpc if imagination is not None else None
    mixed = MixedReplayBuffer(
        real_buffer,
        d_mpc,
        real_ratio=arm.real_ratio if d_mpc is not None else 1.0,
        batch_size=BATCH_SIZE,
        imagined_key="imagined" if constrained else None,
    )
    evaluator = SeededEvaluator(
        task.env_id, episodes=spec.eval_episodes, max_steps=spec.max_episode_steps, seed=EVAL_SEED
    )

    # the round's stored labels against the simulator at the same (s, a) (gamma 1: one step)
    label_replay = SimulatorReplay(task.env_id, gamma=1.0, seed=spec.seed)
    critic_replay = SimulatorReplay(task.env_id, gamma=GAMMA, seed=spec.seed)
    eval_at = experiment.eval_schedule(spec.updates, spec.eval_points)
    evals, rounds = [], []
    for update in range(spec.updates + 1):
        if update in eval_at:
            with clock("eval"):
                cache = spec.initial_eval_path if update == 0 else None
                returns = experiment.evaluate(evaluator, actor, cache=cache)
                critic = experiment.critic_figures(loss, real_buffer, critic_replay)
            mean = float(np.mean(returns))
            evals.append({"updates": update, "returns": returns, "mean": mean, "critic": critic})
        if update == spec.updates:
            break
        if imagination is not None and update % spec.refresh_every == 0:
            with clock("imagine") as elapsed:
                index = update // spec.refresh_every
                stats = imagine_round(imagination, spec, index, label_replay)
                rounds.append(stats | {"updates": update, "seconds": round(elapsed(), 2)})
            if observe is not None:
                observe(index, imagination, loss, rounds[-1])
            if index == stop_after_round:
                return {"evals": evals, "rounds": rounds}
        with clock("sac"):
            sac_update(mixed.sample())

    result = {
        **spec.settings(),
        "env_id": task.env_id,
        "horizon": imagination.horizon if imagination is not None else 0,
        "evals": evals,
        "rounds": rounds,
        "final_alpha": float(loss.log_alpha.detach().exp()),
        "seconds": clock.seconds(),
        # which fit: a refit on another CPU kind is another model (a run pairs only with its own)
        "world_model_fit": torch.load(
            experiment.input_files(out, spec.task)[1], weights_only=False
        )["fit"],
    }
    experiment.write_json(spec.path, result)
    return result


ROUND0_FIGURES = ("state_shift", "mean_reward", "terminal_share", "transitions")


def round0(spec: RunSpec) -> dict:
    """Where the arm's first ``D_MPC`` round puts its states, without any SAC update.

    Round 0 of ``spec``'s run (its fixed buffer and model, the seed's initial actor and critic,
    the round's seeded start states): the stored states' ``state_shift`` from the round's real
    start states (:func:`torchrl_demorl.evaluation.state_shift`), the mean stored reward, the
    terminal share and the transitions stored (``mechanism.py --round0``).
    """
    task = TASKS[spec.task]
    real_buffer, spec_env, model_env = experiment.load_model_env(
        *experiment.input_files(Path(spec.out), spec.task),
        task.env_id,
        fit_seed=BUFFER_SEED,
        seed=spec.seed,
    )
    torch.manual_seed(spec.seed)  # the seed's initial weights, as in every arm of the experiment
    obs_dim = spec_env.observation_spec["observation"].shape[-1]
    actor, qvalue = make_sac_modules(obs_dim, spec_env.action_spec)
    loss, _ = make_sac_loss(
        actor, qvalue, gamma=GAMMA, polyak=POLYAK, target_entropy=task.target_entropy
    )
    imagination = make_imagination(spec, model_env, real_buffer, actor, loss)
    label_replay = SimulatorReplay(task.env_id, gamma=1.0, seed=spec.seed)
    stats = imagine_round(imagination, spec, 0, label_replay)
    return {"task": spec.task, "arm": spec.arm, "seed": spec.seed} | {
        k: stats.get(k) for k in ROUND0_FIGURES
    }
