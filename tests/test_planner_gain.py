"""The inner loop's guarantees: true gain measured, never worse than the policy, tensor hot path."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_demorl.collectors import ModelRolloutCollector
from torchrl_demorl.data import make_transition_buffer, random_transitions
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
from torchrl_demorl.evaluation import SimulatorReplay, measure_planner_gain
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel
from torchrl_demorl.objectives import SoftStateValue, make_sac_loss, make_sac_modules
from torchrl_demorl.planners import (
    DMDIterations,
    DMDMPCPlanner,
    DMDMPCPlannerConfig,
    DMDShift,
    DMDUtility,
    EnsembleStepper,
    EnvStepper,
    FeedbackShift,
    GaussianProposal,
    PolicyShift,
    PreviousMeanShift,
    ZeroShift,
)

from helpers import damping_policy, ensemble_env, generator, pendulum_start_states


# ------------------------------------------------------------------ true gain
def upright_value():
    """``V(x) = -5 theta^2``: a terminal value, so that the score has a value term."""
    return TensorDictModule(
        lambda obs: -5.0 * torch.atan2(obs[..., 1:2], obs[..., :1]) ** 2,
        in_keys=["observation"],
        out_keys=["state_value"],
    )


@pytest.mark.parametrize("execution", ["open_loop", "feedback"])
def test_true_gain_equals_predicted_gain_when_the_model_is_the_truth(execution):
    """PendulumDynamicsEnv is gymnasium's Pendulum-v1: replay and model must agree."""
    planner = DMDMPCPlanner(
        env=PendulumDynamicsEnv(),
        policy=damping_policy(),
        value=upright_value(),
        horizon=10,
        alpha=1.0,
        iterations=DMDIterations(steps=2),
        num_candidates=64,
        shift=FeedbackShift() if execution == "feedback" else "policy",
        proposal=GaussianProposal(generator=generator()),
    )
    obs = pendulum_start_states(40)["observation"]
    per_state, summary = measure_planner_gain(planner, obs, SimulatorReplay("Pendulum-v1"))
    for predicted, true in [
        ("predicted_gain", "true_gain"),
        ("predicted_score_gain", "true_score_gain"),
    ]:
        torch.testing.assert_close(per_state[predicted], per_state[true], atol=2e-3, rtol=1e-3)
    # the comparison can fail: the planner did change the actions, and gained
    assert summary["mean_true_gain"] > 0.5, summary
    assert summary["sign_agreement"] > 0.95
    # the plans kept for D_MPC never lose on the score the rule compares (rewards + value)
    assert (per_state["true_score_gain"][per_state["used_plan"]] >= -2e-3).all()


def test_alpha_zero_has_no_true_gain():
    planner = DMDMPCPlanner(
        env=PendulumDynamicsEnv(),
        policy=damping_policy(),
        horizon=8,
        alpha=0.0,
        proposal=GaussianProposal(generator=generator()),
    )
    per_state, summary = measure_planner_gain(
        planner, pendulum_start_states(10)["observation"], SimulatorReplay("Pendulum-v1")
    )
    assert summary["plan_used_fraction"] == 0.0
    assert torch.equal(per_state["true_data_gain"], torch.zeros(10))


@pytest.mark.parametrize("env_id", ["HalfCheetah-v5", "Hopper-v5", "InvertedPendulum-v5"])
def test_simulator_replay_reproduces_a_real_rollout(env_id):
    """Set the simulator from the first observation, replay the actions: same rewards."""
    real = gym.make(env_id)
    obs, _ = real.reset(seed=3)
    rng = np.random.default_rng(0)
    actions, rewards, terminated = [], [], False
    for _ in range(12):
        action = rng.uniform(real.action_space.low, real.action_space.high)
        _, reward, terminated, _, _ = real.step(action)
        actions.append(action)
        rewards.append(reward)
        if terminated:
            break
    gamma = 0.9
    expected = sum(gamma**h * r for h, r in enumerate(rewards))
    replay = SimulatorReplay(env_id, gamma=gamma)
    acts = torch.as_tensor(np.stack(actions), dtype=torch.float64)
    obs_t = torch.as_tensor(obs, dtype=torch.float64).unsqueeze(0)
    returns, steps, _, _ = replay.returns(obs_t, lambda x, h: acts[h : h + 1], horizon=len(actions))
    assert replay.last_reconstruction_error < 1e-9
    assert steps.item() == len(actions)
    assert returns.item() == pytest.approx(expected, rel=1e-6, abs=1e-6)


def test_simulator_replay_stops_rewards_at_termination():
    replay = SimulatorReplay("InvertedPendulum-v5", gamma=1.0)
    # far from upright and falling: the episode terminates within a few steps
    obs = torch.tensor([[0.0, 0.19, 0.0, 2.0], [0.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    returns, steps, _, terminated = replay.returns(obs, lambda x, h: torch.zeros(2, 1), horizon=20)
    assert terminated.tolist() == [True, False]
    assert steps[0] < 20 and steps[1] == 20
    # v5 pays 1 per step and 0 on the terminating one, and nothing after it
    assert returns[0].item() == steps[0].item() - 1 and returns[1].item() == 20
    with pytest.raises(ValueError, match="valid choices"):
        SimulatorReplay("Leg2R-v0")


# ------------------------------------------------------------------ never worse
class WorstCandidates(DMDUtility):
    """An adversarial utility: all weight on the worst candidate."""

    def __call__(self, returns):
        return torch.nn.functional.one_hot(returns.argmin(-1), returns.shape[-1]).to(returns)


def test_never_worse_keeps_the_policy_rollout_where_the_plan_loses():
    env = PendulumDynamicsEnv()
    policy = damping_policy()
    start = TensorDict({"observation": pendulum_start_states(16)["observation"]}, [16])
    kwargs = dict(env=env, policy=policy, horizon=6, alpha=1.0, utility=WorstCandidates())
    data, stats = DMDMPCPlanner(
        **kwargs, proposal=GaussianProposal(generator=generator())
    ).plan_rollout(start, return_stats=True)
    own = env.rollout(6, policy, auto_reset=False, tensordict=env.reset(start.clone()))
    assert not stats["used_plan"].any()  # the worst candidate never beats the policy
    torch.testing.assert_close(data["action"], own["action"])
    torch.testing.assert_close(data["next", "observation"], own["next", "observation"])
    assert torch.equal(stats["improvement"], torch.zeros(16))
    # without the rule the data is the (worse) plan: the rule is what made the difference
    raw, raw_stats = DMDMPCPlanner(
        **kwargs, never_worse=False, proposal=GaussianProposal(generator=generator())
    ).plan_rollout(start, return_stats=True)
    assert (raw_stats["improvement"] < 0).all()
    assert not torch.allclose(raw["action"], own["action"])


def test_collector_improvement_is_never_negative():
    env = ensemble_env(sample=True)
    actor, qvalue = make_sac_modules(3, env.action_spec, hidden_sizes=(16, 16))
    loss, _ = make_sac_loss(actor, qvalue)
    planner = DMDMPCPlanner(
        env=env,
        policy=actor,
        value=SoftStateValue.from_sac_loss(loss),
        horizon=4,
        alpha=0.5,
        num_candidates=16,
        shift=PolicyShift(sample=True),
    )
    real = make_transition_buffer(100)
    real.extend(TensorDict({"observation": torch.randn(50, 3)}, [50]))
    collector = ModelRolloutCollector(
        env, real, planner=planner, num_start_states=32, horizon=4, total_batches=5
    )
    fractions = []
    for _ in collector:
        assert collector.last_stats["improvement"] >= 0.0
        fractions.append(collector.last_stats["plan_used_fraction"])
    assert all(0.0 <= f <= 1.0 for f in fractions)


def _true_gain_collector(**kwargs):
    """A Pendulum planner's collector replaying 8 of its 40 start states in the simulator."""
    planner = DMDMPCPlanner(
        env=PendulumDynamicsEnv(),
        policy=damping_policy(),
        horizon=5,
        alpha=1.0,
        num_candidates=32,
        proposal=GaussianProposal(generator=generator()),
    )
    real = make_transition_buffer(500)
    real.extend(random_transitions("Pendulum-v1", 200))
    collector = ModelRolloutCollector(
        planner.env,
        real,
        planner=planner,
        num_start_states=40,
        horizon=5,
        true_gain=SimulatorReplay("Pendulum-v1"),
        true_gain_states=8,
        **kwargs,
    )
    return collector, planner, real


def test_collector_logs_true_gain_on_a_subsample():
    collector, planner, real = _true_gain_collector()
    collector.next_batch()
    stats = collector.last_stats
    assert stats["true_gain"] == pytest.approx(stats["predicted_gain"], abs=1e-2)
    assert stats["true_gain_sign_agreement"] > 0.8
    with pytest.raises(ValueError, match="true_gain needs a planner"):
        ModelRolloutCollector(
            planner.env, real, policy=damping_policy(), true_gain=SimulatorReplay("Pendulum-v1")
        )


def test_collector_tail_gain_is_measurement_only():
    """``true_gain_tail_steps`` adds the plan-then-policy gain and leaves the data alone."""
    batches, stats = [], []
    for tail in (0, 20):
        collector, planner, real = _true_gain_collector(true_gain_tail_steps=tail)
        torch.manual_seed(0)
        batches.append(collector.next_batch())
        stats.append(collector.last_stats)
    assert "true_tail_gain" not in stats[0]
    assert math.isfinite(stats[1]["true_tail_gain"])
    # a tail of 20 steps after the plan is not the 5-step gain
    assert stats[1]["true_tail_gain"] != pytest.approx(stats[1]["true_gain"])
    assert (batches[0] == batches[1]).all()
    with pytest.raises(ValueError, match="true_gain_tail_steps"):
        ModelRolloutCollector(planner.env, real, planner=planner, true_gain_tail_steps=-1)


# ------------------------------------------------------------------ tensor hot path
@pytest.mark.parametrize("num_policy_candidates", [0, 3])
def test_tensor_path_equals_the_env_step_path(num_policy_candidates):
    """Same members, same noise stream: stepping on tensors gives the env.step results."""
    start = TensorDict({"observation": torch.randn(7, 3)}, [7])
    actor, qvalue = make_sac_modules(3, Bounded(-2.0, 2.0, shape=(1,)), hidden_sizes=(16, 16))
    loss, _ = make_sac_loss(actor, qvalue)
    outs = []
    for tensor_path in (True, False):
        env = ensemble_env(sample=False)  # the env path cannot share noise across rollouts
        planner = DMDMPCPlanner(
            env=env,
            policy=actor,
            value=SoftStateValue.from_sac_loss(loss),
            horizon=5,
            alpha=0.6,
            num_candidates=12 - num_policy_candidates,  # the policy's candidates come on top
            iterations=DMDIterations(steps=2),
            proposal=GaussianProposal(covariance_step=0.3, generator=generator(4)),
            shift=PolicyShift(policy_candidates=num_policy_candidates),
            stepper=EnsembleStepper(env, scoring="sample") if tensor_path else EnvStepper(env),
        )
        assert isinstance(planner.stepper, EnsembleStepper) is tensor_path
        torch.manual_seed(1)  # the value's and policy candidates' samples
        data, stats = planner.plan_rollout(start, return_stats=True)
        torch.manual_seed(2)
        action = planner(start.clone())["action"]
        outs.append((data, stats, action))
    (d1, s1, a1), (d2, s2, a2) = outs
    for key in [
        "observation",
        "action",
        ("next", "observation"),
        ("next", "reward"),
        ("next", "done"),
        "model_member",
        "valid",
    ]:
        assert torch.equal(d1[key], d2[key]), key
    for key in ["plan_return", "policy_return", "improvement", "used_plan"]:
        assert torch.equal(s1[key], s2[key]), key
    assert torch.equal(a1, a2)


def test_tensor_path_alpha_zero_is_the_policy_rollout():
    env = ensemble_env(sample=False)
    actor, _ = make_sac_modules(3, env.action_spec, hidden_sizes=(16, 16))
    start = TensorDict({"observation": torch.randn(6, 3)}, [6])
    planner = DMDMPCPlanner(env=env, policy=actor, horizon=4, alpha=0.0)
    data, stats = planner.plan_rollout(start, return_stats=True)
    td0 = env.reset(start.clone()).set("model_member", data["model_member"][:, 0])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        own = env.rollout(4, actor, auto_reset=False, tensordict=td0)
    for key in ["observation", "action", ("next", "observation"), ("next", "reward")]:
        torch.testing.assert_close(data[key], own[key])
    assert not stats["used_plan"].any() and torch.equal(stats["improvement"], torch.zeros(6))


def test_shared_elite_scoring_is_deterministic_given_the_members():
    """`scoring="mean"`: all candidates of a start state on its elite, mean predictions."""
    env = ensemble_env(sample=True)
    actor, _ = make_sac_modules(3, env.action_spec, hidden_sizes=(16, 16))
    start = TensorDict({"observation": torch.randn(5, 3)}, [5])
    planner = DMDMPCPlanner(
        env=env,
        policy=actor,
        horizon=4,
        alpha=1.0,
        num_candidates=20,
        proposal=GaussianProposal(generator=generator(0)),
    )
    assert planner.stepper.scoring == "mean"
    # candidate returns with the same noise must not depend on the model's sampling noise:
    # two rounds from the same planner seed and member draw give the same plan
    env.world_model.generator.manual_seed(3)
    planner.proposal.generator.manual_seed(0)
    first = planner(start.clone())["action"]
    env.world_model.generator.manual_seed(3)
    planner.proposal.generator.manual_seed(0)
    torch.randn(1000)  # the global stream is not used
    assert torch.equal(planner(start.clone())["action"], first)
    with pytest.raises(ValueError, match="EnsembleStepper needs a model env with step_tensors"):
        EnsembleStepper(PendulumDynamicsEnv(), scoring="mean")


def test_feedback_alpha_zero_is_the_policy_and_needs_the_policy_shift():
    env = PendulumDynamicsEnv()
    start = TensorDict({"observation": pendulum_start_states(4)["observation"]}, [4])
    own = env.rollout(5, damping_policy(), auto_reset=False, tensordict=env.reset(start.clone()))
    planner = DMDMPCPlanner(
        env=env, policy=damping_policy(), horizon=5, alpha=0.0, shift=FeedbackShift()
    )
    torch.testing.assert_close(planner.plan_rollout(start)["action"], own["action"])
    # the planner takes one shift object, and so does the config's shift section: the feedback
    # shift has no knob of another shift's
    built = DMDMPCPlannerConfig(alpha=0.5, shift={"name": "feedback"}).make(
        env, damping_policy(), horizon=5
    )
    assert isinstance(built.shift, FeedbackShift)
    with pytest.raises(ValueError, match="shift.sample for FeedbackShift; valid settings of sh"):
        DMDMPCPlannerConfig(alpha=0.5, shift={"name": "feedback", "sample": True})
    # 0.2's flat keys, regrouped (and still refused where they contradict each other)
    with pytest.raises(ValueError, match="execution='feedback'"), pytest.warns(DeprecationWarning):
        DMDMPCPlannerConfig.from_config({"alpha": 0.5, "execution": "feedback", "shift": "zero"})


# ------------------------------------------------------------------ shifts, bad input
def test_shift_objects():
    env = PendulumDynamicsEnv()
    assert isinstance(
        DMDMPCPlanner(env=env, policy=damping_policy(), horizon=3, alpha=1.0).shift, PolicyShift
    )
    planner = DMDMPCPlanner(
        env=env, horizon=3, alpha=1.0, shift=PreviousMeanShift(fill="zero"), num_candidates=8
    )
    td = TensorDict({"observation": pendulum_start_states(2)["observation"]}, [2])
    planner(td)  # the previous mean travels in the tensordict, written under "next"
    assert td["next", planner.tensor_keys.previous_mean].shape == (2, 3, 1)

    class ConstantShift(DMDShift):
        def prior(self, td, *, policy_actions, zeros):
            return torch.full_like(zeros, 1.5)

    planner = DMDMPCPlanner(env=env, horizon=3, alpha=0.0, shift=ConstantShift(), num_candidates=8)
    action = planner(TensorDict({"observation": pendulum_start_states(2)["observation"]}, [2]))[
        "action"
    ]
    assert torch.equal(action, torch.full((2, 1), 1.5))  # alpha 0: the prior itself
    with pytest.raises(ValueError, match="std_source=.policy. needs a policy"):
        DMDMPCPlanner(
            env=env,
            horizon=3,
            alpha=1.0,
            shift=ZeroShift(),
            proposal=GaussianProposal(std_source="policy"),
        )


def test_non_finite_start_state_is_refused():
    planner = DMDMPCPlanner(env=PendulumDynamicsEnv(), horizon=3, alpha=1.0, shift="zero")
    obs = pendulum_start_states(3)["observation"]
    obs[1, 2] = float("nan")
    with pytest.raises(ValueError, match="non-finite start states"):
        planner(TensorDict({"observation": obs}, [3]))


@pytest.mark.parametrize("n", [3, 40])  # fewer inputs than elites, and the one-elite shortcut
def test_one_elite_for_all_inputs_is_that_elites_prediction(n):
    env = ensemble_env(sample=False)
    wm = env.world_model
    obs, act = torch.randn(n, 3), torch.rand(n, 1)
    slot = torch.full((n,), 2, dtype=torch.long)
    shared, _, _ = wm.predict(obs, act, member_slot=slot)
    elite = int(wm.ensemble.elites[2])
    wm.set_propagation("member", member=elite)
    alone, _, _ = wm.predict(obs, act)
    torch.testing.assert_close(shared, alone)
    # and mixed slots still go through the layout: each input through its own elite
    wm.set_propagation("ts1")
    mixed = torch.arange(n) % wm.ensemble.num_elites
    out, _, _ = wm.predict(obs, act, member_slot=mixed)
    first = mixed == 2
    torch.testing.assert_close(out[first], alone[first])


# ------------------------------------------------- planner_gain.py --budget (planner_budget.py)
def _budget_module():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import planner_budget as benchmark

    return benchmark


def test_budget_rule_and_pareto_front():
    """The rule of the budget sweep: fewest model steps among the variants good on every cell."""
    bm = _budget_module()
    g = generator(0)
    ref = torch.randn(100, generator=g) + 2.0

    def row(steps, gain):
        return {"model_steps": steps, **bm.paired_comparison(gain, ref)}

    cells = {
        c: {
            "reference": row(2500, ref),
            "cheap_good": row(500, ref - 0.05),  # within 1 s.e. / >= 90 %: qualifies
            "cheaper_bad": row(250, 0.5 * ref),  # half the gain: fails the rule
            "dear_good": row(1000, ref + 0.1),
        }
        for c in ("a", "b")
    }
    assert bm.choose_budget_variant(cells) == "cheap_good"
    cells["b"]["cheap_good"] = row(500, 0.5 * ref)  # fails on one cell: the next one
    assert bm.choose_budget_variant(cells) == "dear_good"
    posthoc = next(iter(bm.BUDGET_POSTHOC))  # added after the sweep: never frozen
    with_posthoc = {c: {**rows, posthoc: row(100, ref)} for c, rows in cells.items()}
    assert bm.choose_budget_variant(with_posthoc) == "dear_good"
    for c in cells:
        cells[c].pop("dear_good")
    assert bm.choose_budget_variant(cells) is None  # none on every cell: freeze nothing
    points = {n: (r["model_steps"], r["gain"]) for n, r in cells["a"].items()}
    front = bm.pareto_front(points)
    for name, (s, gain) in points.items():
        dominated = any(
            s2 <= s and g2 >= gain and (s2 < s or g2 > gain)
            for n2, (s2, g2) in points.items()
            if n2 != name
        )
        assert (name in front) != dominated


def test_budget_sweep_counts_model_steps_and_resumes(tmp_path, monkeypatch):
    """Tiny --budget run: fewer candidates or iterations spend fewer model steps; a rerun skips."""
    import argparse

    bm = _budget_module()
    monkeypatch.setattr(bm, "MODEL_EPOCHS", 2)
    args = argparse.Namespace(
        tasks=["InvertedPendulum-v5"],
        policies=["untrained"],
        budget_variants=["n25", "iter1", "icem_n25"],
        states=6,
        horizon=5,
        transitions=300,
        seed=0,
        cache=tmp_path / "cache",
        budget_dir=tmp_path / "out",
        budget_timing=False,
    )
    bm.run_budget(args)
    summary = json.loads((tmp_path / "out" / "planner_budget.json").read_text())
    rows = summary["cells"]["InvertedPendulum-v5 untrained"]
    steps = {n: r["model_steps"] for n, r in rows.items()}
    assert steps["reference"] == 100 * 5 * 5  # N x iterations x H of the demorl preset
    assert steps["iter1"] == 100 * 5
    assert steps["n25"] == 25 * 5 * 5 < steps["reference"]
    assert steps["icem_n25"] < steps["n25"]  # population decay, two elites carried
    assert (tmp_path / "out" / "gain_vs_model_steps.png").stat().st_size > 0
    assert "| variant |" in (tmp_path / "out" / "pareto.md").read_text()

    def refuse(*a, **k):
        raise AssertionError("a cached variant was planned again")

    monkeypatch.setattr(bm, "make_planner", refuse)
    bm.run_budget(args)  # every variant cached: nothing planned


def test_online_budget_plans_at_the_online_horizon_and_never_chooses_one_iteration(
    tmp_path, monkeypatch
):
    """--budget --budget-online: H = 15, iter1 reported but never chosen, latency rows."""
    import argparse

    bm = _budget_module()
    monkeypatch.setattr(bm, "MODEL_EPOCHS", 2)
    args = argparse.Namespace(
        tasks=["InvertedPendulum-v5"],
        policies=["untrained"],
        budget_variants=["iter1", "n25"],
        states=4,
        horizon=5,  # ignored: the online horizon is BUDGET_ONLINE_HORIZON
        transitions=300,
        seed=0,
        cache=tmp_path / "cache",
        budget_dir=tmp_path / "online",
        budget_timing=False,
        budget_online=True,
    )
    bm.run_budget(args)
    summary = json.loads((tmp_path / "online" / "planner_budget.json").read_text())
    assert summary["horizon"] == bm.BUDGET_ONLINE_HORIZON == 15
    rows = summary["cells"]["InvertedPendulum-v5 untrained"]
    assert rows["reference"]["model_steps"] == 100 * 5 * 15
    assert rows["iter1"]["model_steps"] == 100 * 15 and rows["n25"]["model_steps"] == 25 * 5 * 15
    assert summary["chosen"] != "iter1"
    assert "iter1 (1 iteration: not eligible)" in (tmp_path / "online" / "pareto.md").read_text()
    cells = {"a": {n: {**r, "meets_rule": True} for n, r in rows.items() if n != "n25"}}
    assert bm.choose_budget_variant(cells, ineligible=("iter1",)) is None
    with pytest.raises(SystemExit, match="unknown --budget-variants"):
        bm.run_budget(argparse.Namespace(**{**vars(args), "budget_variants": ["icem_n25_iter3"]}))


def test_online_latencies_report_the_bare_forward_limit(tmp_path):
    bm = _budget_module()
    ens = ProbabilisticEnsemble(5, 5, num_members=3, num_elites=2, hidden_features=8)
    world_model = WorldModel(ens, observation_dim=4, action_dim=1)
    model_env = EnsembleModelEnv(world_model, action_spec=Bounded(-3.0, 3.0, shape=(1,)))
    loss = bm.make_loss("InvertedPendulum-v5", 4, model_env.action_spec, "untrained", 0)
    settings = bm.preset_planner_settings("demorl")
    rows = bm.online_latencies(
        model_env,
        loss,
        torch.zeros(4),
        {"reference": settings, "n25": {**settings, "num_candidates": 25}},
        horizon=3,
        seed=0,
        repeats=2,
    )
    assert [r["variant"] for r in rows] == ["reference", "n25"]
    assert rows[0]["model_steps_per_plan"] == 100 * 5 * 3 + 2 * 3
    assert all(r["online_latency_ms"] > 0 and r["bare_ms"] > 0 for r in rows)


def test_online_profile_counts_the_sequential_model_steps(monkeypatch):
    """--budget-online-profile: per variant, eager then with compiled layers (not compiled here:
    torch.compile is not what is tested), the plan's chain of iterations x H + 2 H model steps."""
    bm = _budget_module()
    ens = ProbabilisticEnsemble(5, 5, num_members=3, num_elites=2, hidden_features=8)
    monkeypatch.setattr(ProbabilisticEnsemble, "compile_layers", lambda self, **kwargs: self)
    world_model = WorldModel(ens, observation_dim=4, action_dim=1)
    model_env = EnsembleModelEnv(world_model, action_spec=Bounded(-3.0, 3.0, shape=(1,)))
    loss = bm.make_loss("InvertedPendulum-v5", 4, model_env.action_spec, "untrained", 0)
    settings = bm.preset_planner_settings("demorl")
    variants = {"reference": settings, "iter1": bm.merged(settings, bm.BUDGET_VARIANTS["iter1"])}
    rows = bm.online_profile(
        model_env, loss, torch.zeros(4), variants, horizon=3, seed=0, repeats=2
    )
    assert [(r["variant"], r["compiled_layers"]) for r in rows] == [
        ("reference", False),
        ("iter1", False),
        ("reference", True),
        ("iter1", True),
    ]
    assert [r["sequential_model_steps"] for r in rows[:2]] == [5 * 3 + 2 * 3, 1 * 3 + 2 * 3]
    assert all(r["model_step_ms"] > 0 and r["bare_forward_ms"] > 0 for r in rows)


def test_simulator_replay_continues_leg2r_from_any_observation():
    # Leg2R's physics state includes the path's clock: a replay from a stored observation
    # (no simulator state kept) must step exactly as the env that made it
    import torchrl_demorl.robots  # noqa: F401

    env = gym.make("torchrl_demorl/Leg2R-v1").unwrapped
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    observations, actions, rewards, nexts = [], [], [], []
    for _ in range(40):
        action = np.clip(env.pd_action(obs) + rng.normal(0, 0.2, 2), -1, 1).astype(np.float32)
        nxt, reward, *_ = env.step(action)
        observations.append(obs), actions.append(action), rewards.append(reward)
        nexts.append(nxt)
        obs = nxt
    replay = SimulatorReplay("torchrl_demorl/Leg2R-v1", gamma=1.0)
    start = torch.as_tensor(np.stack(observations[::8]))
    acts = torch.as_tensor(np.stack(actions[::8]))
    result = replay.returns(start, lambda x, h: acts, horizon=1)
    assert replay.last_reconstruction_error < 1e-5
    np.testing.assert_allclose(result.returns.numpy(), rewards[::8], atol=1e-4)
    np.testing.assert_allclose(result.final_observation.numpy(), np.stack(nexts[::8]), atol=1e-4)
