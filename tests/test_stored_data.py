"""What the inner loop stores into D_MPC: labels and actions as strategy objects (issue 18)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_demorl.collectors import (
    EliteMean,
    IndependentElite,
    ModelRolloutCollector,
    Pessimistic,
    PlanAndPolicyActions,
    PlannedActions,
    PolicyActionsAtPlannedStates,
    PolicyNoiseActions,
    SelectingElite,
    TwoPolicyActions,
    make_labels,
    make_stored_actions,
)
from torchrl_demorl.data import TRANSITION_KEYS, make_transition_buffer
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
from torchrl_demorl.model_based import ModelBasedImagination
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel, WorldModelTrainer
from torchrl_demorl.objectives import make_sac_modules
from torchrl_demorl.planners import DMDIterations, DMDMPCPlanner, GaussianProposal

from helpers import (
    damping_policy,
    dmd_planner,
    ensemble_env,
    generator,
    transition_buffer,
)

LABEL_NAMES = ("selecting", "independent", "elite_mean", "pessimistic")


def _planner(env, policy=None, seed=0, **kwargs):
    """This file's planner: 4 steps on ``env``, shifted by a damping policy unless given one."""
    policy = damping_policy(0.5) if policy is None else policy
    kwargs = {"horizon": 4, "shift": "policy", **kwargs}
    return dmd_planner(env=env, policy=policy, seed=seed, **kwargs)


def _real(n=64, seed=0):
    obs = torch.randn(n, 3, generator=generator(seed))
    return transition_buffer(TensorDict({"observation": obs}, [n]), capacity=200)


def _planned_batch(env, n=24, seed=0, policy=None):
    """A flat batch of planned transitions with the elite each ran on (as the collector keeps)."""
    start = TensorDict({"observation": torch.randn(n, 3, generator=generator(seed))}, [n])
    rollout = _planner(env, policy=policy, seed=seed).plan_rollout(start)
    keys = [*TRANSITION_KEYS, env.member_key]
    return rollout.select(*keys)[rollout["valid"]]


def _elite_means(env, obs, action):
    """Each elite's mean prediction, one elite at a time (the reference, not the batched call)."""
    wm = env.world_model
    outs = [
        wm.predict(obs, action, member_slot=torch.full(obs.shape[:-1], e), sample=False)
        for e in range(wm.ensemble.num_elites)
    ]
    return torch.stack([o[0] for o in outs]), torch.stack([o[1] for o in outs])


# ---------------------------------------------------------------------------- labels
def test_selecting_elite_is_the_identity():
    env = ensemble_env()
    batch = _planned_batch(env)
    assert SelectingElite().relabel(env, batch) is batch


@pytest.mark.parametrize("sample", [False, True])
def test_independent_elite_labels_with_another_elite_for_every_transition(sample):
    env = ensemble_env(sample=sample)
    batch = _planned_batch(env, n=60)
    out = IndependentElite().relabel(env, batch)
    selecting, labelling = batch[env.member_key], out[env.member_key]
    assert (labelling != selecting).all()
    # uniform over the other elites: both alternatives of a 3-elite ensemble occur
    assert set(((labelling - selecting) % 3).tolist()) == {1, 2}
    assert torch.equal(out["observation"], batch["observation"])
    assert torch.equal(out["action"], batch["action"])
    if not sample:  # deterministic: exactly that elite's mean prediction at the same (s, a)
        nxt, rew, _ = env.step_tensors(
            batch["observation"], batch["action"], member=labelling, scoring="mean"
        )
        torch.testing.assert_close(out["next", "observation"], nxt)
        torch.testing.assert_close(out["next", "reward"], rew)
        assert not torch.allclose(out["next", "reward"], batch["next", "reward"])


def test_independent_elite_with_one_elite_keeps_it():
    env = ensemble_env(num_elites=1)
    batch = _planned_batch(env)
    out = IndependentElite().relabel(env, batch)
    assert (out[env.member_key] == 0).all()
    torch.testing.assert_close(out["next", "reward"], batch["next", "reward"])


def test_elite_mean_labels_are_the_mean_of_the_per_elite_means_terminations_recomputed():
    def terminates(obs, action, next_obs):
        return next_obs[..., :1] > 0

    env = ensemble_env(sample=True, termination_fn=terminates)
    batch = _planned_batch(env, n=40)
    out = EliteMean().relabel(env, batch)
    nxt, rew = _elite_means(env, batch["observation"], batch["action"])
    torch.testing.assert_close(out["next", "observation"], nxt.mean(0))
    torch.testing.assert_close(out["next", "reward"], rew.mean(0))
    expected = out["next", "observation"][..., :1] > 0
    assert torch.equal(out["next", "terminated"], expected)
    assert torch.equal(out["next", "done"], expected)
    assert expected.any() and not expected.all()  # the rule was exercised both ways


def test_pessimistic_reward_is_below_the_elite_mean_equal_iff_the_elites_agree():
    env = ensemble_env()
    batch = _planned_batch(env, n=40)
    mean = EliteMean().relabel(env, batch)
    low = Pessimistic(penalty=2.0).relabel(env, batch)
    nxt, _ = _elite_means(env, batch["observation"], batch["action"])
    u = (nxt - nxt.mean(0)).norm(dim=-1).amax(0).unsqueeze(-1)  # MOPO's disagreement
    assert (u > 0).all()
    torch.testing.assert_close(low["next", "reward"], mean["next", "reward"] - 2.0 * u)
    assert (low["next", "reward"] < mean["next", "reward"]).all()
    torch.testing.assert_close(low["next", "observation"], mean["next", "observation"])
    zero = Pessimistic(penalty=0.0).relabel(env, batch)
    torch.testing.assert_close(zero["next", "reward"], mean["next", "reward"])
    # every elite the same network: no disagreement, no penalty
    ens = env.world_model.ensemble
    with torch.no_grad():
        for w, b in zip(ens.weights, ens.biases):
            w.copy_(w[:1].expand_as(w))
            b.copy_(b[:1].expand_as(b))
    agree = Pessimistic(penalty=2.0).relabel(env, batch)
    torch.testing.assert_close(
        agree["next", "reward"], EliteMean().relabel(env, batch)["next", "reward"]
    )


def test_relabelling_is_one_batched_model_call(monkeypatch):
    env = ensemble_env()
    batch = _planned_batch(env, n=30)
    calls = []
    forward = env.world_model.ensemble.forward
    monkeypatch.setattr(
        env.world_model.ensemble, "forward", lambda *a, **k: calls.append(1) or forward(*a, **k)
    )
    for labels in (IndependentElite(), EliteMean(), Pessimistic()):
        calls.clear()
        labels.relabel(env, batch)
        assert len(calls) == 1, labels


def test_factories_name_the_valid_choices():
    assert [type(make_labels(n)) for n in LABEL_NAMES] == [
        SelectingElite,
        IndependentElite,
        EliteMean,
        Pessimistic,
    ]
    assert make_labels("pessimistic", penalty=0.3).penalty == 0.3
    with pytest.raises(ValueError, match="valid choices: 'elite_mean', 'independent'"):
        make_labels("foo")
    with pytest.raises(ValueError, match="penalty must lie in"):
        Pessimistic(penalty=-1.0)
    assert isinstance(make_stored_actions("plan"), PlannedActions)
    assert isinstance(make_stored_actions("plan_with_policy_noise"), PolicyNoiseActions)
    actor = damping_policy(0.5)
    made = make_stored_actions("policy_at_planned_states", policy=actor)
    assert isinstance(made, PolicyActionsAtPlannedStates) and made.policy is actor
    with pytest.raises(ValueError, match="'plan', 'plan_and_policy', 'plan_with_policy_noise'"):
        make_stored_actions("noise")


# ---------------------------------------------------------------------------- collector
def _collect(env, *, seed=0, planner=True, **kwargs):
    torch.manual_seed(seed)
    actor = kwargs.pop("actor", None)
    collector = ModelRolloutCollector(
        env,
        _real(seed=seed),
        planner=_planner(env, policy=actor, seed=seed) if planner else None,
        policy=(actor or damping_policy(0.5)) if not planner else None,
        num_start_states=32,
        horizon=4,
        **kwargs,
    )
    return collector.next_batch(), collector.last_stats


@pytest.mark.parametrize("sample", [False, True])
def test_default_collector_output_is_bitwise_todays(sample):
    env = ensemble_env(sample=sample, termination_fn=lambda o, a, n: n[..., :1] > 1.0)
    batch, stats = _collect(env)
    # today's code: the plan's rollout, cut after the first done, TRANSITION_KEYS only
    env2 = ensemble_env(sample=sample, termination_fn=lambda o, a, n: n[..., :1] > 1.0)
    torch.manual_seed(0)
    start = _real(seed=0).sample(32).select("observation")
    rollout = _planner(env2, seed=0).plan_rollout(start)
    today = rollout.select(*TRANSITION_KEYS)[rollout["valid"]]
    assert batch.shape == today.shape and set(batch.keys(True, True)) == set(today.keys(True, True))
    for key in TRANSITION_KEYS:
        assert torch.equal(batch[key], today[key]), key
    explicit, _ = _collect(
        ensemble_env(sample=sample, termination_fn=lambda o, a, n: n[..., :1] > 1.0),
        labels=SelectingElite(),
        stored_actions=PlannedActions(),
        store_steps=None,
    )
    assert (explicit == batch).all()
    assert stats["terminal_share"] == pytest.approx(
        float(today["next", "terminated"].float().mean())
    )
    assert 0.0 < stats["terminal_share"] < 1.0
    assert "relabel_reward_shift" not in stats


@pytest.mark.parametrize("k", [1, 2])
def test_store_steps_keeps_only_the_first_k_planned_steps(k):
    batch_all, _ = _collect(ensemble_env())
    batch_k, stats = _collect(ensemble_env(), store_steps=k)
    # no termination: every trajectory has all 4 steps; the first k of each are kept, in order
    assert batch_all.shape[0] == 32 * 4 and batch_k.shape[0] == 32 * k
    by_state = batch_all.reshape(32, 4)[:, :k].reshape(-1)
    assert (batch_k == by_state).all()
    assert stats["transitions"] == 32 * k


def test_store_steps_sizes_d_mpc_and_is_passed_through():
    env = ensemble_env()
    collector = ModelRolloutCollector(
        env, _real(), planner=_planner(env), horizon=4, num_start_states=8, store_steps=1,
        labels=EliteMean(),
    )  # fmt: skip
    mb = ModelBasedImagination(WorldModelTrainer(env.world_model, max_epochs=1), collector)
    assert mb.capacity == 8  # 8 start states x the 1 stored step, not x H = 4
    assert isinstance(mb.collector.labels, EliteMean) and mb.collector.store_steps == 1
    assert len(mb.imagine(epoch=0)) == 8
    assert "relabel_reward_shift" in mb.last_stats and "terminal_share" in mb.last_stats
    # two stored transitions per kept step (plan and policy): the pool holds both
    actor, _ = make_sac_modules(3, env.action_spec, hidden_sizes=(16,))
    collector = ModelRolloutCollector(
        env, _real(), planner=_planner(env, policy=actor), horizon=4, num_start_states=8,
        store_steps=1, stored_actions=PlanAndPolicyActions(),
    )  # fmt: skip
    both = ModelBasedImagination(WorldModelTrainer(env.world_model, max_epochs=1), collector)
    assert both.capacity == 16
    assert len(both.imagine(epoch=0)) == 16


@pytest.mark.parametrize("planner", [True, False])
def test_relabel_reward_shift_is_labels_minus_the_selecting_elite(planner):
    selecting, _ = _collect(ensemble_env(), planner=planner)
    relabelled, stats = _collect(ensemble_env(), planner=planner, labels=EliteMean())
    # the same plans (the relabelling draws nothing), other labels at the same (s, a)
    assert torch.equal(relabelled["observation"], selecting["observation"])
    assert torch.equal(relabelled["action"], selecting["action"])
    expected = float((relabelled["next", "reward"] - selecting["next", "reward"]).mean())
    assert stats["relabel_reward_shift"] == pytest.approx(expected, abs=1e-6)
    assert stats["relabel_reward_shift"] != 0.0


def test_policy_noise_actions_vary_around_the_plan_in_bounds_and_are_relabelled():
    env = ensemble_env()  # mean predictions: a fresh model step is deterministic given the elite
    actor, _ = make_sac_modules(3, env.action_spec, hidden_sizes=(16,))
    with torch.no_grad():  # a wide policy, so that clipping at the bounds is exercised
        last = [m for m in actor.modules() if isinstance(m, torch.nn.Linear)][-1]
        last.bias[1:] += 2.0  # the scale's half of [loc, scale]
    batch = _planned_batch(env, n=40, policy=actor)
    out = PolicyNoiseActions().resample(env, batch, policy=actor)
    action = out["action"]
    assert (action != batch["action"]).float().mean() > 0.9
    assert (action >= -2.0).all() and (action <= 2.0).all()
    assert ((action == 2.0) | (action == -2.0)).any()
    assert torch.equal(out[env.member_key], batch[env.member_key])  # same (selecting) elite
    nxt, rew, term = env.step_tensors(
        out["observation"], action, member=out[env.member_key], scoring="sample"
    )
    torch.testing.assert_close(out["next", "observation"], nxt)
    torch.testing.assert_close(out["next", "reward"], rew)
    assert torch.equal(out["next", "terminated"], term)
    # the noise is the policy's own: a deterministic policy adds none
    same = PolicyNoiseActions(policy=damping_policy(0.5)).resample(env, batch)
    assert torch.equal(same["action"], batch["action"])


def test_policy_actions_at_planned_states_keep_the_states_and_take_the_policys_samples():
    """The plan's states, the policy's sampled actions there, one model step as the label."""
    env = ensemble_env()
    actor, _ = make_sac_modules(3, env.action_spec, hidden_sizes=(16,))
    with torch.no_grad():  # a nearly deterministic policy: its samples are its mean
        last = [m for m in actor.modules() if isinstance(m, torch.nn.Linear)][-1]
        last.bias[1:] -= 20.0  # the scale's half of [loc, scale]
    plan = _planned_batch(env, n=40, policy=actor)
    out = PolicyActionsAtPlannedStates(policy=actor).resample(env, plan)
    assert torch.equal(out["observation"], plan["observation"])  # the plan's states
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        mean = actor(TensorDict({"observation": out["observation"]}, out.shape))["action"]
    assert (out["action"] - mean).abs().mean() < 0.03  # the policy's (scale 0.01) samples
    assert (plan["action"] - mean).abs().mean() > 0.3  # not the plan's actions
    assert torch.equal(out[env.member_key], plan[env.member_key])  # the rollout's elite
    nxt, rew, term = env.step_tensors(
        out["observation"], out["action"], member=out[env.member_key], scoring="sample"
    )
    torch.testing.assert_close(out["next", "observation"], nxt)
    torch.testing.assert_close(out["next", "reward"], rew)
    # in the collector: the planned states, relabelled at the policy's actions
    stored, _ = _collect(ensemble_env(), actor=actor, stored_actions=PolicyActionsAtPlannedStates())
    planned, _ = _collect(ensemble_env(), actor=actor)
    assert torch.equal(stored["observation"], planned["observation"])
    assert not torch.equal(stored["next", "reward"], planned["next", "reward"])
    # both: the planned transitions as they were, then the policy's at the same states
    both, _ = _collect(ensemble_env(), actor=actor, stored_actions=PlanAndPolicyActions())
    n = planned.shape[0]
    assert both.shape == (2 * n,)
    assert (both[:n] == planned).all()
    assert torch.equal(both[n:]["observation"], planned["observation"])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        policy_mean = actor(TensorDict({"observation": planned["observation"]}, [n]))["action"]
    assert (both[n:]["action"] - policy_mean).abs().mean() < 0.03


def test_two_policy_actions_replace_the_planned_one_by_a_second_policy_sample():
    """The control of PlanAndPolicyActions: same states and layout, no planned action."""
    env = ensemble_env()
    actor, _ = make_sac_modules(3, env.action_spec, hidden_sizes=(16,))
    planned, _ = _collect(ensemble_env(), actor=actor)
    twice, _ = _collect(ensemble_env(), actor=actor, stored_actions=TwoPolicyActions())
    n = planned.shape[0]
    assert twice.shape == (2 * n,)
    assert torch.equal(twice[:n]["observation"], planned["observation"])
    assert torch.equal(twice[n:]["observation"], planned["observation"])
    # neither half keeps the plan's actions, and the two halves are independent samples
    assert (twice[:n]["action"] != planned["action"]).float().mean() > 0.9
    assert (twice[:n]["action"] != twice[n:]["action"]).float().mean() > 0.9
    # each is labelled by one model step at its own action on the rollout's elite
    batch = _planned_batch(env, n=40, policy=actor)
    out = TwoPolicyActions(policy=actor).resample(env, batch)
    rows = batch.shape[0]
    assert out.shape == (2 * rows,)
    assert torch.equal(out[env.member_key][rows:], batch[env.member_key])
    nxt, rew, _ = env.step_tensors(
        out["observation"], out["action"], member=out[env.member_key], scoring="sample"
    )
    torch.testing.assert_close(out["next", "observation"], nxt)
    torch.testing.assert_close(out["next", "reward"], rew)
    assert isinstance(make_stored_actions("policy_twice", policy=actor), TwoPolicyActions)
    with pytest.raises(ValueError, match="TwoPolicyActions needs a policy"):
        TwoPolicyActions().resample(env, planned)


def test_policy_noise_actions_in_the_collector_then_relabelled():
    env = ensemble_env()
    actor, _ = make_sac_modules(3, env.action_spec, hidden_sizes=(16,))
    plan, _ = _collect(ensemble_env(), actor=actor)
    noisy, stats = _collect(
        env, actor=actor, stored_actions=PolicyNoiseActions(), labels=EliteMean()
    )
    assert torch.equal(noisy["observation"], plan["observation"])
    assert not torch.equal(noisy["action"], plan["action"])
    assert (noisy["action"].abs() <= 2.0).all()
    # the stored labels are the elite mean at the stored (new) action
    nxt, rew = _elite_means(env, noisy["observation"], noisy["action"])
    torch.testing.assert_close(noisy["next", "reward"], rew.mean(0))
    torch.testing.assert_close(noisy["next", "observation"], nxt.mean(0))
    assert "relabel_reward_shift" in stats


def test_meaningless_combinations_are_refused_naming_the_valid_choices():
    env = ensemble_env()
    with pytest.raises(ValueError, match="no planner.*valid choices without a planner"):
        ModelRolloutCollector(
            env, _real(), policy=damping_policy(0.5), stored_actions=PolicyNoiseActions()
        )
    no_policy = DMDMPCPlanner(env=env, horizon=3, alpha=1.0, shift="zero")
    with pytest.raises(ValueError, match="needs a policy.*PlannedActions"):
        ModelRolloutCollector(env, _real(), planner=no_policy, stored_actions=PolicyNoiseActions())
    ModelRolloutCollector(  # a policy given to the collector is enough
        env,
        _real(),
        planner=no_policy,
        policy=damping_policy(0.5),
        stored_actions=PolicyNoiseActions(),
    )
    analytic = PendulumDynamicsEnv()
    with pytest.raises(ValueError, match="EnsembleModelEnv.*SelectingElite"):
        ModelRolloutCollector(analytic, _real(), policy=damping_policy(0.5), labels=EliteMean())
    with pytest.raises(TypeError, match="labels must be a TransitionLabels"):
        ModelRolloutCollector(env, _real(), policy=damping_policy(0.5), labels="independent")
    with pytest.raises(TypeError, match="stored_actions must be a StoredActions"):
        ModelRolloutCollector(env, _real(), policy=damping_policy(0.5), stored_actions="plan")
    with pytest.raises(ValueError, match="store_steps must be an integer >= 1"):
        ModelRolloutCollector(env, _real(), policy=damping_policy(0.5), store_steps=0)


# ---------------------------------------------------------------------------- real dynamics
@pytest.fixture(scope="module")
def fitted_pendulum():
    """An ensemble fitted on 800 random Pendulum-v1 transitions (the analytic simulator)."""
    torch.manual_seed(0)
    true = PendulumDynamicsEnv()
    true.set_seed(0)
    start = true.reset(TensorDict({}, [800]))
    data = true.step(start.set("action", torch.rand(800, 1) * 4 - 2))
    d_env = make_transition_buffer(800)
    d_env.extend(data.select("observation", "action", "next"))
    ens = ProbabilisticEnsemble(4, 4, num_members=5, num_elites=3, hidden_features=48)
    wm = WorldModel(
        ens,
        observation_dim=3,
        action_dim=1,
        termination_fn="Pendulum-v1",
        generator=generator(0),
    )
    trainer = WorldModelTrainer(wm, max_epochs=25, batch_size=64, generator=generator(0))
    trainer.fit(d_env)
    return true, EnsembleModelEnv.from_env(true, wm), d_env


def test_relabelled_plans_are_not_more_biased_than_the_selecting_elite_on_pendulum(
    fitted_pendulum,
):
    true, model_env, d_env = fitted_pendulum
    torch.manual_seed(0)
    planner = DMDMPCPlanner(
        env=model_env,
        policy=damping_policy(0.5),
        horizon=5,
        alpha=1.0,
        num_candidates=64,
        iterations=DMDIterations(steps=2),
        proposal=GaussianProposal(generator=generator(0)),
    )
    rollout = planner.plan_rollout(d_env.sample(500).select("observation"))
    batch = rollout.select(*TRANSITION_KEYS, model_env.member_key)[rollout["valid"]]
    truth = true.step(batch.select("observation", "action").clone())["next", "reward"]
    bias = {
        name: float((make_labels(name).relabel(model_env, batch)["next", "reward"] - truth).mean())
        for name in LABEL_NAMES
    }
    # the optimiser's curse: the elite that selected the plans promises the most
    assert bias["selecting"] > 0
    for name in ("independent", "elite_mean", "pessimistic"):
        assert abs(bias[name]) <= abs(bias["selecting"]), bias


def test_every_option_runs_on_the_model_device(device):
    env = ensemble_env(device, sample=True, hidden_features=16)
    actor, _ = make_sac_modules(3, env.action_spec, hidden_sizes=(16,), device=device)
    for labels in (SelectingElite(), IndependentElite(), EliteMean(), Pessimistic(penalty=0.5)):
        batch, stats = _collect(
            env, actor=actor, labels=labels, stored_actions=PolicyNoiseActions(), store_steps=2
        )
        assert batch["action"].device.type == device.type and batch.shape[0] == 32 * 2
        assert 0.0 <= stats["terminal_share"] <= 1.0


def test_state_shift_is_zero_where_rollouts_stay_and_grows_as_they_move_away():
    """x' = x + u: a zero policy stores its start states' distribution (0 at any horizon), a
    constant push moves every state by one unit a step."""
    from torchrl_demorl.envs.analytic import LinearQuadraticEnv

    def shift(horizon, action):
        env = LinearQuadraticEnv(torch.eye(3), torch.ones(3, 1), torch.eye(3), torch.eye(1))
        policy = TensorDictModule(
            lambda obs: torch.full_like(obs[..., :1], action), ["observation"], ["action"]
        )
        collector = ModelRolloutCollector(
            env, _real(), num_start_states=64, horizon=horizon, policy=policy
        )
        collector.next_batch()
        return collector.last_stats["state_shift"], collector.last_stats["start_states"]

    torch.manual_seed(0)
    assert shift(1, 1.0)[0] == pytest.approx(0.0, abs=1e-6)  # H = 1 stores the start states
    assert shift(4, 0.0)[0] == pytest.approx(0.0, abs=1e-6)
    one, four = shift(2, 1.0)[0], shift(4, 1.0)[0]  # mean offsets 0.5 and 1.5 units
    assert four == pytest.approx(3 * one, rel=0.25) and one > 0.2


def test_branch_steps_plan_from_the_policys_own_model_states():
    """The planner starts from the real states and the policy's k-step model rollout from
    them; with one stored step the stored states are those, not the plans' own."""
    actor, _ = make_sac_modules(3, ensemble_env().action_spec, hidden_sizes=(16,))
    torch.manual_seed(0)
    env = ensemble_env()
    plain = ModelRolloutCollector(
        env, _real(), planner=_planner(env, policy=actor), num_start_states=16,
        horizon=4, store_steps=1,
    )  # fmt: skip
    base = plain.next_batch()
    torch.manual_seed(0)
    env = ensemble_env()
    branched = ModelRolloutCollector(
        env, _real(), planner=_planner(env, policy=actor), num_start_states=16,
        horizon=4, store_steps=1, branch_steps=3,
    )  # fmt: skip
    batch = branched.next_batch()
    assert branched.last_stats["planner_start_states"] == 16 * 4  # no termination here
    assert batch.shape == (64,)
    assert torch.equal(batch["observation"][:16], base["observation"])  # the real ones first
    assert not torch.equal(batch["observation"][16:32], batch["observation"][:16])
    with pytest.raises(ValueError, match="branch_steps=2 .* needs a planner with a policy"):
        ModelRolloutCollector(ensemble_env(), _real(), policy=damping_policy(0.5), branch_steps=2)
    env = ensemble_env()
    collector = ModelRolloutCollector(
        env, _real(), planner=_planner(env, policy=actor), horizon=4, num_start_states=8,
        store_steps=1, branch_steps=3,
    )  # fmt: skip
    mb = ModelBasedImagination(WorldModelTrainer(env.world_model, max_epochs=1), collector)
    assert mb.capacity == 8 * 4
