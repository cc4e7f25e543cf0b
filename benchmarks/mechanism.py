"""The mechanism experiment at fair volume: what SAC learns from each kind of imagined data.

    python benchmarks/mechanism.py --tasks hopper --arms none mbpo demorl --seeds 0 1 2 3 4 5 6
    python benchmarks/mechanism.py --workers 2                    # every arm, two runs side by side
    python benchmarks/mechanism.py --report-only                  # tables, figures, JSON from the runs

The claim of the paper, isolated from exploration and budgets (``benchmarks/experiment.py``):
every arm has the same real data (one fixed buffer of 10,000 HalfCheetah-v5 / Hopper-v5 steps
from ONE short SAC recipe run) and the same world model (fitted on it once for
:data:`MODEL_EPOCHS` epochs), both saved under ``--out``. From identical initial SAC weights
per seed, SAC (``make_sac_loss`` and the library's ``SACUpdate``: polyak 0.995, Adam 3e-4,
batch 256, gamma 0.99, MBPO's target entropy) makes ``--updates`` updates on
``MixedReplayBuffer(D_ENV, D_MPC)``. ``D_MPC`` (a ``ModelBasedImagination`` on the fixed
model, keeping the last :data:`RETAIN_ROUNDS` rounds as MBPO keeps one epoch of 4) is refilled
every ``--refresh-every`` updates with the current actor.

Unlike the first design (``results/mechanism*``: MBPO's arm got a fifth of the planner's
transitions), every imagined arm of :data:`ARMS` gets the same imagined transitions per SAC
update (``--imagined-per-update``) or MBPO's own (``volume="mbpo"``); they differ in the data:

- ``none`` (real data only), ``mbpo`` (MBPO's sampled policy rollouts at H = 1) and
  ``demorl`` (the DMD-MPC planner, :data:`PLANNERS`, H = 5, its whole rollout stored);
- the decomposition: the policy's own H = 5 rollouts, sampled and mean (imagined states,
  determinism), the plan's first step alone and with the policy's noise;
- one inner-loop option each on top of ``demorl`` (labels, stored actions, terminal value,
  the TD3+BC term), real ratio 0.8, and MBPO's own volume.

Each round's start states come from a stream seeded by (seed, round), outside SAC's random
stream (arms drawing more start states draw more of that stream). Each run evaluates the
deterministic actor at ``--eval-points`` evenly spaced update counts on ``--eval-episodes``
episodes with fixed seeds, and its critic's ``Q(s, pi(s))`` against the policy's soft
Monte-Carlo return from 16 real states; the planner arms also log the planner's true gain
per round (``SimulatorReplay``, 32 start states) and the plan-then-policy gain (50 more steps).

The report (``benchmarks/report.py``): per task the mean eval return per arm at each update
count, the paired differences of :data:`COMPARISONS` (bootstrap 95% intervals over seeds) at
each and over the eval points after 0, the planners' true gains. :data:`TARGET`, :data:`ARMS`
and :data:`DECISION_RULE` were fixed before the runs. Resumable: each run writes
``runs/<task>_<arm>_seed<k>.json``; a rerun skips those with the same settings.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import experiment
import numpy as np
import report
import torch
from mechanism_design import (
    ARMS,
    COMPARISONS,
    DECISION_RULE,
    DEFAULT_IMAGINED_PER_UPDATE,
    PLANNER_HORIZON,
    PLANNERS,
    PRIMARY,
    REAL_RATIO,
    TARGET,
    Arm,
    decision,
)
from provenance import ROOT
from stats import excludes_zero_above, paired_bootstrap  # noqa: F401  (re-exported)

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


# ---------------------------------------------------------------- report
# per task: mean return per arm and eval point, paired differences, true gains; as markdown
summarise = partial(report.summarise_arms, arms=ARMS, comparisons=COMPARISONS, target=PRIMARY)
markdown_table = partial(report.arms_table, horizon=PLANNER_HORIZON, target=PRIMARY)


def readme(out: Path, runs: list[dict], summary: dict, table: str, command: str, note) -> str:
    one = report.common_settings(runs, (*RUN_SETTINGS, "max_episode_steps"))
    return report.readme(
        "The mechanism experiment",
        "`benchmarks/mechanism.py` (read its docstring for the design). "
        f"{TARGET[0].upper() + TARGET[1:]}.",
        report.runs_paragraph(out),
        f"This report: `{command}`",
        f"Sizing: {note or SIZING}",
        f"Settings of the runs: {one}; real ratio {REAL_RATIO} (unless the arm says), batch {BATCH_SIZE}, planner horizon\n"
        f"{PLANNER_HORIZON}, D_MPC keeps {RETAIN_ROUNDS} rounds, the model's epochs as its fit says "
        "(below). MBPO makes\n"
        f"{MBPO_ROLLOUTS_PER_ROUND:,} rollouts per model round for\n"
        f"{TASKS['halfcheetah'].mbpo_updates_per_round:,} (HalfCheetah) /\n"
        f"{TASKS['hopper'].mbpo_updates_per_round:,} (Hopper) updates; here every imagined arm gets\n"
        f"{one['imagined_per_update']} imagined transitions per update (or MBPO's own), a "
        f"round every {one['refresh_every']} updates. Decision rule: {DECISION_RULE}.",
        "Data and model:\n" + "\n".join(experiment.describe_inputs(out, summary)),
        report.runs_footer(runs),
        table,
    )


def make_report(
    out: Path,
    command: str,
    note: str | None = None,
    *,
    arms=None,
    tasks=None,
    report_dir: Path | None = None,
) -> dict:
    """The report of ``out``'s runs (of ``arms`` and ``tasks`` only, if given) into
    ``report_dir`` (or ``out``).

    Every figure is over the seeds that all its arms finished: a group of arms run on fewer
    seeds (a decomposition) gets its own ``report_dir`` so as not to cut the others' seeds.
    """
    runs = report.read_runs(out / "runs", arms)
    if tasks is not None:  # a task's own diagnostic leaves the other task's runs out
        runs = [r for r in runs if r["task"] in tasks]
    dest = report_dir or out
    dest.mkdir(parents=True, exist_ok=True)
    summary = summarise(runs)
    title = "{env_id}: fixed real buffer, imagined data by arm"
    figures = report.plot_arms(dest, summary, runs, title=title, xlabel="SAC updates")
    verdict = decision(summary)
    table = markdown_table(summary) + "\n\n" + report.verdict_markdown(verdict)
    return report.publish(
        dest,
        "mechanism",
        table + "\n",
        readme_text=readme(out, runs, summary, table, command, note),
        target=TARGET,
        target_met_on=[n for n, s in summary.items() if s.get("target_met")],
        decision=verdict,
        runs=len(runs),
        figures=figures,
        summary=summary,
    )


# ---------------------------------------------------------------- CLI
def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["halfcheetah", "hopper"], choices=TASKS)
    parser.add_argument("--arms", nargs="+", default=list(ARMS), choices=ARMS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--updates", type=int, default=2500, help="SAC updates per run")
    parser.add_argument("--refresh-every", type=int, default=625, help="updates per D_MPC round")
    parser.add_argument(  # imagined transitions per SAC update of every arm at equal volume
        "--imagined-per-update", type=float, default=DEFAULT_IMAGINED_PER_UPDATE
    )
    parser.add_argument("--eval-points", type=int, default=5)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--max-episode-steps", type=int, default=None, help="default: the task's")
    parser.add_argument("--workers", type=int, default=2, help="runs side by side, 1 thread each")
    parser.add_argument("--out", type=Path, default=RESULTS)
    # for the tests only: a smaller model fit and random buffer
    parser.add_argument("--model-epochs", type=int, default=MODEL_EPOCHS, help=argparse.SUPPRESS)
    parser.add_argument("--real-steps", type=int, default=REAL_STEPS, help=argparse.SUPPRESS)
    parser.add_argument(
        "--real-subset",
        type=int,
        help="the scarce-data leg: a uniform random subset of this many transitions of the "
        "full buffer (in the default --out), the model fitted on it (mechanism_design.SCARCE)",
    )
    parser.add_argument("--report-only", action="store_true")
    parser.add_argument(
        "--report-dir", type=Path, help="write the report of --arms' runs here (default: --out)"
    )
    parser.add_argument("--no-report", action="store_true")
    parser.add_argument("--note", help="the README's sizing paragraph (default: the defaults')")
    return parser.parse_args(argv)


def main(argv=None) -> dict | None:
    args = parse_args(argv)
    command = "python benchmarks/mechanism.py " + " ".join(sys.argv[1:] if argv is None else argv)
    out = args.out.resolve()
    torch.set_num_threads(1)
    if not args.report_only:
        common = {k: getattr(args, k) for k in RUN_SETTINGS}
        specs = [
            RunSpec(name, arm, seed, **common, out=str(out),
                    max_episode_steps=args.max_episode_steps or TASKS[name].max_episode_steps)
            for seed in args.seeds  # seed-major: a stopped sweep leaves whole seeds
            for name in args.tasks
            for arm in args.arms
        ]  # fmt: skip
        todo = [s for s in specs if not s.done()]
        if todo:
            report.record_command(out, command)
        done = len(specs) - len(todo)
        print(f"# {done} of {len(specs)} runs done; {len(todo)} to run", flush=True)
        prepare = partial(
            prepare_task,
            out=str(out),
            model_epochs=args.model_epochs,
            real_steps=args.real_steps,
            real_subset=args.real_subset,
        )
        list(experiment.side_by_side(prepare, args.tasks, args.workers))
        for spec, r in zip(todo, experiment.side_by_side(run_one, todo, args.workers), strict=True):
            final = r["evals"][-1]["mean"]
            print(f"# {spec.task}/{spec.arm}/seed{spec.seed}: final {final:.1f}, {r['seconds']}")
    if args.no_report:
        return None
    return make_report(
        out, command, args.note, arms=args.arms, tasks=args.tasks, report_dir=args.report_dir
    )


if __name__ == "__main__":
    main()
