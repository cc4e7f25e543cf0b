"""The planner's composition: objects own their knobs, state travels in the tensordict,
one config builds it, bad inputs get one clear error, and it runs on every device."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs import GymEnv, InitTracker, SerialEnv, TransformedEnv, check_env_specs

from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
from torchrl_demorl.objectives import SoftStateValue, make_sac_loss, make_sac_modules
from torchrl_demorl.planners import (
    ColoredNoiseProposal,
    DMDIterations,
    DMDMPCPlanner,
    DMDMPCPlannerConfig,
    EnsembleStepper,
    EnvStepper,
    GaussianProposal,
    PreviousMeanShift,
)
from torchrl_demorl.validation import NonFiniteError

from helpers import (
    CountingStepper,
    damping_policy,
    dmd_planner,
    ensemble_env,
    generator,
    pendulum_start_states,
)

PRESETS = "recipes/config/preset"


def preset_block(name):
    cfg = OmegaConf.load(f"{PRESETS}/{name}.yaml")
    for parent in [d for d in cfg.get("defaults", []) if d != "_self_"]:
        cfg = OmegaConf.merge(preset_block(parent), cfg)
    return cfg


# ---------------------------------------------------------------- stateless across calls
def test_one_planner_serves_interleaved_batches_as_separate_planners_do():
    """The previous mean travels with each tensordict: two envs can share one planner."""
    make = dict(
        env=PendulumDynamicsEnv(), horizon=6, alpha=1.0, shift="previous", num_candidates=32
    )
    shared = DMDMPCPlanner(**make)
    a, b = pendulum_start_states(2, seed=1), pendulum_start_states(3, seed=2)
    out = {}
    for round_, (name, td) in enumerate([("a1", a), ("b1", b), ("a2", a), ("b2", b)]):
        shared.proposal.generator = generator(round_)
        out[name] = shared(td)["action"]
        td.update(td.pop("next"))  # as step_mdp: the mean written under "next" to the root
    alone_a, alone_b = DMDMPCPlanner(**make), DMDMPCPlanner(**make)
    a, b = pendulum_start_states(2, seed=1), pendulum_start_states(3, seed=2)
    for round_, planner, td, name in [(0, alone_a, a, "a1"), (2, alone_a, a, "a2")]:
        planner.proposal.generator = generator(round_)
        assert torch.equal(planner(td)["action"], out[name])
        td.update(td.pop("next"))
    for round_, planner, td, name in [(1, alone_b, b, "b1"), (3, alone_b, b, "b2")]:
        planner.proposal.generator = generator(round_)
        assert torch.equal(planner(td)["action"], out[name])
        td.update(td.pop("next"))
    # and the carried mean matters: without it the second round is another plan
    fresh = DMDMPCPlanner(**make)
    fresh.proposal.generator = generator(2)
    assert not torch.equal(fresh(pendulum_start_states(2, seed=1))["action"], out["a2"])


class _RecordingShift(PreviousMeanShift):
    """Records, per round, whether a previous mean came in and which entries were reset."""

    def __init__(self):
        super().__init__()
        self.seen = []

    def prior(self, td, *, policy_actions, zeros):
        is_init = td.get(self.is_init_key, None)
        self.seen.append((td.get(self.mean_key, None) is not None, is_init))
        return super().prior(td, policy_actions=policy_actions, zeros=zeros)


def test_primer_carries_the_warm_start_through_a_collector_of_parallel_envs():
    shift = _RecordingShift()
    planner = DMDMPCPlanner(
        env=PendulumDynamicsEnv(), horizon=4, alpha=1.0, shift=shift, num_candidates=16
    )
    env = TransformedEnv(
        SerialEnv(2, lambda: GymEnv("Pendulum-v1")), planner.make_tensordict_primer()
    ).append_transform(InitTracker())
    check_env_specs(env)  # the carried mean is part of the env's specs
    collector = Collector(env, planner, frames_per_batch=8, total_frames=8, max_frames_per_traj=2)
    for batch in collector:
        assert batch["action"].shape == (2, 4, 1)  # [env, time]
    collector.shutdown()
    rounds = [(has, init) for has, init in shift.seen if init is not None and init.shape[0] == 2]
    assert rounds and all(has for has, _ in rounds)  # every round got the carried mean
    # episodes of 2 frames: resets flagged by "is_init" in the tensordict, every other round
    flags = [bool(init.all()) for _, init in rounds[-4:]]
    assert flags in ([True, False, True, False], [False, True, False, True])


# ---------------------------------------------------------------- one config
@pytest.mark.parametrize("preset", ["demorl", "mopac"])
def test_config_from_a_preset_block_builds_the_planner_of_those_values(preset):
    block = preset_block(preset).planner
    config = DMDMPCPlannerConfig.from_config(block, gamma=0.99)
    env = ensemble_env(sample=True, hidden_features=16)
    torch.manual_seed(1)
    actor, qvalue = make_sac_modules(3, env.action_spec, hidden_sizes=(16,))
    loss, _ = make_sac_loss(actor, qvalue)
    value = SoftStateValue.from_sac_loss(loss)
    planner = config.make(env, actor, value, horizon=3, generator=generator(3))
    assert planner.num_candidates == block.num_candidates and planner.alpha == block.alpha
    assert planner.stepper.scoring == block.stepper.scoring
    assert planner.shift.sample is block.shift.sample
    start = TensorDict({"observation": torch.randn(5, 3)}, [5])
    torch.manual_seed(0)
    env.world_model.generator.manual_seed(0)
    data = planner.plan_rollout(start)
    assert data.batch_size == (5, 3) and data["action"].abs().max() <= 2.0
    with pytest.raises(ValueError, match="unknown planner setting 'num_candidate'; valid settings"):
        DMDMPCPlannerConfig.from_config({**OmegaConf.to_container(block), "num_candidate": 3})


def test_config_equals_the_planner_built_by_hand():
    env = PendulumDynamicsEnv()
    config = DMDMPCPlannerConfig(
        alpha=0.5,
        num_candidates=24,
        iterations={"steps": 2},
        proposal={"name": "gaussian", "action_std": 0.7, "covariance_step": 0.2},
    )
    by_config = config.make(env, damping_policy(), horizon=5, generator=generator(4))
    by_hand = DMDMPCPlanner(
        env=env,
        policy=damping_policy(),
        horizon=5,
        alpha=0.5,
        num_candidates=24,
        iterations=DMDIterations(steps=2),
        proposal=GaussianProposal(action_std=0.7, covariance_step=0.2, generator=generator(4)),
    )
    td = pendulum_start_states(6)
    assert torch.equal(by_config.plan_rollout(td)["action"], by_hand.plan_rollout(td)["action"])


# ---------------------------------------------------------------- bad inputs (issue 21)
def test_a_policy_writing_another_key_gets_one_clear_error():
    act_policy = TensorDictModule(lambda o: o[..., :1], ["observation"], ["act"])
    planner = DMDMPCPlanner(env=PendulumDynamicsEnv(), policy=act_policy, horizon=3, alpha=0.5)
    with pytest.raises(KeyError, match=r"policy's output lacks 'action'.*set_keys\(action="):
        planner(pendulum_start_states(2))


def test_a_value_writing_another_key_gets_one_clear_error():
    value = TensorDictModule(lambda o: o[..., :1], ["observation"], ["v"])
    planner = dmd_planner(value=value)
    with pytest.raises(KeyError, match=r"value module's output lacks 'state_value'.*set_keys"):
        planner(pendulum_start_states(2))
    planner.set_keys(state_value="v")  # the fix the message names
    assert planner(pendulum_start_states(2))["action"].shape == (2, 1)


def test_numpy_integer_horizon_is_an_integer():
    planner = dmd_planner(horizon=np.int64(3))
    assert planner.horizon == 3 and type(planner.horizon) is int
    assert planner.plan_rollout(pendulum_start_states(2)).batch_size == (2, 3)
    with pytest.raises(ValueError, match="horizon must be an integer >= 1; got 2.5"):
        planner.horizon = 2.5


def test_a_non_finite_plan_raises_non_finite_error():
    nan_policy = TensorDictModule(
        lambda o: torch.full_like(o[..., :1], float("nan")), ["observation"], ["action"]
    )
    planner = dmd_planner(policy=nan_policy, shift="policy", alpha=0.0)
    with pytest.raises(NonFiniteError, match="non-finite action sequence"):
        planner(pendulum_start_states(2))


# ---------------------------------------------------------------- proposals
def test_colored_noise_with_beta_zero_is_the_gaussian_proposal():
    kwargs = dict(env=PendulumDynamicsEnv(), horizon=6, alpha=1.0, shift="zero", num_candidates=32)
    white = DMDMPCPlanner(
        proposal=GaussianProposal(action_std=1.0, generator=generator(2)), **kwargs
    )
    beta0 = DMDMPCPlanner(
        proposal=ColoredNoiseProposal(beta=0.0, action_std=1.0, generator=generator(2)), **kwargs
    )
    td = pendulum_start_states(4)
    assert torch.equal(white(td.clone())["action"], beta0(td.clone())["action"])


def test_colored_noise_is_correlated_along_the_horizon_with_unit_variance():
    eps = ColoredNoiseProposal(beta=2.0, generator=generator()).noise(
        (400, 8, 16, 1), like=torch.zeros(1)
    )
    lag1 = (eps[:, :, 1:] * eps[:, :, :-1]).mean() / eps.pow(2).mean()
    assert lag1 > 0.6  # white noise: ~0
    assert 0.8 < eps.var().item() < 1.6  # the colorednoise package's scale (DC term on top)
    white = GaussianProposal(generator=generator()).noise((400, 8, 16, 1), like=torch.zeros(1))
    assert abs(((white[:, :, 1:] * white[:, :, :-1]).mean() / white.pow(2).mean()).item()) < 0.05


# ---------------------------------------------------------------- devices
def test_planner_on_every_device(device):
    env = ensemble_env(device, sample=True, hidden_features=16)
    actor, qvalue = make_sac_modules(3, env.action_spec, hidden_sizes=(16,), device=device)
    loss, _ = make_sac_loss(actor, qvalue)
    planner = DMDMPCPlanner(
        env=env,
        policy=actor,
        value=SoftStateValue.from_sac_loss(loss),
        horizon=4,
        alpha=1.0,
        num_candidates=16,
        iterations=DMDIterations(steps=2),
        proposal=GaussianProposal(generator=generator(0, device)),
    )
    start = TensorDict({"observation": torch.randn(5, 3, device=device)}, [5], device=device)
    data, stats = planner.plan_rollout(start, return_stats=True)
    assert data.device == device and data["action"].device == device
    assert (stats["improvement"] >= 0).all()
    assert planner(start.clone())["action"].shape == (5, 1)


def test_env_stepper_on_every_device(device):
    """The adapter for any ModelBasedEnvBase: the ensemble env through env.step."""
    env = ensemble_env(device, hidden_features=16)
    planner = DMDMPCPlanner(
        env=env,
        policy=damping_policy(),
        horizon=3,
        alpha=1.0,
        num_candidates=8,
        stepper=EnvStepper(env),
        proposal=GaussianProposal(generator=generator(0, device)),
    )
    start = TensorDict({"observation": torch.randn(4, 3, device=device)}, [4], device=device)
    data = planner.plan_rollout(start)
    assert data["next", "observation"].device == device
    with pytest.raises(ValueError, match="stepper steps another env"):
        DMDMPCPlanner(
            env=env,
            horizon=3,
            alpha=1.0,
            shift="zero",
            stepper=EnsembleStepper(ensemble_env(device, sample=True, hidden_features=16)),
        )


class _DecayThenStop(GaussianProposal):
    """Issue 20's strategies as one small override each: population decay, early stop."""

    def __init__(self, *, decay, tolerance, **kwargs):
        super().__init__(**kwargs)
        self.decay, self.tolerance = decay, tolerance

    def sample(self, state, mean, m, iteration):
        return super().sample(state, mean, max(2, int(m * self.decay**iteration)), iteration)

    def converged(self, old_mean, new_mean):
        return bool((new_mean - old_mean).abs().max() < self.tolerance)


def _counted_round(proposal, optim_steps):
    env = PendulumDynamicsEnv()
    stepper = CountingStepper(env)
    planner = DMDMPCPlanner(
        env=env,
        horizon=5,
        alpha=1.0,
        shift="zero",
        num_candidates=40,
        iterations=DMDIterations(steps=optim_steps),
        proposal=proposal,
        stepper=stepper,
    )
    proposal.generator = generator(1)
    return planner(pendulum_start_states(3))["action"], stepper.steps


def test_a_proposal_can_shrink_the_population_or_stop_early():
    _, full = _counted_round(GaussianProposal(action_std=1.0), optim_steps=3)
    _, decayed = _counted_round(_DecayThenStop(decay=0.5, tolerance=0.0, action_std=1.0), 3)
    assert full == 3 * 3 * 40 * 5 and decayed == 3 * (40 + 20 + 10) * 5
    # a tolerance no step can beat: one iteration, the same plan as optim_steps=1
    stopped, steps = _counted_round(_DecayThenStop(decay=1.0, tolerance=1e9, action_std=1.0), 3)
    one, one_steps = _counted_round(GaussianProposal(action_std=1.0), optim_steps=1)
    assert steps == one_steps and torch.equal(stopped, one)
