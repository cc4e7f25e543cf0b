"""What a planned transition at an imagined state puts into SAC's critic targets (issue 18).

    PYTHONPATH=.:benchmarks OMP_NUM_THREADS=1 python benchmarks/results/mechanism_states/td_targets.py \
        --arms demorl_branch_mixed demorl_first_step_mixed --seeds 0 1 2 3 4 --rounds 1 2

``demorl_branch_mixed`` (planner started from the real states and from the policy's own
4-step model rollout states; at each, the plan's first step and the policy's sampled step)
learns 77.1 on Hopper against 124.7 for the same data planned from real states only
(``demorl_first_step_mixed``), although its stored states lie as close to the real ones as
the policy's own rollouts and its one-step labels are as accurate (``README.md``, 3b). This
script reruns each run of the mechanism experiment (``benchmarks/mechanism.py``'s
``run_one``: the same seeded run, checked against the saved JSON) up to round ``R`` and
measures the round's stored transitions *with the critic that is about to learn from them*,
in four groups: planned or the policy's action, at a real or an imagined (branch) state.

Per transition ``(s, a, r, s', d)`` stored by the model, against the simulator stepped from
the same ``(s, a)`` (``SimulatorReplay``, one step) to ``(r*, s'*, d*)``:

- ``reward_error``: ``r - r*``;
- ``value_error``: ``gamma ((1 - d) V(s') - (1 - d*) V(s'*))``, ``V`` SAC's soft target value
  ``min_j Q'_j(s', a') - alpha log pi(a'|s')`` (target critics, mean of 16 policy samples);
- ``target_error``: their sum, the error of SAC's TD target at this row;
- ``advantage``: ``min_j Q_j(s, a) - V_online(s)``, how much the critic already values the
  stored action above the policy's (before training on it);
- ``disagreement``: MOPO's elite disagreement at ``(s, a)`` (``Pessimistic.disagreement``);
- ``saturation``: share of action dimensions with ``|a| > 0.99``; ``policy_distance``: the mean
  over dimensions of ``|a - pi_det(s)|``, the distance from the deterministic actor's action.

Pre-registered before any run (2026-12-17 23:40 UTC), paired over seeds (a seed's value: the
mean over the measured rounds), bootstrap 95 %:

- **H1 (an optimistic target where the planner searched at imagined states)**: in
  ``demorl_branch_mixed``, ``target_error`` of planned rows at imagined states minus that of
  planned rows at real states > 0 with the interval above 0, *and* minus that of the
  policy's rows at imagined states > 0 with the interval above 0. If H1 holds, the follow-up
  (also fixed now) is ``demorl_branch_mixed`` with the ``independent`` elite's labels, whose
  next state is not the one the planner selected on.
- **H2 (off-policy actions)**: the same two differences for ``policy_distance``.
- **H3 (model error that the planner can climb)**: the same two differences for
  ``disagreement``.

A hypothesis that fails is reported with its figures.

Added after H1-H3's results (2026-12-17 23:50 UTC, before its runs), with ``--true-returns``:

- ``true_return``: the row's action then 50 steps of the deterministic actor, in MuJoCo from
  the row's state (discounted by gamma, stopping at the simulator's termination). Rows of the
  planned and the policy's groups of one kind are the same states in the same order, so
  ``plan_X - policy_X`` is the mean true gain of the planned action over the policy's sample
  at those states.
- **H4 (the critic is taught that worse actions are better at imagined states)**: in
  ``demorl_branch_mixed``, ``true_return`` of ``plan_imagined - policy_imagined`` < 0 with
  the interval below 0 while the critic's ``advantage`` of the same difference is > 0, and
  ``plan_real - policy_real`` of ``true_return`` is not below 0 (its interval includes or lies
  above 0).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import experiment
import numpy as np
import torch
from mechanism_design import ARMS, DEFAULT_IMAGINED_PER_UPDATE
from mechanism_run import GAMMA, RESULTS, RunSpec, run_one
from stats import paired_bootstrap
from tensordict import TensorDict

from torchrl_demorl.collectors import Pessimistic
from torchrl_demorl.evaluation import SimulatorReplay

HERE = Path(__file__).resolve().parent
GROUPS = ("plan_real", "plan_imagined", "policy_real", "policy_imagined")
FIGURES = (
    "reward_error",
    "value_error",
    "target_error",
    "advantage",
    "disagreement",
    "saturation",
    "policy_distance",
    "next_observation_error",
    "true_return",  # --true-returns only
)
VALUE_SAMPLES = 16
TRUE_RETURN_STEPS = 50  # policy steps after the row's action in ``true_return``


def _critic(loss, params, obs, action):
    """``min_j Q_j(obs, action)`` of the critics with ``params`` (online or target)."""
    qvalue = loss.qvalue_network

    def one(critic_params, data):
        with critic_params.to_module(qvalue):
            return qvalue(data).get("state_action_value")

    data = TensorDict({"observation": obs, "action": action}, [obs.shape[0]])
    return torch.vmap(one, (0, None), randomness="same")(params, data).min(0).values.squeeze(-1)


def _dist(loss, obs):
    actor, params = loss.actor_network, loss.actor_network_params
    with params.to_module(actor):
        return actor.get_dist(TensorDict({"observation": obs}, [obs.shape[0]]))


def soft_value(loss, obs, *, target: bool) -> torch.Tensor:
    """SAC's soft value ``E_a'[min_j Q_j(s, a') - alpha log pi(a'|s)]`` over policy samples."""
    n = obs.shape[0]
    alpha = loss.log_alpha.exp()
    many = obs.repeat(VALUE_SAMPLES, 1)
    dist = _dist(loss, many)
    action = dist.sample()
    log_prob = dist.log_prob(action).reshape(-1)
    params = loss.target_qvalue_network_params if target else loss.qvalue_network_params
    q = _critic(loss, params, many, action)
    return (q - alpha * log_prob).reshape(VALUE_SAMPLES, n).mean(0)


@torch.no_grad()
def true_return(batch, loss, replay) -> torch.Tensor:
    """``[N]``: the row's action, then :data:`TRUE_RETURN_STEPS` deterministic actor steps."""
    obs, action = batch["observation"], batch["action"]

    def act(x, h):
        return action if h == 0 else _dist(loss, x).deterministic_sample

    return replay.returns(obs, act, horizon=1 + TRUE_RETURN_STEPS).returns.float()


@torch.no_grad()
def measure(batch, loss, model_env, replay) -> dict[str, torch.Tensor]:
    """Per-row figures of ``batch`` (``FIGURES``), each ``[N]``."""
    obs, action = batch["observation"], batch["action"]
    reward = batch["next", "reward"].reshape(-1)
    next_obs = batch["next", "observation"]
    done = batch["next", "terminated"].reshape(-1).float()
    true = replay.returns(obs, lambda x, h: action, horizon=1)
    true_done = true.terminated.float()
    with torch.random.fork_rng(devices=[]):  # outside the run's stream
        torch.manual_seed(0)
        v_model = soft_value(loss, next_obs, target=True)
        v_true = soft_value(loss, true.final_observation.to(obs), target=True)
        v_here = soft_value(loss, obs, target=False)
    q = _critic(loss, loss.qvalue_network_params, obs, action)
    reward_error = reward - true.returns.to(reward)
    value_error = GAMMA * ((1 - done) * v_model - (1 - true_done) * v_true)
    elite_next, _ = model_env.world_model.predict_elites(obs, action)
    mode = _dist(loss, obs).deterministic_sample  # the deterministic actor's action
    return {
        "reward_error": reward_error,
        "value_error": value_error,
        "target_error": reward_error + value_error,
        "advantage": q - v_here,
        "disagreement": Pessimistic.disagreement(elite_next).reshape(-1),
        "saturation": (action.abs() > 0.99).float().mean(-1),
        "policy_distance": (action - mode).abs().mean(-1),
        "next_observation_error": (next_obs - true.final_observation.to(obs)).norm(dim=-1),
    }


def groups_of(stats: dict, real_starts: int, transitions: int) -> dict[str, slice]:
    """Rows of a ``plan_and_policy`` round: ``[planned at S starts; policy's at the same S]``,
    each ordered ``[real starts; branch states]`` (``ModelRolloutCollector._branched_starts``)."""
    starts = int(stats.get("planner_start_states", real_starts))
    if transitions != 2 * starts:
        raise RuntimeError(f"expected 2 x {starts} stored rows, got {transitions}")
    return {
        "plan_real": slice(0, real_starts),
        "plan_imagined": slice(real_starts, starts),
        "policy_real": slice(starts, starts + real_starts),
        "policy_imagined": slice(starts + real_starts, 2 * starts),
    }


def diagnose(
    arm: str, seed: int, rounds: list[int], out: Path, *, with_true_returns: bool = False
) -> list[dict]:
    if ARMS[arm].stored_actions != "plan_and_policy" or ARMS[arm].store_steps != 1:
        raise ValueError(f"{arm} does not store the plan's first step and the policy's step")
    spec = RunSpec(
        "hopper", arm, seed, 2500, 625, DEFAULT_IMAGINED_PER_UPDATE, 5, 10, 1000, str(out)
    )
    saved = experiment.read_json(spec.path) or {}
    replay = SimulatorReplay("Hopper-v5", gamma=1.0, seed=seed)
    returns_replay = SimulatorReplay("Hopper-v5", gamma=GAMMA, seed=seed)
    rows = []

    def observe(index, imagination, loss, stats):
        if index not in rounds:
            return
        new = int(stats["transitions"])
        d_mpc = imagination.d_mpc
        cursor = int(d_mpc.writer.state_dict()["_cursor"])
        batch = d_mpc[(cursor - new + torch.arange(new)) % len(d_mpc)]  # insertion order
        per_row = measure(batch, loss, imagination.collector.model_env, replay)
        if with_true_returns:
            per_row["true_return"] = true_return(batch, loss, returns_replay)
        row = {"arm": arm, "seed": seed, "round": index}
        if saved:  # the rerun is the saved run: its round's planner figures match
            row["matches_saved_run"] = bool(
                math.isclose(
                    saved["rounds"][index]["plan_return"], stats["plan_return"], rel_tol=1e-5
                )
            )
        for group, rows_of in groups_of(stats, spec.start_states, new).items():
            for name, values in per_row.items():
                part = values[rows_of]
                row[f"{group}/{name}"] = float(part.mean()) if part.numel() else math.nan
            row[f"{group}/rows"] = len(range(*rows_of.indices(new)))
        rows.append(row)
        print(json.dumps(row), flush=True)

    run_one(spec, observe=observe, stop_after_round=max(rounds))
    return rows


def summarise(rows: list[dict]) -> str:
    lines = []
    arms = sorted({r["arm"] for r in rows})
    per_seed = {}  # (arm, seed) -> figure -> mean over rounds
    for arm in arms:
        for seed in sorted({r["seed"] for r in rows if r["arm"] == arm}):
            mine = [r for r in rows if r["arm"] == arm and r["seed"] == seed]
            per_seed[arm, seed] = {k: float(np.nanmean([r[k] for r in mine])) for k in mine[0]
                                   if "/" in k}  # fmt: skip
    lines.append("| arm | group | rows | " + " | ".join(FIGURES) + " |")
    lines.append("|---|---|---|" + "---|" * len(FIGURES))
    for arm in arms:
        seeds = [s for a, s in per_seed if a == arm]
        for group in GROUPS:
            if all(math.isnan(per_seed[arm, s][f"{group}/reward_error"]) for s in seeds):
                continue
            cells = [
                np.mean([per_seed[arm, s].get(f"{group}/{f}", math.nan) for s in seeds])
                for f in FIGURES
            ]
            count = np.mean([per_seed[arm, s][f"{group}/rows"] for s in seeds])
            lines.append(
                f"| {arm} | {group} | {count:.0f} | "
                + " | ".join(f"{c:+.3f}" for c in cells)
                + " |"
            )
    lines.append("")
    lines.append("Paired differences over seeds (mean [bootstrap 95 %]):")
    lines.append("")
    lines.append("| arm | difference | " + " | ".join(FIGURES) + " |")
    lines.append("|---|---|" + "---|" * len(FIGURES))
    for arm in arms:
        seeds = [s for a, s in per_seed if a == arm]
        for a, b in (("plan_imagined", "plan_real"), ("plan_imagined", "policy_imagined"),
                     ("plan_real", "policy_real"), ("policy_imagined", "policy_real")):  # fmt: skip
            if math.isnan(per_seed[arm, seeds[0]][f"{a}/reward_error"]):
                continue
            cells = []
            for f in FIGURES:
                diff = [
                    per_seed[arm, s].get(f"{a}/{f}", math.nan)
                    - per_seed[arm, s].get(f"{b}/{f}", math.nan)
                    for s in seeds
                ]
                boot = paired_bootstrap(diff)
                cells.append(f"{boot['mean']:+.3f} [{boot['low']:+.3f}, {boot['high']:+.3f}]")
            lines.append(f"| {arm} | {a} - {b} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--arms", nargs="+", default=["demorl_branch_mixed", "demorl_first_step_mixed"]
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--rounds", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--out", type=Path, default=RESULTS, help="the mechanism runs' directory")
    parser.add_argument("--jsonl", type=Path, default=HERE / "td_targets.jsonl")
    parser.add_argument("--summary-only", action="store_true")
    parser.add_argument("--true-returns", action="store_true", help="also true_return (H4)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    experiment.quiet()
    done = []
    if args.jsonl.exists():
        done = [json.loads(line) for line in args.jsonl.read_text().splitlines() if line]
    if not args.summary_only:
        for seed in args.seeds:
            for arm in args.arms:
                if any(r["arm"] == arm and r["seed"] == seed for r in done):
                    continue  # resumable: a finished (arm, seed) is kept
                rows = diagnose(
                    arm, seed, args.rounds, args.out, with_true_returns=args.true_returns
                )
                with args.jsonl.open("a") as f:
                    f.writelines(json.dumps(r) + "\n" for r in rows)
                done += rows
    print(summarise([r for r in done if r["arm"] in args.arms]))


if __name__ == "__main__":
    main()
