"""The cost-aware planner options (issue 20, iCEM's): population decay, elite carry-over and an
early stop, each composed into the planner, off by default, with the round's cost counted."""

from __future__ import annotations

import pytest
import torch

from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
from torchrl_demorl.planners import (
    CEMEliteUtility,
    ColoredNoiseProposal,
    DMDIterations,
    DMDMPCPlanner,
    DMDMPCPlannerConfig,
    EliteCarryOver,
    GaussianProposal,
    MeanChangeStop,
    PopulationDecay,
)

from helpers import CountingStepper, ensemble_env, generator, pendulum_start_states

H, M = 5, 40

PROPOSALS = {
    "gaussian": lambda **kw: GaussianProposal(action_std=1.0, **kw),
    "colored": lambda **kw: ColoredNoiseProposal(beta=2.0, action_std=1.0, **kw),
}


def planner(
    proposal="gaussian",
    *,
    seed=1,
    covariance_step=0.0,
    optim_steps=1,
    population=None,
    elite_carry=None,
    early_stop=None,
    **kwargs,
):
    env = PendulumDynamicsEnv()
    kwargs = {
        "iterations": DMDIterations(
            steps=optim_steps, population=population, elite_carry=elite_carry, early_stop=early_stop
        ),
        "horizon": H,
        "alpha": 1.0,
        "shift": "zero",
        "num_candidates": M,
        "utility": CEMEliteUtility(elite_fraction=0.1),  # 4 elites of 40
        "proposal": PROPOSALS[proposal](covariance_step=covariance_step, generator=generator(seed)),
        "stepper": CountingStepper(env),
        **kwargs,
    }
    return DMDMPCPlanner(env=env, **kwargs)


# ---------------------------------------------------------------- off by default
def test_the_config_defaults_build_no_option_and_the_same_plan():
    config = DMDMPCPlannerConfig(num_candidates=24, iterations={"steps": 3}, shift={"name": "zero"})
    by_config = config.make(PendulumDynamicsEnv(), horizon=H, generator=generator(2))
    its = by_config.iterations
    assert (its.population, its.elite_carry, its.early_stop) == (None,) * 3
    assert type(by_config.proposal) is GaussianProposal
    plain = DMDMPCPlanner(
        env=PendulumDynamicsEnv(),
        horizon=H,
        alpha=1.0,
        shift="zero",
        num_candidates=24,
        iterations=DMDIterations(steps=3),
        proposal=GaussianProposal(generator=generator(2)),
    )
    # the options at their neutral values change nothing either
    neutral = DMDMPCPlanner(
        env=PendulumDynamicsEnv(),
        horizon=H,
        alpha=1.0,
        shift="zero",
        num_candidates=24,
        iterations=DMDIterations(
            steps=3, population=PopulationDecay(rate=1.0), elite_carry=EliteCarryOver(fraction=0.0)
        ),
        proposal=GaussianProposal(generator=generator(2)),
    )
    td = pendulum_start_states(4)
    ref, stats = plain.plan_rollout(td.clone(), return_stats=True)
    for other in (by_config, neutral):
        assert torch.equal(other.plan_rollout(td.clone())["action"], ref["action"])
    assert stats["iterations"].tolist() == [3] * 4
    assert stats["model_steps"].tolist() == [3 * 24 * H] * 4


def test_the_config_builds_each_option_from_plain_values():
    config = DMDMPCPlannerConfig.from_config(
        {
            "shift": {"name": "zero"},
            "proposal": {"name": "colored_noise", "beta": 2.5},
            "iterations": {
                "steps": 1,
                "population": {"rate": 1.25},
                "elite_carry": {"fraction": 0.3, "across_rounds": False},
                "early_stop": {"tolerance": 0.01},
            },
        }
    )
    flat = {  # 0.2's flat keys: the same objects, with a DeprecationWarning each
        "shift": "zero",
        "noise_beta": 2.5,
        "population_decay": 1.25,
        "elite_carry_fraction": 0.3,
        "elite_carry_across_rounds": False,
        "early_stop_tolerance": 0.01,
    }
    with pytest.warns(DeprecationWarning, match="Use iterations.population.rate"):
        old = DMDMPCPlannerConfig.from_config(flat)
    assert (old.shift, old.proposal, old.iterations) == (
        config.shift,
        {**config.proposal, "action_std": None, "std_source": "fixed", "covariance_step": 0.0},
        config.iterations,
    )
    built = config.make(PendulumDynamicsEnv(), horizon=H)
    assert isinstance(built.proposal, ColoredNoiseProposal) and built.proposal.beta == 2.5
    assert repr(built.iterations.population) == "PopulationDecay(rate=1.25)"
    assert repr(built.iterations.elite_carry) == "EliteCarryOver(fraction=0.3, across_rounds=False)"
    assert repr(built.iterations.early_stop) == "MeanChangeStop(tolerance=0.01)"
    with pytest.raises(ValueError, match="unknown planner setting 'elite_fraction_carry'"):
        DMDMPCPlannerConfig.from_config({"elite_fraction_carry": 0.3})
    with pytest.raises(ValueError, match=r"population decay rate must lie in \[1.0, inf\]"):
        DMDMPCPlannerConfig(iterations={"steps": 2, "population": {"rate": 0.8}})
    with pytest.raises(ValueError, match=r"early stop tolerance must be > 0 \(None: no early"):
        DMDMPCPlannerConfig(iterations={"steps": 2, "early_stop": {"tolerance": 0.0}})
    with pytest.raises(ValueError, match="elite_carry must be a EliteCarryOver or None"):
        DMDIterations(elite_carry=0.3)


# ---------------------------------------------------------------- population decay
@pytest.mark.parametrize("proposal", PROPOSALS)
def test_population_decay_spends_fewer_model_steps_and_reports_them(proposal):
    full = planner(proposal, optim_steps=4)
    decayed = planner(proposal, optim_steps=4, population=PopulationDecay(rate=2.0))
    td = pendulum_start_states(3)
    _, full_stats = full.plan_rollout(td.clone(), return_stats=True)
    _, stats = decayed.plan_rollout(td.clone(), return_stats=True)
    # N_i = max(40 / 2^i, 2 * 4 elites): 40, 20, 10, 8
    assert stats["model_steps"].tolist() == [(40 + 20 + 10 + 8) * H] * 3
    assert full_stats["model_steps"].tolist() == [4 * 40 * H] * 3
    # what the stepper stepped: the candidates, plus the plan's own rollout of H steps
    assert decayed.stepper.steps == 3 * (stats["model_steps"][0].item() + H)
    assert full.stepper.steps == 3 * (full_stats["model_steps"][0].item() + H)


# ---------------------------------------------------------------- elite carry-over
@pytest.mark.parametrize("proposal", PROPOSALS)
def test_carried_elites_never_give_a_worse_best_candidate_on_the_same_samples(proposal):
    td = pendulum_start_states(8)
    without = planner(proposal, optim_steps=2)
    carry = planner(proposal, optim_steps=2, elite_carry=EliteCarryOver(fraction=0.5))
    _, ref = without.plan_rollout(td.clone(), return_stats=True)
    _, stats = carry.plan_rollout(td.clone(), return_stats=True)
    # the second iteration samples the same 40 as without, plus ceil(0.5 * 4) = 2 carried
    assert stats["model_steps"].tolist() == [(40 + 42) * H] * 8
    assert (stats["best_candidate_score"] >= ref["best_candidate_score"]).all()


def test_with_carried_elites_the_best_candidate_only_improves_with_iterations():
    """Iteration k+1 evaluates iteration k's best again (the model is deterministic)."""
    td = pendulum_start_states(8)

    def best(steps, carry):
        elite_carry = EliteCarryOver(fraction=0.25) if carry else None
        p = planner(optim_steps=steps, elite_carry=elite_carry, covariance_step=0.5)
        return p.plan_rollout(td.clone(), return_stats=True)[1]["best_candidate_score"]

    with_carry = torch.stack([best(k, True) for k in range(1, 6)])
    assert (with_carry.diff(dim=0) >= 0).all()
    # without it, the best of a later iteration can be worse (the samples are new)
    without = torch.stack([best(k, False) for k in range(1, 6)])
    assert (without.diff(dim=0) < 0).any()


def test_elites_carried_into_the_next_round_join_its_candidates():
    carry = EliteCarryOver(fraction=0.5)
    first = planner(optim_steps=2, elite_carry=carry)
    td = pendulum_start_states(6)
    first.plan_rollout(td, return_stats=True)
    td.update(td.pop("next"))  # as step_mdp: the elites written under "next" to the root
    key = first.tensor_keys.carried_elites
    assert td[key].shape == (6, 2, H, 1)  # ceil(0.5 * 4) elites, shifted by one step
    with_carried = planner(seed=5, optim_steps=1, elite_carry=carry)
    _, stats = with_carried.plan_rollout(td.clone(), return_stats=True)
    fresh = planner(seed=5, optim_steps=1, elite_carry=carry)
    _, ref = fresh.plan_rollout(td.exclude(key), return_stats=True)
    assert stats["model_steps"].tolist() == [(40 + 2) * H] * 6
    assert ref["model_steps"].tolist() == [40 * H] * 6
    assert (stats["best_candidate_score"] >= ref["best_candidate_score"]).all()
    # a new episode (is_init) evaluates the prior (zero here) in place of the carried elites
    reset = td.clone().set("is_init", torch.ones(6, 1, dtype=torch.bool))
    as_prior = td.clone().set(key, torch.zeros_like(td[key]))
    plans = [
        planner(seed=5, optim_steps=1, elite_carry=carry).plan_rollout(t)["action"]
        for t in (reset, as_prior)
    ]
    assert torch.equal(*plans)
    # online: the primer carries them from step to step of the env
    online = planner(optim_steps=2, elite_carry=carry)
    env = PendulumDynamicsEnv().append_transform(online.make_tensordict_primer())
    rollout = env.rollout(4, online)
    assert rollout[key].shape == (4, 2, H, 1) and rollout[key][1:].abs().sum() > 0


# ---------------------------------------------------------------- early stop
@pytest.mark.parametrize("proposal", PROPOSALS)
def test_early_stop_ends_a_converged_round_and_not_an_unconverged_one(proposal):
    td = pendulum_start_states(3)
    stop = MeanChangeStop(tolerance=0.02)
    # the variance collapses onto the elites (covariance_step=1): the mean converges
    converging = planner(proposal, optim_steps=30, covariance_step=1.0, early_stop=stop)
    data, stats = converging.plan_rollout(td.clone(), return_stats=True)
    ran = stats["iterations"][0].item()
    assert 1 < ran < 30 and stats["model_steps"].tolist() == [ran * M * H] * 3
    # ... and the plan is the one of exactly that many iterations
    exact = planner(proposal, optim_steps=ran, covariance_step=1.0)
    assert torch.equal(exact.plan_rollout(td.clone())["action"], data["action"])
    # a fixed wide proposal keeps moving the mean: every iteration runs
    wandering = planner(proposal, optim_steps=30, early_stop=stop)
    assert (
        wandering.plan_rollout(td.clone(), return_stats=True)[1]["iterations"].tolist() == [30] * 3
    )


# ---------------------------------------------------------------- all together
@pytest.mark.parametrize("proposal", PROPOSALS)
def test_the_options_compose_and_the_count_matches_the_stepper(proposal):
    p = planner(
        proposal,
        optim_steps=6,
        covariance_step=1.0,
        population=PopulationDecay(rate=1.5),
        elite_carry=EliteCarryOver(fraction=0.3),
        early_stop=MeanChangeStop(tolerance=0.05),
    )
    td = pendulum_start_states(4)
    data, stats = p.plan_rollout(td, return_stats=True)
    ran = stats["iterations"][0].item()
    sizes = [max(int(40 * 1.5**-i), 8) + (2 if i else 0) for i in range(ran)]  # + 2 carried
    assert stats["model_steps"].tolist() == [sum(sizes) * H] * 4
    assert p.stepper.steps == 4 * (sum(sizes) + 1) * H  # and the plan's own rollout
    assert data["action"].abs().max() <= 2.0 and torch.isfinite(stats["plan_return"]).all()


def test_the_options_on_every_device(device):
    from tensordict import TensorDict

    env = ensemble_env(device, sample=True, hidden_features=16)
    config = DMDMPCPlannerConfig(
        shift={"name": "previous"},
        num_candidates=20,
        proposal={"name": "colored_noise", "beta": 2.0},
        iterations={
            "steps": 3,
            "population": {"rate": 2.0},
            "elite_carry": {"fraction": 0.5},
            "early_stop": {"tolerance": 1e-6},
        },
    )
    p = config.make(env, horizon=4, generator=generator(1, device))
    start = TensorDict({"observation": torch.randn(5, 3, device=device)}, [5], device=device)
    data, stats = p.plan_rollout(start, return_stats=True)
    assert data["action"].device == device and stats["model_steps"].device == device
    assert start["next", p.tensor_keys.carried_elites].device == device
    assert p(start)["action"].shape == (5, 1)
