"""Bad inputs to the library parts (issue 21): one clear error naming what is wrong, or the
right behaviour. Tiny models on CPU; each test takes well under a second."""

from __future__ import annotations

import math
import tempfile

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded, Unbounded

from torchrl_demorl.collectors import (
    EliteMean,
    IndependentElite,
    ModelRolloutCollector,
    Pessimistic,
    PlanAndPolicyActions,
    PolicyActionsAtPlannedStates,
    PolicyNoiseActions,
    TwoPolicyActions,
    make_labels,
    make_stored_actions,
)
from torchrl_demorl.data import (
    MixedReplayBuffer,
    imagined_capacity,
    make_transition_buffer,
    random_transitions,
)
from torchrl_demorl.data.persistent import (
    DiskTransitionLog,
    DiskTransitionReader,
    TransitionsLostError,
)
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.evaluation import SimulatorReplay, gain_summary
from torchrl_demorl.evaluation.data_quality import (
    critic_overestimation,
    label_errors,
    newest_transitions,
    pool_statistics,
    reuse_statistics,
    state_shift,
)
from torchrl_demorl.model_based import ModelBasedImagination
from torchrl_demorl.models import (
    ProbabilisticEnsemble,
    WorldModel,
    WorldModelTrainer,
    get_termination_fn,
)
from torchrl_demorl.models.normalizer import Normalizer
from torchrl_demorl.objectives import (
    PlannedActionConstraint,
    SACUpdate,
    make_sac_loss,
    make_sac_modules,
    make_sac_optimizers,
)
from torchrl_demorl.objectives.value import SoftStateValue
from torchrl_demorl.planners import (
    CEMEliteUtility,
    DMDMPCPlannerConfig,
    MPPIUtility,
)
from torchrl_demorl.planners.budget import EliteCarryOver, MeanChangeStop, PopulationDecay
from torchrl_demorl.planners.proposals import ColoredNoiseProposal, GaussianProposal
from torchrl_demorl.planners.shifts import PolicyShift
from torchrl_demorl.robots.leg2r import Leg2REnv
from torchrl_demorl.robots.quadruped import QuadrupedTGEnv
from torchrl_demorl.schedules import TruncatedLinearSchedule
from torchrl_demorl.validation import NonFiniteError

from helpers import dmd_planner, fake_transitions, transition_buffer

NAN, INF = math.nan, math.inf
ACTION_SPEC = Bounded(-1.0, 1.0, shape=(1,))


def _ensemble(**kwargs) -> ProbabilisticEnsemble:
    kwargs = {"num_members": 3, "num_elites": 2, "hidden_features": 8, **kwargs}
    return ProbabilisticEnsemble(4, 4, **kwargs)


def _world_model(**kwargs) -> WorldModel:
    return WorldModel(_ensemble(), observation_dim=3, action_dim=1, **kwargs)


def _env(world_model: WorldModel | None = None) -> EnsembleModelEnv:
    return EnsembleModelEnv(world_model or _world_model(), action_spec=ACTION_SPEC)


def _policy(out_key: str = "action", scale: float = 1.0) -> TensorDictModule:
    return TensorDictModule(
        lambda o: scale * o[..., :1].tanh(), in_keys=["observation"], out_keys=[out_key]
    )


def _inputs(n: int = 4, **values) -> TensorDict:
    td = TensorDict({"observation": torch.randn(n, 3), "action": torch.zeros(n, 1)}, [n])
    for key, value in values.items():
        td.set(key, value)
    return td


# -- 1. WorldModel refuses non-finite inputs, naming the key ---------------------------------
@pytest.mark.parametrize("key", ["observation", "action"])
@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_world_model_refuses_non_finite_inputs_naming_the_key(key, bad):
    td = _inputs()
    td[key][1, 0] = bad
    with pytest.raises(NonFiniteError, match=rf"WorldModel inputs: {key} "):
        _world_model()(td)


def test_world_model_names_a_renamed_key():
    wm = _world_model().set_keys(observation="state")
    td = TensorDict({"state": torch.full((2, 3), NAN), "action": torch.zeros(2, 1)}, [2])
    with pytest.raises(NonFiniteError, match="state"):
        wm(td)


def test_world_model_finite_inputs_still_predict():
    td = _world_model()(_inputs(5))
    assert bool(torch.isfinite(td["next", "observation"]).all())


# -- 2. the rollout collector refuses NaN start states and never yields non-finite data ----
def test_collector_refuses_non_finite_start_states():
    data = fake_transitions(16)
    data["observation"][::2] = NAN
    collector = ModelRolloutCollector(
        _env(), transition_buffer(data), policy=_policy(), num_start_states=16, horizon=3
    )
    torch.manual_seed(0)
    with pytest.raises(NonFiniteError, match="start states sampled from the real buffer"):
        collector.next_batch()


def test_model_env_reset_refuses_non_finite_start_states():
    with pytest.raises(NonFiniteError, match="observation"):
        _env().reset(TensorDict({"observation": torch.full((2, 3), INF)}, [2]))
    with pytest.raises(NonFiniteError, match="start states"):
        _env().set_start_states(torch.full((2, 3), NAN))


def test_a_diverging_model_writes_nothing_to_d_mpc():
    wm = _world_model()
    env = _env(wm)
    collector = ModelRolloutCollector(
        env,
        transition_buffer(fake_transitions(64)),
        policy=_policy(),
        horizon=2,
        num_start_states=8,
    )
    mb = ModelBasedImagination(
        WorldModelTrainer(wm, max_epochs=1, min_steps_per_epoch=1), collector
    )
    mb.fit()
    with torch.no_grad():
        wm.ensemble.biases[-1].fill_(INF)  # finite start states, infinite predictions
    with pytest.raises(NonFiniteError, match="imagined transitions"):
        mb.imagine(epoch=0)
    assert len(mb.d_mpc) == 0


def test_collector_yields_only_finite_transitions():
    collector = ModelRolloutCollector(
        _env(),
        transition_buffer(fake_transitions(32)),
        policy=_policy(),
        num_start_states=16,
        horizon=3,
    )
    batch = collector.next_batch()
    assert all(
        bool(torch.isfinite(v).all()) for v in batch.values(True, True) if v.is_floating_point()
    )


# -- 3. utilities: +inf shares the weight, -inf gets none, NaN / all -inf refused ----------
UTILITIES = [
    MPPIUtility(temperature=1.0),
    CEMEliteUtility(elite_fraction=0.5),
    CEMEliteUtility(elite_fraction=0.5, weighting="uniform"),
]


@pytest.mark.parametrize("utility", UTILITIES, ids=repr)
def test_utility_plus_inf_returns_share_the_weight(utility):
    weights = utility(torch.tensor([[0.0, INF, 1.0, INF], [0.0, INF, 1.0, 2.0]]))
    expected = torch.tensor([[0.0, 0.5, 0.0, 0.5], [0.0, 1.0, 0.0, 0.0]])
    if getattr(utility, "weighting", None) == "uniform":  # elites share equally, whatever R
        expected[1] = torch.tensor([0.0, 0.5, 0.0, 0.5])
    torch.testing.assert_close(weights, expected)


@pytest.mark.parametrize("utility", UTILITIES, ids=repr)
def test_utility_minus_inf_returns_get_no_weight(utility):
    returns = torch.tensor([[0.0, -INF, 1.0, -INF], [-INF, -INF, -INF, 3.0]])
    weights = utility(returns)
    assert bool(torch.isfinite(weights).all())
    assert bool((weights[returns == -INF] == 0).all())
    torch.testing.assert_close(weights.sum(-1), torch.ones(2))
    assert float(weights[1, 3]) == 1.0


@pytest.mark.parametrize("utility", UTILITIES, ids=repr)
@pytest.mark.parametrize(
    "returns, match",
    [
        ([[0.0, 1.0], [-INF, -INF]], "0 hold a NaN return and 1 only -inf"),
        ([[0.0, NAN], [0.0, 1.0]], "1 hold a NaN return"),
    ],
)
def test_utility_refuses_nan_or_all_minus_inf_returns(utility, returns, match):
    with pytest.raises(NonFiniteError, match=match):
        utility(torch.tensor(returns))


# -- 4. MixedReplayBuffer: a ratio that rounds to no real (or imagined) row is refused -----
def _mixed(real_ratio: float, batch_size: int = 8) -> MixedReplayBuffer:
    real, imagined = fake_transitions(50), fake_transitions(50)
    real["observation"][:] = 1.0
    imagined["observation"][:] = 0.0
    return MixedReplayBuffer(
        transition_buffer(real),
        transition_buffer(imagined),
        real_ratio=real_ratio,
        batch_size=batch_size,
    )


@pytest.mark.parametrize(
    "real_ratio, batch_size, match",
    [
        (0.05, 8, r"0.4 real rows, which rounds to no real row .* batch_size >= 11"),
        (0.95, 8, r"rounds to no imagined row .* batch_size >= 11"),
    ],
)
def test_mixed_buffer_refuses_a_ratio_that_rounds_to_one_buffer_alone(
    real_ratio, batch_size, match
):
    with pytest.raises(ValueError, match=match):
        _mixed(real_ratio, batch_size)
    mixed = _mixed(0.5, batch_size)
    with pytest.raises(ValueError, match=match):  # a schedule's later value too
        mixed.real_ratio = real_ratio


def test_mixed_buffer_real_count_is_the_rounded_share_in_every_batch():
    mixed = _mixed(0.05, batch_size=20)  # one real row of 20
    counts = {int(mixed.sample()["observation"][:, 0].sum()) for _ in range(200)}
    assert counts == {1}
    assert {_mixed(0.25).split() for _ in range(20)} == {(2, 6)}
    assert _mixed(0.0).split() == (0, 8) and _mixed(1.0).split() == (8, 0)


# -- 5. obscure errors made clear ----------------------------------------------------------
def test_model_env_step_without_action_names_it():
    env = _env()
    td = env.reset(TensorDict({"observation": torch.randn(2, 3)}, [2]))
    with pytest.raises(KeyError, match="lacks 'action'"):
        env.step(td)


def test_trainer_refuses_a_reward_per_transition_of_two_values():
    trainer = WorldModelTrainer(_world_model(), max_epochs=1)
    with pytest.raises(ValueError, match=r"'reward'\) has shape \[20, 2\].*\[20\] or \[20, 1\]"):
        trainer.fit(fake_transitions(20, reward_shape=(2,)))


def test_mixed_buffer_refuses_buffers_with_different_reward_shapes():
    real = transition_buffer(fake_transitions(10))
    imagined = transition_buffer(fake_transitions(10, reward_shape=(2,)))
    mixed = MixedReplayBuffer(real, imagined, real_ratio=0.5, batch_size=4)
    with pytest.raises(ValueError, match=r"'reward'\) differs between the real buffer"):
        mixed.sample()


def test_numpy_integers_are_integers():
    env = _env()
    real = transition_buffer(fake_transitions(20))
    collector = ModelRolloutCollector(
        env, real, policy=_policy(), horizon=np.int64(3), num_start_states=np.int64(4)
    )
    assert collector.horizon == 3 and collector.next_batch().batch_size.numel() <= 12
    trainer = WorldModelTrainer(env.world_model, batch_size=np.int64(8), max_epochs=1)
    mb = ModelBasedImagination(trainer, collector, last_epoch=np.int64(5))
    assert mb.horizon == 3 and mb.capacity == 4 * 3
    assert TruncatedLinearSchedule.from_spec(np.int32(5), integer=True)(0) == 5
    assert TruncatedLinearSchedule(np.int64(0), 10, 1, np.int64(5), integer=True)(10) == 5


def test_trainer_fits_from_three_transitions_as_it_says():
    trainer = WorldModelTrainer(_world_model(), max_epochs=1, min_steps_per_epoch=1)
    assert trainer.fit(fake_transitions(3))["num_transitions"] == 3
    with pytest.raises(ValueError, match="need at least 3 transitions"):
        trainer.fit(fake_transitions(2))


def test_collector_refuses_a_policy_that_writes_another_key():
    with pytest.raises(KeyError, match=r"writes \['act'\].*'action'"):
        ModelRolloutCollector(_env(), transition_buffer(fake_transitions(8)), policy=_policy("act"))


# -- 6. what else was tried (item 3 of the issue): one clear error each ---------------------
def _sac():
    actor, qvalue = make_sac_modules(3, ACTION_SPEC, hidden_sizes=(8,))
    return actor, qvalue


def _sac_batch(**values) -> TensorDict:
    td = fake_transitions(8)
    for key, value in values.items():
        td.set(tuple(key.split(".")) if "." in key else key, value)
    return td


def _loss(batch):
    return make_sac_loss(*_sac())[0](batch)


def _fit(data):
    return WorldModelTrainer(_world_model(), max_epochs=1, min_steps_per_epoch=1).fit(data)


BAD_INPUTS = {
    # ProbabilisticEnsemble
    "ensemble in_features=2.5": (
        lambda: ProbabilisticEnsemble(2.5, 4),
        "in_features must be an integer",
    ),
    "ensemble in_features=True": (
        lambda: ProbabilisticEnsemble(True, 4),
        "in_features must be an integer",
    ),
    "ensemble num_elites=2.0": (lambda: _ensemble(num_elites=2.0), "num_elites must be an integer"),
    "ensemble negative weight decay": (
        lambda: _ensemble(weight_decays=[-1.0] * 5),
        r"weight_decays\[0\] must lie in \[0, inf\]",
    ),
    "ensemble integer dtype": (lambda: _ensemble(dtype=torch.int64), "floating-point torch.dtype"),
    "ensemble float elites": (lambda: _ensemble().set_elites([0.5, 1.2]), "must be integers"),
    "ensemble loss target shape": (
        lambda: _ensemble().loss(torch.randn(5, 4), torch.randn(5, 3)),
        r"target must be \[K, N, 4\]",
    ),
    # Normalizer
    "normalizer num_features='3'": (lambda: Normalizer("3"), "num_features must be an integer"),
    "normalizer negative min_std": (lambda: Normalizer(2, min_std=-1.0), "min_std must lie in"),
    "normalizer fit on NaN": (
        lambda: Normalizer(2).fit(torch.tensor([[0.0, NAN], [1.0, 2.0]])),
        "non-finite values in the data given to Normalizer.fit",
    ),
    "normalizer fit on a list": (lambda: Normalizer(2).fit([[0.0, 1.0]]), "expects a tensor"),
    # termination rules
    "termination rule on numpy arrays": (
        lambda: get_termination_fn("Hopper-v5")(
            np.zeros((2, 11)), np.zeros((2, 3)), np.zeros((2, 11))
        ),
        "expects torch tensors",
    ),
    "termination fn of the wrong shape": (
        lambda: _world_model(
            termination_fn=lambda o, a, n: torch.zeros(n.shape[0], dtype=torch.bool)
        )(_inputs()),
        r"must return \[..., 1\]",
    ),
    # WorldModel
    "world model observation_dim='3'": (
        lambda: WorldModel(_ensemble(), observation_dim="3", action_dim=1),
        "observation_dim must be an integer",
    ),
    "world model member=1.5": (
        lambda: _world_model(propagation="member", member=1.5),
        "needs an integer member in",
    ),
    "world model member=True": (
        lambda: _world_model(propagation="member", member=True),
        "needs an integer member in",
    ),
    "world model sample='no'": (lambda: _world_model(sample="no"), "sample must be True or False"),
    "world model generator=3": (lambda: _world_model(generator=3), "torch.Generator"),
    "world model of a Linear": (
        lambda: WorldModel(torch.nn.Linear(4, 4), observation_dim=3, action_dim=1),
        "must be a ProbabilisticEnsemble",
    ),
    "world model member slot out of range": (
        lambda: _world_model()(_inputs(model_member=torch.tensor([0, 1, 5, 0]))),
        r"outside \[0, 2\)",
    ),
    "world model float member slots": (
        lambda: _world_model()(_inputs(model_member=torch.zeros(4))),
        "integer elite slots",
    ),
    "world model noise of the wrong shape": (
        lambda: _world_model().predict(
            torch.randn(4, 3), torch.randn(4, 1), noise=torch.zeros(4, 2)
        ),
        r"noise must be \[..., 4\]",
    ),
    # WorldModelTrainer
    "trainer lr=True": (lambda: WorldModelTrainer(_world_model(), lr=True), "lr must be"),
    "trainer holdout_ratio='0.2'": (
        lambda: WorldModelTrainer(_world_model(), holdout_ratio="0.2"),
        r"holdout_ratio must be in \(0, 1\)",
    ),
    "trainer max_epochs=True": (
        lambda: WorldModelTrainer(_world_model(), max_epochs=True),
        "max_epochs must be an integer",
    ),
    "trainer max_holdout=0": (
        lambda: WorldModelTrainer(_world_model(), max_holdout=0),
        "max_holdout must be an integer >= 1",
    ),
    "trainer elite MSE on 0 rows": (
        lambda: WorldModelTrainer(_world_model()).elite_mean_mse(fake_transitions(0)),
        r"0 rows",
    ),
    "trainer state without keys": (
        lambda: WorldModelTrainer(_world_model()).load_state_dict({}),
        "needs 'optimizer' and 'total_epochs'",
    ),
    "trainer observation of the wrong size": (
        lambda: _fit(_sac_batch(observation=torch.randn(8, 4))),
        r"'observation' has shape \[8, 4\]",
    ),
    # EnsembleModelEnv
    "model env action_spec=None": (
        lambda: EnsembleModelEnv(_world_model(), action_spec=None),
        "action_spec must be a torchrl spec",
    ),
    "model env of a Linear": (
        lambda: EnsembleModelEnv(torch.nn.Linear(2, 2), action_spec=ACTION_SPEC),
        "world_model must be a WorldModel",
    ),
    # ModelRolloutCollector / ModelBasedImagination
    "collector over a tensordict": (
        lambda: ModelRolloutCollector(_env(), fake_transitions(5), policy=_policy()),
        "real_buffer must be a torchrl ReplayBuffer",
    ),
    "collector total_batches=1.5": (
        lambda: ModelRolloutCollector(_env(), None, policy=_policy(), total_batches=1.5),
        "total_batches must be an integer",
    ),
    "collector horizon=2.5": (
        lambda: ModelRolloutCollector(_env(), None, policy=_policy(), horizon=2.5),
        "must be a whole number",
    ),
    "collector epoch '3'": (
        lambda: ModelRolloutCollector(_env(), None, policy=_policy()).set_epoch("3"),
        "evaluated at a number",
    ),
    "collector policy outside the action spec": (
        lambda: ModelRolloutCollector(
            _env(),
            transition_buffer(fake_transitions(8)),
            policy=_policy(scale=5.0),
            num_start_states=8,
        ).next_batch(),
        r"outside the model env's action spec \[-1, 1\]",
    ),
    "collector buffer without observation": (
        lambda: ModelRolloutCollector(
            _env(), transition_buffer(TensorDict({"obs": torch.zeros(5, 3)}, [5])), policy=_policy()
        ).next_batch(),
        "lacks 'observation'",
    ),
    "imagination retain_epochs=1.5": (
        lambda: _imagination(retain_epochs=1.5),
        "retain_epochs must be an integer",
    ),
    "imagination reinitialize='no'": (
        lambda: _imagination(reinitialize="no"),
        "reinitialize must be True or False",
    ),
    "imagination of a world model, not a trainer": (
        lambda: ModelBasedImagination(_world_model(), _collector()),
        "trainer must be a WorldModelTrainer",
    ),
    "imagination of a model env, not a collector": (
        lambda: ModelBasedImagination(WorldModelTrainer(_world_model()), _env()),
        "collector must be a ModelRolloutCollector",
    ),
    # MixedReplayBuffer / make_transition_buffer
    "mixed real_ratio=True": (lambda: _mixed(True), "real_ratio must lie in"),
    "mixed over a tensordict": (
        lambda: MixedReplayBuffer(fake_transitions(4), None, real_ratio=0.5, batch_size=4),
        "real must be a torchrl ReplayBuffer",
    ),
    "mixed float64 imagined data": (
        lambda: MixedReplayBuffer(
            transition_buffer(fake_transitions(8)),
            transition_buffer(fake_transitions(8, dtype=torch.float64)),
            real_ratio=0.5,
            batch_size=4,
        ).sample(),
        "'observation' differs between",
    ),
    "mixed both empty": (
        lambda: MixedReplayBuffer(
            make_transition_buffer(4), make_transition_buffer(4), real_ratio=0.5, batch_size=4
        ).sample(),
        "both replay buffers are empty",
    ),
    "transition buffer capacity 2.5": (lambda: make_transition_buffer(2.5), "capacity must be"),
    "transition buffer batch_size 0": (
        lambda: make_transition_buffer(4, batch_size=0),
        "batch_size must be an integer >= 1",
    ),
    # TruncatedLinearSchedule
    "schedule of a string": (
        lambda: TruncatedLinearSchedule.from_spec("5"),
        "a schedule is a number",
    ),
    "schedule of NaN": (
        lambda: TruncatedLinearSchedule(0, 1, NAN, 1),
        "y_a must be a finite number",
    ),
    "schedule integer='yes'": (
        lambda: TruncatedLinearSchedule(0, 1, 1, 2, integer="yes"),
        "integer must be True or False",
    ),
    # utilities
    "MPPI temperature '1'": (lambda: MPPIUtility(temperature="1"), "temperature must be > 0"),
    "CEM elite_fraction=True": (
        lambda: CEMEliteUtility(elite_fraction=True),
        r"elite_fraction must lie in \(0, 1\]",
    ),
    "utility on no candidates": (
        lambda: MPPIUtility(temperature=1.0)(torch.zeros(3, 0)),
        "M >= 1 candidates",
    ),
    # SAC
    "sac modules observation_dim=2.5": (
        lambda: make_sac_modules(2.5, ACTION_SPEC),
        "observation_dim must be an integer",
    ),
    "sac modules unbounded actions": (
        lambda: make_sac_modules(3, Unbounded(shape=(1,))),
        "must be a Bounded spec",
    ),
    "sac loss gamma=1.5": (
        lambda: make_sac_loss(*_sac(), gamma=1.5),
        r"gamma must lie in \(0, 1\]",
    ),
    "sac loss alpha_init=0": (
        lambda: make_sac_loss(*_sac(), alpha_init=0.0),
        "alpha_init must be > 0",
    ),
    "sac loss target_entropy='x'": (
        lambda: make_sac_loss(*_sac(), target_entropy="x"),
        "target_entropy must be a number or 'auto'",
    ),
    "sac batch without reward": (
        lambda: _loss(_sac_batch().exclude(("next", "reward"))),
        r"lacks \('next', 'reward'\)",
    ),
    "sac batch reward [N]": (
        lambda: _loss(_sac_batch(**{"next.reward": torch.randn(8)})),
        r"must be \[8, 1\]",
    ),
    "sac batch float terminated": (
        lambda: _loss(_sac_batch(**{"next.terminated": torch.zeros(8, 1)})),
        "must be bool",
    ),
    "sac batch of 0 rows": (lambda: _loss(fake_transitions(0)), "empty"),
    "sac batch float64": (
        lambda: _loss(fake_transitions(8, dtype=torch.float64)),
        "float64, the networks are torch.float32",
    ),
    "sac batch observation of the wrong size": (
        lambda: _loss(_sac_batch(observation=torch.randn(8, 4))),
        "the critics read 4 features",
    ),
    # SoftStateValue
    "soft value num_samples=True": (
        lambda: SoftStateValue.from_sac_loss(make_sac_loss(*_sac())[0], num_samples=True),
        "num_samples must be an integer",
    ),
    "soft value without observation": (
        lambda: SoftStateValue.from_sac_loss(make_sac_loss(*_sac())[0])(
            TensorDict({"obs": torch.zeros(2, 3)}, [2])
        ),
        "lacks 'observation'",
    ),
    "soft value of an int": (lambda: SoftStateValue.from_sac_loss(3), "needs a torchrl SACLoss"),
}


@pytest.mark.parametrize("name", list(BAD_INPUTS))
def test_bad_input_gets_one_clear_error(name):
    make, match = BAD_INPUTS[name]
    with pytest.raises((ValueError, TypeError, KeyError, RuntimeError), match=match):
        make()


@pytest.fixture(scope="module")
def pendulum_replay():
    pytest.importorskip("gymnasium")
    return SimulatorReplay("Pendulum-v1")


def _zero(n: int = 1, size: int = 1):
    return lambda obs, h: torch.zeros(n, size)


@pytest.mark.parametrize(
    "observations, action_fn, horizon, match",
    [
        (torch.zeros(1, 3), _zero(), 0, "horizon must be an integer >= 1"),
        (torch.zeros(1, 5), _zero(), 2, r"observations must be \[N, 3\]"),
        (torch.zeros(0, 3), _zero(0), 2, r"observations must be \[N, 3\] with N >= 1"),
        (torch.full((1, 3), NAN), _zero(), 2, "start observations"),
        (torch.tensor([[1.0, 0.0, 0.0]]), _zero(1, 3), 2, r"action_fn must return \[N, 1\]"),
        (torch.tensor([[1.0, 0.0, 0.0]]), lambda o, h: torch.full((1, 1), NAN), 2, "actions"),
    ],
)
def test_simulator_replay_bad_inputs(pendulum_replay, observations, action_fn, horizon, match):
    with pytest.raises(ValueError, match=match):
        pendulum_replay.returns(observations, action_fn, horizon=horizon)


def _labelled(**values) -> TensorDict:
    obs = torch.tensor([[1.0, 0.0, 0.0]] * 2)
    td = TensorDict(
        {
            "observation": obs,
            "action": torch.zeros(2, 1),
            "next": {"reward": torch.zeros(2, 1), "observation": obs},
        },
        [2],
    )
    for key, value in values.items():
        td.set(("next", key), value)
    return td


@pytest.mark.parametrize(
    "transitions, replay, error, match",
    [
        (_labelled(), None, TypeError, "needs a SimulatorReplay of the real task"),
        ({"observation": 1}, "replay", TypeError, "takes a tensordict of transitions, got dict"),
        # each failed deep in a reshape or a broadcast (or, a float terminated, silently)
        (
            _labelled(reward=torch.zeros(2, 2)),
            "replay",
            ValueError,
            r"'next.reward' must be \[2, 1\] or \[2\], got torch.float32 \[2, 2\]",
        ),
        (
            _labelled(observation=torch.zeros(2, 4)),
            "replay",
            ValueError,
            r"'next.observation' must be \[2, 3\] \(the observation's size\)",
        ),
        (
            _labelled(terminated=torch.full((2, 1), 0.3)),
            "replay",
            ValueError,
            r"'next.terminated' must be bool \[2, 1\] or \[2\], got torch.float32",
        ),
    ],
)
def test_label_errors_bad_inputs(pendulum_replay, transitions, replay, error, match):
    with pytest.raises(error, match=match):
        label_errors(transitions, pendulum_replay if replay == "replay" else replay)


# -- what the fixes made work ------------------------------------------------------------------
def test_float64_ensemble_fits_and_predicts():
    wm = WorldModel(_ensemble(dtype=torch.float64), observation_dim=3, action_dim=1)
    WorldModelTrainer(wm, max_epochs=1, min_steps_per_epoch=1).fit(fake_transitions(20))
    assert wm(_inputs())["next", "observation"].dtype == torch.float64


def test_world_model_predicts_zero_rows():
    assert _world_model()(_inputs(0))["next", "observation"].shape == (0, 3)


def test_soft_value_averages_several_samples_on_the_fused_loss():
    loss = make_sac_loss(*_sac())[0]
    td = TensorDict({"observation": torch.randn(4, 3)}, [4])
    assert SoftStateValue.from_sac_loss(loss, num_samples=3)(td)["state_value"].shape == (4, 1)


def test_soft_value_names_an_observation_of_the_wrong_size():
    value = SoftStateValue.from_sac_loss(make_sac_loss(*_sac())[0])
    with pytest.raises(ValueError, match=r"expects 'observation' \[..., 3\], got \(4, 5\)"):
        value(TensorDict({"observation": torch.randn(4, 5)}, [4]))


# -- 7. the parts added since (issue 21 item 3, second round): stored data, the SAC constraint,
# the mixed buffer's mark, the soft value, the iteration budget, the collector interface, the
# data-quality measures. Each was silent (accepted and wrong) or obscure (a deep error). ------
def _stored_batch(n: int = 6, **values) -> TensorDict:
    td = fake_transitions(n)
    td.set("model_member", torch.arange(n) % 2)
    for key, value in values.items():
        td.set(tuple(key.split(".")) if "." in key else key, value)
    return td


def _collector(**kwargs) -> ModelRolloutCollector:
    kwargs = {"policy": _policy(), "num_start_states": 4, "horizon": 2, **kwargs}
    return ModelRolloutCollector(_env(), transition_buffer(fake_transitions(8)), **kwargs)


def _loss_only():
    return make_sac_loss(*_sac())[0]


def _update(constraint) -> SACUpdate:
    loss, target = make_sac_loss(*_sac())
    return SACUpdate(loss, target, make_sac_optimizers(loss), constraint=constraint)


def _imagination(collector_kwargs: dict | None = None, **kwargs) -> ModelBasedImagination:
    """The component over a collector (``collector_kwargs``) on its trainer's world model."""
    world_model = _world_model()
    collector = ModelRolloutCollector(
        _env(world_model),
        transition_buffer(fake_transitions(8)),
        policy=_policy(),
        **(collector_kwargs or {}),
    )
    return ModelBasedImagination(WorldModelTrainer(world_model), collector, **kwargs)


def _leg2r():
    env = Leg2REnv()
    env.reset(seed=0)
    return env


def _tmp_dir() -> str:
    return tempfile.mkdtemp(prefix="bad_inputs_")


def _plan(observation: torch.Tensor):
    return dmd_planner().planning(TensorDict({"observation": observation}, observation.shape[:-1]))


def _sac_update(**kwargs) -> SACUpdate:
    loss, target = make_sac_loss(*_sac())
    kwargs = {"target_updater": target, "optimizers": make_sac_optimizers(loss), **kwargs}
    return SACUpdate(loss, **kwargs)


def _mixed_marked(**kwargs) -> MixedReplayBuffer:
    real, imagined = transition_buffer(fake_transitions(8)), transition_buffer(fake_transitions(8))
    return MixedReplayBuffer(real, imagined, real_ratio=0.5, batch_size=4, **kwargs)


RECENT_BAD_INPUTS = {
    # the iteration budget and colored noise, called directly
    "population decay at iteration -1 (silent: N)": (
        lambda: PopulationDecay(rate=2.0).size(100, -1, num_elites=10),
        ValueError,
        r"iteration must be >= 0 \(0: the first\); got -1",
    ),
    "mean-change stop of two shapes (obscure broadcast error)": (
        lambda: MeanChangeStop(tolerance=0.1)(torch.zeros(2, 3, 1), torch.zeros(3, 3, 1)),
        ValueError,
        r"two means of one shape \[N, H, \*A\]; got \(2, 3, 1\) and \(3, 3, 1\)",
    ),
    "colored noise without a horizon axis (obscure unpacking error)": (
        lambda: ColoredNoiseProposal(beta=2.0, action_std=1.0).noise((2, 3), like=torch.zeros(1)),
        ValueError,
        r"needs shape \(N, M, H, \*A\) with a horizon axis; got \(2, 3\)",
    ),
    # ModelBasedImagination: store_steps beyond the run's horizons (silent: stored every step)
    "imagination store_steps above every horizon (silent: all stored)": (
        lambda: _imagination({"horizon": [0, 4, 1, 3], "store_steps": 5}),
        ValueError,
        r"store_steps=5 is more than every horizon of the run \(at most 3",
    ),
    # stored_data: labels and actions
    "pessimistic penalty inf (silent: -inf/NaN labels)": (
        lambda: Pessimistic(penalty=INF),
        ValueError,
        r"penalty must lie in \[0.0, inf\); got inf",
    ),
    "make_labels penalty ignored unless pessimistic (silent)": (
        lambda: make_labels("elite_mean", penalty=-1.0),
        ValueError,
        r"penalty must lie in \[0.0, inf\); got -1.0",
    ),
    "policy noise of an int (obscure, at the first batch)": (
        lambda: PolicyNoiseActions(policy=3),
        TypeError,
        "the policy of PolicyNoiseActions must be a tensordict module",
    ),
    "independent elite slot outside the elites (silent: wrapped)": (
        lambda: IndependentElite().relabel(
            _env(), _stored_batch(model_member=torch.tensor([0, 1, 5, 0, 1, 0]))
        ),
        ValueError,
        r"'model_member' holds elite slots outside \[0, 2\)",
    ),
    "independent elite float slots (silent: truncated)": (
        lambda: IndependentElite().relabel(_env(), _stored_batch(model_member=torch.zeros(6))),
        ValueError,
        "'model_member' must hold integer elite slots",
    ),
    "elite mean batch without observation (obscure AttributeError)": (
        lambda: EliteMean().relabel(_env(), _stored_batch().exclude("observation")),
        KeyError,
        r"the batch relabelled by EliteMean\(\) lacks 'observation'",
    ),
    "elite mean on no model env (obscure AttributeError)": (
        lambda: EliteMean().relabel(None, _stored_batch()),
        ValueError,
        "needs an EnsembleModelEnv",
    ),
    "elite mean of NaN states (silent: NaN labels)": (
        lambda: EliteMean().relabel(_env(), _stored_batch(observation=torch.full((6, 3), NAN))),
        NonFiniteError,
        r"inputs of predict_elites: observation \(18 NaN",
    ),
    "predict_elites of inf actions (silent: NaN)": (
        lambda: _world_model().predict_elites(torch.zeros(2, 3), torch.full((2, 1), INF)),
        NonFiniteError,
        r"inputs of predict_elites: action \(0 NaN, 2 inf of 2\)",
    ),
    "predict_elites of lists (obscure AttributeError)": (
        lambda: _world_model().predict_elites([[0.0, 0.0, 0.0]], [[0.0]]),
        TypeError,
        "WorldModel expects observation and action tensors, got list and list",
    ),
    # ModelRolloutCollector as a TorchRL collector, ModelBasedImagination's state
    "collector state {} (obscure KeyError 'epoch')": (
        lambda: _collector().load_state_dict({}),
        KeyError,
        r"needs 'epoch' and 'batches' \(what state_dict\(\) returns\); missing",
    ),
    "collector state of a trainer (obscure KeyError 'epoch')": (
        lambda: _collector().load_state_dict(WorldModelTrainer(_world_model()).state_dict()),
        KeyError,
        r"it has: \['optimizer', 'total_epochs'\]",
    ),
    "collector state epoch 'x' (obscure int() error)": (
        lambda: _collector().load_state_dict({"epoch": "x", "batches": 0}),
        ValueError,
        "the state's epoch must be an integer >= 0; got 'x'",
    ),
    "collector state batches -5 (silent)": (
        lambda: _collector().load_state_dict({"epoch": 0, "batches": -5}),
        ValueError,
        "the state's batches must be an integer >= 0; got -5",
    ),
    "collector state None (obscure TypeError)": (
        lambda: _collector().load_state_dict(None),
        TypeError,
        "needs the mapping state_dict\\(\\) returned, got NoneType",
    ),
    "collector seed 1.5 (obscure numpy SeedSequence error)": (
        lambda: _collector().set_seed(1.5),
        ValueError,
        "seed must be an integer >= 0; got 1.5",
    ),
    "collector weights of an int (obscure AttributeError)": (
        lambda: _collector().update_policy_weights_(3),
        TypeError,
        "update_policy_weights_ takes a module, a TensorDict or a dict",
    ),
    "collector weights of another module (tensordict KeyError)": (
        lambda: _collector(policy=_sac()[0]).update_policy_weights_(_sac()[1]),
        ValueError,
        r"the weights given do not match the policy's \(ProbabilisticActor\) parameters",
    ),
    "collector NaN weights (silent)": (
        lambda: _collector(policy=_sac()[0]).update_policy_weights_(
            TensorDict.from_module(_sac()[0]).apply(lambda x: torch.full_like(x, NAN))
        ),
        NonFiniteError,
        "non-finite values in the weights given to update_policy_weights_",
    ),
    "imagination state {} (obscure KeyError 'world_model')": (
        lambda: _imagination().load_state_dict({"epoch": 0}),
        KeyError,
        "needs 'world_model', 'trainer' and 'd_mpc'",
    ),
    "stored actions 'plan' ignored a bad policy (silent)": (
        lambda: make_stored_actions("plan", policy=3),
        TypeError,
        "the policy of make_stored_actions must be a tensordict module",
    ),
    "collector without a real buffer (obscure len(None))": (
        lambda: ModelRolloutCollector(_env(), None, policy=_policy()).next_batch(),
        RuntimeError,
        r"has no real buffer \(real_buffer=None\) to draw start states from",
    ),
    "imagination over a collector without D_ENV (obscure, at imagine)": (
        lambda: ModelBasedImagination(
            WorldModelTrainer(_world_model()), ModelRolloutCollector(_env(), None, policy=_policy())
        ),
        ValueError,
        r"the collector has no D_ENV \(real_buffer=None\): build it with "
        r"ModelRolloutCollector\(model_env, d_env, \.\.\.\)",
    ),
    "start-state cap 2.5 (silent: rounded)": (
        lambda: TruncatedLinearSchedule.constant(8, integer=True).capped(2.5),
        ValueError,
        r"a schedule's cap must be a whole number \(an integer schedule\); got 2.5",
    ),
    "collector start states of a float schedule (silent: 2.5 start states)": (
        lambda: _collector(num_start_states=TruncatedLinearSchedule(0, 2, 1, 4)),
        ValueError,
        r"an integer schedule is needed here \(a count or a horizon\)",
    ),
    "collector start states capped at 0 (silent: no start states)": (
        lambda: _collector(
            num_start_states=TruncatedLinearSchedule.constant(8, integer=True).capped(0)
        ),
        ValueError,
        r"num_start_states must be >= 1 at every epoch, got .*\.capped\(0\)",
    ),
    # PlannedActionConstraint, SACUpdate(constraint=)
    "constraint weight inf (silent: an infinite loss)": (
        lambda: PlannedActionConstraint(INF),
        ValueError,
        r"planned_action weight must lie in \[0.0, inf\); got inf",
    ),
    "constraint normalize='no' (silent: truthy)": (
        lambda: PlannedActionConstraint(0.5, normalize="no"),
        ValueError,
        "normalize must be True or False; got 'no'",
    ),
    "constraint imagined_key=3 (obscure, at the first batch)": (
        lambda: PlannedActionConstraint(0.5, imagined_key=3),
        TypeError,
        "imagined_key must be a tensordict key",
    ),
    "constraint float imagined mark (silent: used as weights)": (
        lambda: PlannedActionConstraint(0.5)(
            _loss_only(), _stored_batch(imagined=torch.full((6,), 0.5))
        ),
        ValueError,
        r"'imagined' must be bool, one flag per row \(\[6\]",
    ),
    "constraint actions of another size (silent: broadcast)": (
        lambda: PlannedActionConstraint(0.5)(
            _loss_only(),
            _stored_batch(imagined=torch.ones(6, dtype=torch.bool), action=torch.zeros(6, 2)),
        ),
        ValueError,
        r"'action' has shape \[6, 2\], the actor's actions \[6, 1\]",
    ),
    "constraint batch without action (obscure AttributeError)": (
        lambda: PlannedActionConstraint(0.5)(
            _loss_only(), _stored_batch(imagined=torch.ones(6, dtype=torch.bool)).exclude("action")
        ),
        KeyError,
        "the batch of PlannedActionConstraint lacks 'action'",
    ),
    "constraint batch without the mark names the buffer option": (
        lambda: PlannedActionConstraint(0.5)(_loss_only(), _stored_batch()),
        KeyError,
        r"mark the imagined rows with MixedReplayBuffer\(imagined_key='imagined'\)",
    ),
    "constraint empty batch (obscure reshape error)": (
        lambda: PlannedActionConstraint(0.5)(
            _loss_only(), _stored_batch(0, imagined=torch.zeros(0, dtype=torch.bool))
        ),
        ValueError,
        r"empty batch \(0 rows\)",
    ),
    "constraint of an int loss (obscure AttributeError)": (
        lambda: PlannedActionConstraint(0.5)(3, _stored_batch()),
        TypeError,
        "PlannedActionConstraint needs a torchrl SACLoss, got int",
    ),
    "sac update constraint=0.5 (obscure, at the first step)": (
        lambda: _update(0.5),
        TypeError,
        r"constraint must be callable as constraint\(loss, batch\) -> scalar",
    ),
    "sac update constraint of a vector (obscure backward error)": (
        lambda: _update(lambda loss, batch: torch.ones(3))(_stored_batch()),
        ValueError,
        r"must return a scalar tensor \(it is added to the loss\), got torch.Size\(\[3\]\)",
    ),
    # MixedReplayBuffer(imagined_key=, keys=)
    "mixed imagined_key=3 (tensordict KeyError at the first sample)": (
        lambda: _mixed_marked(imagined_key=3),
        TypeError,
        "imagined_key must be a tensordict key",
    ),
    "mixed imagined_key='action' (silent: overwrites the actions)": (
        lambda: _mixed_marked(imagined_key="action"),
        ValueError,
        "imagined_key='action' is one of the returned keys",
    ),
    "mixed imagined_key='next' (silent: overwrites the labels)": (
        lambda: _mixed_marked(imagined_key="next"),
        ValueError,
        "imagined_key='next' is one of the returned keys",
    ),
    "mixed keys=[] (obscure IndexError)": (
        lambda: _mixed_marked(keys=[], imagined_key="imagined"),
        ValueError,
        "keys must name at least one key",
    ),
    "mixed keys='observation' (obscure: its letters)": (
        lambda: _mixed_marked(keys="observation"),
        TypeError,
        r"keys must be a list of keys, got the one key 'observation': use \['observation'\]",
    ),
    # SoftStateValue.from_sac_loss
    "soft value use_target='no' (silent: truthy, the target critics)": (
        lambda: SoftStateValue.from_sac_loss(_loss_only(), use_target="no"),
        ValueError,
        "use_target must be True or False; got 'no'",
    ),
    # the iteration budget, colored noise, the shift and the planner's flags
    "elite carry across_rounds='no' (silent: truthy)": (
        lambda: EliteCarryOver(fraction=0.3, across_rounds="no"),
        ValueError,
        "across_rounds must be True or False; got 'no'",
    ),
    "early stop tolerance inf (silent: one iteration whatever steps)": (
        lambda: MeanChangeStop(tolerance=INF),
        ValueError,
        r"early stop tolerance must lie in \[0.0, inf\); got inf",
    ),
    "policy shift sample='no' (silent: samples)": (
        lambda: PolicyShift(sample="no"),
        ValueError,
        "sample must be True or False; got 'no'",
    ),
    # DMDMPCPlannerConfig
    "planner config from None (obscure: not iterable)": (
        lambda: DMDMPCPlannerConfig.from_config(None),
        TypeError,
        "from_config takes a mapping of planner settings",
    ),
    "planner config from a string (obscure dict() error)": (
        lambda: DMDMPCPlannerConfig.from_config("alpha"),
        TypeError,
        "from_config takes a mapping of planner settings .* got str",
    ),
    "planner config population rate True (silent: no decay)": (
        lambda: DMDMPCPlannerConfig(iterations={"steps": 2, "population": {"rate": True}}),
        ValueError,
        r"iterations.population: population decay rate must lie in \[1.0, inf\]; got True",
    ),
    "planner config elite_carry fraction False (silent: none)": (
        lambda: DMDMPCPlannerConfig(iterations={"steps": 2, "elite_carry": {"fraction": False}}),
        ValueError,
        r"iterations.elite_carry: elite carry fraction must lie in \[0.0, 1.0\]; got False",
    ),
    "planner config value num_samples=0": (
        lambda: DMDMPCPlannerConfig(value={"num_samples": 0}),
        ValueError,
        "planner setting value: num_samples must be an integer >= 1; got 0",
    ),
    "planner config value target='no' (silent: truthy)": (
        lambda: DMDMPCPlannerConfig(value={"target": "no"}),
        ValueError,
        "planner setting value: target must be True or False; got 'no'",
    ),
    "planner config never_worse='no' (silent: truthy)": (
        lambda: DMDMPCPlannerConfig(never_worse="no", shift={"name": "zero"}),
        ValueError,
        "never_worse must be True or False; got 'no'",
    ),
    "planner config unknown scoring on an analytic env (named the env, not the value)": (
        lambda: DMDMPCPlannerConfig(stepper={"scoring": "best"}),
        ValueError,
        "planner setting stepper: unknown scoring 'best'; valid choices: 'elite_mean', 'mean'",
    ),
    "planner config flat key (0.2's, regrouped by from_config only)": (
        lambda: DMDMPCPlannerConfig(optim_steps=3),
        TypeError,
        "unexpected keyword argument 'optim_steps'",
    ),
    # the data-quality measures
    "reuse statistics of a negative size (silent: negative draws)": (
        lambda: reuse_statistics(-5, fake_transitions(4), updates=1, split=(1, 3)),
        ValueError,
        r"real \(D_ENV's content or its size\) must be an integer >= 0; got -5",
    ),
    "reuse statistics of the real buffer (obscure AttributeError)": (
        lambda: reuse_statistics(
            transition_buffer(fake_transitions(4)), fake_transitions(4), updates=1, split=(1, 3)
        ),
        TypeError,
        r"pass len\(buffer\), not the buffer",
    ),
    "reuse statistics split of 3 (obscure unpack error)": (
        lambda: reuse_statistics(100, fake_transitions(4), updates=1, split=(1, 3, 4)),
        ValueError,
        r"split must be the \(real, imagined\) rows of a batch",
    ),
    "reuse statistics of the imagined buffer (obscure AttributeError)": (
        lambda: reuse_statistics(
            100, transition_buffer(fake_transitions(4)), updates=1, split=(1, 3)
        ),
        TypeError,
        "the imagined pool must be a tensordict of transitions",
    ),
    "newest transitions of a tensordict (obscure AttributeError)": (
        lambda: newest_transitions(fake_transitions(4), 2),
        TypeError,
        "newest_transitions reads a TorchRL replay buffer's write cursor; got TensorDict",
    ),
    # 2026-12-17 round on the parts added since (state_shift, the stored-action controls)
    "state shift of a numpy array (obscure AttributeError 'double')": (
        lambda: state_shift(np.zeros((4, 3)), torch.randn(10, 3)),
        TypeError,
        "state_shift's states must be a numeric torch.Tensor",
    ),
    "state shift of a list (obscure AttributeError 'ndim')": (
        lambda: state_shift(torch.randn(4, 3), [[0.0, 0.0, 0.0]]),
        TypeError,
        "state_shift's reference must be a numeric torch.Tensor",
    ),
    "state shift of bool states (silent)": (
        lambda: state_shift(torch.zeros(4, 3, dtype=torch.bool), torch.randn(10, 3)),
        TypeError,
        "got a torch.bool tensor",
    ),
    "state shift of NaN states (silent NaN)": (
        lambda: state_shift(torch.full((4, 3), NAN), torch.randn(10, 3)),
        ValueError,
        r"states \(12 NaN",
    ),
    "state shift of an inf reference (silent NaN)": (
        lambda: state_shift(torch.randn(4, 3), torch.full((10, 3), INF)),
        ValueError,
        r"reference \(0 NaN, 30 inf",
    ),
    "state shift eps < 0 (silent)": (
        lambda: state_shift(torch.randn(4, 3), torch.randn(10, 3), eps=-1.0),
        ValueError,
        r"eps must lie in \[0.0, inf\)",
    ),
    "state shift eps NaN (silent NaN)": (
        lambda: state_shift(torch.randn(4, 3), torch.randn(10, 3), eps=NAN),
        ValueError,
        "eps must lie in",
    ),
    "two policy actions of a function (named another class)": (
        lambda: TwoPolicyActions(policy=lambda x: x),
        TypeError,
        "the policy of TwoPolicyActions must be a tensordict module",
    ),
    "plan and policy actions of an int (named another class)": (
        lambda: PlanAndPolicyActions(policy=3),
        TypeError,
        "the policy of PlanAndPolicyActions must be a tensordict module",
    ),
    "policy actions at planned states of a str (named another class)": (
        lambda: PolicyActionsAtPlannedStates(policy="a"),
        TypeError,
        "the policy of PolicyActionsAtPlannedStates must be a tensordict module",
    ),
    "plan and policy actions without any policy (named the inner class)": (
        lambda: PlanAndPolicyActions().resample(_env(), _stored_batch()),
        ValueError,
        "PlanAndPolicyActions needs a policy",
    ),
    # data: random transitions and the robot link's disk log (this stop's round)
    "random transitions of 2.5 steps (obscure TypeError)": (
        lambda: random_transitions("Pendulum-v1", 2.5),
        ValueError,
        r"num_steps must be an integer >= 1; got 2.5",
    ),
    "random transitions of True steps (silent: 1 step)": (
        lambda: random_transitions("Pendulum-v1", True),
        ValueError,
        r"num_steps must be an integer >= 1; got True",
    ),
    "random transitions of an int env (obscure AttributeError)": (
        lambda: random_transitions(3, 5),
        TypeError,
        "env must be a gymnasium id",
    ),
    "disk log capacity 2.5 (silent: truncated to 2)": (
        lambda: DiskTransitionLog(_tmp_dir(), capacity=2.5),
        ValueError,
        r"capacity must be an integer >= 1; got 2.5",
    ),
    "disk log capacity '10' (obscure TypeError)": (
        lambda: DiskTransitionLog(_tmp_dir(), capacity="10"),
        ValueError,
        r"capacity must be an integer >= 1; got '10'",
    ),
    "disk log of no keys (silent: empty rows)": (
        lambda: DiskTransitionLog(_tmp_dir(), capacity=4, keys=[]),
        ValueError,
        "keys must name at least one entry",
    ),
    "disk log append of a batch (silent: a [capacity, 2] log)": (
        lambda: DiskTransitionLog(_tmp_dir(), capacity=4).append(fake_transitions(2)),
        ValueError,
        r"append takes one transition \(batch size \[\]\); got batch size \[2\]",
    ),
    "disk log append without action (tensordict's KeyError)": (
        lambda: DiskTransitionLog(_tmp_dir(), capacity=4, keys=["observation", "action"]).append(
            fake_transitions(1)[0].exclude("action")
        ),
        KeyError,
        "the appended transition lacks 'action'",
    ),
    "disk reader start -1 (silent)": (
        lambda: DiskTransitionReader(_tmp_dir(), start=-1),
        ValueError,
        r"start must be an integer >= 0; got -1",
    ),
    # the robot tasks' constructors and actions
    "leg2r period '0.5' (obscure numpy TypeError)": (
        lambda: Leg2REnv(period="0.5"),
        ValueError,
        r"period \(seconds\) must lie in \(0.0, inf\); got '0.5'",
    ),
    "leg2r one semi-axis (obscure unpacking error)": (
        lambda: Leg2REnv(semi_axes=(0.1,)),
        ValueError,
        r"semi_axes must be a pair of numbers \(metres\), got \(0.1,\)",
    ),
    "leg2r init_noise NaN (silent: NaN initial states)": (
        lambda: Leg2REnv(init_noise=NAN),
        ValueError,
        r"init_noise must lie in \[0.0, inf\); got nan",
    ),
    "leg2r randomize 'yes' (silent: bool('no') is True too)": (
        lambda: Leg2REnv(randomize="yes"),
        ValueError,
        "randomize must be True or False; got 'yes'",
    ),
    "leg2r width 2.5 (silent: truncated)": (
        lambda: Leg2REnv(width=2.5),
        ValueError,
        r"width must be an integer >= 1; got 2.5",
    ),
    "leg2r action of a string (numpy's float error)": (
        lambda: _leg2r().step("a"),
        ValueError,
        "Leg2REnv.step expects an action of 2 numbers, got str 'a'",
    ),
    "quadruped control_frequency 2.5 (silent)": (
        lambda: QuadrupedTGEnv(control_frequency=2.5),
        ValueError,
        r"control_frequency \(Hz\) must be an integer >= 1; got 2.5",
    ),
    "quadruped max_tilt 0 (silent: every episode ends at its first step)": (
        lambda: QuadrupedTGEnv(max_tilt=0.0),
        ValueError,
        r"max_tilt \(rad\) must lie in \(0.0, 3.14",
    ),
    "quadruped forward_weight NaN (silent: NaN rewards)": (
        lambda: QuadrupedTGEnv(forward_weight=NAN),
        ValueError,
        r"forward_weight must lie in \(-inf, inf\); got nan",
    ),
    # the planner config: each section's object checks it, a knob of another object is unknown
    "config sample 'no' on the zero shift (silent: ignored)": (
        lambda: DMDMPCPlannerConfig(shift={"name": "zero", "sample": "no"}),
        ValueError,
        "unknown planner setting shift.sample for ZeroShift; valid settings of shift: none",
    ),
    "config policy_candidates -1 (silent: ignored)": (
        lambda: DMDMPCPlannerConfig(shift={"name": "policy", "policy_candidates": -1}),
        ValueError,
        r"shift: policy_candidates must be an integer >= 0; got -1",
    ),
    "config max_start_states 0 (silent until the inner loop)": (
        lambda: DMDMPCPlannerConfig(max_start_states=0),
        ValueError,
        r"max_start_states must be an integer >= 1; got 0",
    ),
    "config flat terminal_value_critic 'both' (silent until make_value)": (
        lambda: DMDMPCPlannerConfig.from_config({"terminal_value_critic": "both"}),
        ValueError,
        "unknown terminal_value_critic 'both'; valid choices: 'online', 'target'",
    ),
    "config mppi temperature beside utility cem (silent: ignored)": (
        lambda: DMDMPCPlannerConfig(utility={"name": "cem", "temperature": 1.0}),
        ValueError,
        "unknown planner setting utility.temperature for CEMEliteUtility; valid settings of "
        "utility: elite_fraction, eps, weighting",
    ),
    "config mppi temperature -1": (
        lambda: DMDMPCPlannerConfig(utility={"name": "mppi", "temperature": -1.0}),
        ValueError,
        r"utility: temperature must",
    ),
    "config early_stop tolerance inf (silent at the config)": (
        lambda: DMDMPCPlannerConfig(iterations={"steps": 2, "early_stop": {"tolerance": INF}}),
        ValueError,
        r"iterations.early_stop: early stop tolerance must lie in \[0.0, inf\); got inf",
    ),
    "proposal action_std NaN (silent: NaN candidates)": (
        lambda: GaussianProposal(action_std=NAN),
        ValueError,
        r"action_std must be finite and > 0 everywhere; got nan",
    ),
    "proposal action_std inf (silent)": (
        lambda: GaussianProposal(action_std=[0.5, INF]),
        ValueError,
        r"action_std must be finite and > 0 everywhere; got \[0.5, inf\]",
    ),
    "proposal action_std of a string (obscure)": (
        lambda: GaussianProposal(action_std="0.5"),
        TypeError,
        "action_std must be a number or a tensor",
    ),
    "config utility set to icem after construction (silent until make)": (
        lambda: setattr(DMDMPCPlannerConfig(), "utility", {"name": "icem"}),
        ValueError,
        "unknown utility.name 'icem'; valid choices: 'cem', 'mppi'",
    ),
    "config population rate set to True after construction (silent: True == 1)": (
        lambda: setattr(DMDMPCPlannerConfig(), "iterations", {"population": {"rate": True}}),
        ValueError,
        r"population decay rate must lie in \[1.0, inf\]; got True",
    ),
    "config action_std NaN (silent until the proposal is made)": (
        lambda: DMDMPCPlannerConfig(proposal={"name": "gaussian", "action_std": NAN}),
        ValueError,
        r"action_std must be finite and > 0 everywhere; got nan",
    ),
    # this stop's round (issue 21, item 3): the planner, SAC's parts, the diagnostics
    "planner proposal of a float (obscure AttributeError 'uses_policy')": (
        lambda: dmd_planner(proposal=0.5),
        TypeError,
        "proposal must be a GaussianProposal",
    ),
    "planner env None (obscure AttributeError 'done_keys')": (
        lambda: dmd_planner(env=None),
        TypeError,
        "env must be a TorchRL model env",
    ),
    "planner policy of an int (silent until a round)": (
        lambda: dmd_planner(policy=3),
        TypeError,
        "policy must be a TensorDict module",
    ),
    "planner value of an int (silent until a round)": (
        lambda: dmd_planner(value=3),
        TypeError,
        "value must be a TensorDict module",
    ),
    "proposal generator 3 (silent until a round)": (
        lambda: GaussianProposal(generator=3),
        TypeError,
        "generator must be a torch.Generator or None; got 3",
    ),
    "planner device 3.5 (obscure spec casting error)": (
        lambda: dmd_planner(device=3.5),
        ValueError,
        "device must be a torch device such as 'cpu', 'cuda' or 'cuda:1'; got 3.5",
    ),
    "planner start states of the wrong size (obscure unpacking error)": (
        lambda: _plan(torch.zeros(4, 5)),
        ValueError,
        r"start state 'observation' must have shape \[\*batch, 3\].*got \[4, 5\]",
    ),
    "planner no start states (obscure range() error)": (
        lambda: _plan(torch.zeros(0, 3)),
        ValueError,
        r"DMDMPCPlanner got no start states \(batch size \[0\]\)",
    ),
    "planner start states without observation (tensordict's KeyError)": (
        lambda: dmd_planner().planning(TensorDict({"obs": torch.zeros(2, 3)}, [2])),
        KeyError,
        "DMDMPCPlanner's start states lacks 'observation'; it has: 'obs'",
    ),
    "simulator replay seed 1.5 (gymnasium's message names no argument)": (
        lambda: SimulatorReplay("Pendulum-v1", seed=1.5),
        ValueError,
        r"seed must be an integer >= 0; got 1.5",
    ),
    "sac update optimizers of an int (obscure: not iterable)": (
        lambda: _sac_update(optimizers=3),
        TypeError,
        "optimizers must be a mapping or an iterable of torch optimisers",
    ),
    "sac update target_updater None (silent until the first update)": (
        lambda: _sac_update(target_updater=None),
        TypeError,
        "target_updater must be the loss's SoftUpdate",
    ),
    "sac update compile 'no' (silent: truthy, compiles)": (
        lambda: _sac_update(compile="no"),
        ValueError,
        "compile must be True or False; got 'no'",
    ),
    "sac optimisers lr 0 (silent: a run that never learns)": (
        lambda: make_sac_optimizers(_loss_only(), lr=0.0),
        ValueError,
        r"lr must lie in \(0.0, inf\); got 0.0",
    ),
    "sac optimisers fused 'no' (silent: truthy)": (
        lambda: make_sac_optimizers(_loss_only(), fused="no"),
        ValueError,
        "fused must be True or False; got 'no'",
    ),
    "sac loss target_entropy NaN (silent: NaN alpha loss)": (
        lambda: make_sac_loss(*_sac(), target_entropy=NAN),
        ValueError,
        "target_entropy must be finite or 'auto', got nan",
    ),
    "sac loss actor of an int (obscure AttributeError '_parameters')": (
        lambda: make_sac_loss(3, _sac()[1]),
        TypeError,
        "actor must be a TensorDict module",
    ),
    "sac modules hidden_sizes 8 (obscure: not iterable)": (
        lambda: make_sac_modules(3, ACTION_SPEC, hidden_sizes=8),
        TypeError,
        r"hidden_sizes must be a sequence of layer widths, e.g. \(256, 256\); got 8",
    ),
    "critic overestimation of observations of the wrong size (obscure matmul error)": (
        lambda: critic_overestimation(
            _loss_only(), torch.zeros(4, 5), SimulatorReplay("Pendulum-v1", gamma=0.99)
        ),
        ValueError,
        r"observations must be \[N, 3\] \(Pendulum-v1's observations\); got shape \(4, 5\)",
    ),
    "gain summary of a dict (obscure KeyError 'true_gain')": (
        lambda: gain_summary({"true_gain": torch.zeros(3)}),
        TypeError,
        "gain_summary takes the per-state tensordict",
    ),
    "gain summary without predicted_gain (bare KeyError)": (
        lambda: gain_summary(TensorDict({"true_gain": torch.zeros(3)}, [3])),
        KeyError,
        "gain_summary's per-state gains lacks 'predicted_gain'",
    ),
    "imagined capacity of 0 start states (silent: 1)": (
        lambda: imagined_capacity(start_states=0, horizon=1, rounds_per_epoch=1, retain_epochs=1),
        ValueError,
        r"start_states must be an integer >= 1; got 0",
    ),
    "imagined capacity of 1.5 start states (silent: 1.5)": (
        lambda: imagined_capacity(start_states=1.5, horizon=1, rounds_per_epoch=1, retain_epochs=1),
        ValueError,
        r"start_states must be an integer >= 1; got 1.5",
    ),
    "collector policy of an int (silent until the first rollout)": (
        lambda: _collector(policy=3),
        TypeError,
        "policy must be a TensorDict module",
    ),
    "collector model_env None (silent until the first rollout)": (
        lambda: ModelRolloutCollector(
            None, transition_buffer(fake_transitions(8)), policy=_policy()
        ),
        TypeError,
        "model_env must be a TorchRL model env",
    ),
    "model env device 'gpu' (torch's message)": (
        lambda: EnsembleModelEnv(_world_model(), action_spec=ACTION_SPEC, device="gpu"),
        ValueError,
        "device must be a torch device such as 'cpu', 'cuda' or 'cuda:1'; got 'gpu'",
    ),
    "transition buffer device 'gpu' (torch's message, at the first extend)": (
        lambda: make_transition_buffer(10, device="gpu"),
        ValueError,
        "device must be a torch device such as 'cpu', 'cuda' or 'cuda:1'; got 'gpu'",
    ),
    "world model of another task's termination rule (at its first prediction)": (
        lambda: _world_model(termination_fn="Hopper-v5"),
        ValueError,
        r"termination_fn='Hopper-v5' does not fit this world model \(observation_dim=3\)",
    ),
    "trainer generator 3 (silent until the first fit)": (
        lambda: WorldModelTrainer(_world_model(), generator=3),
        TypeError,
        "generator must be a torch.Generator or None, got 3",
    ),
    "disk reader start 1.5 (silent)": (
        lambda: DiskTransitionReader(_tmp_dir(), start=1.5),
        ValueError,
        r"start must be an integer >= 0; got 1.5",
    ),
}


@pytest.mark.parametrize("name", list(RECENT_BAD_INPUTS))
def test_recent_part_bad_input_gets_one_clear_error(name):
    make, error, match = RECENT_BAD_INPUTS[name]
    with pytest.raises(error, match=match):
        make()


def test_pool_statistics_of_an_empty_pool_has_size_zero():  # was 1 (TensorDict.numel())
    stats = pool_statistics(fake_transitions(0), draws=10)
    assert stats["pool_size"] == 0 and math.isnan(stats["terminal_share"])
    assert (
        reuse_statistics(fake_transitions(0), fake_transitions(4), updates=1, split=(1, 3))[
            "real_size"
        ]
        == 0
    )


def test_reuse_statistics_takes_a_numpy_size():  # was an AttributeError ('numel')
    stats = reuse_statistics(np.int64(100), fake_transitions(10), updates=1, split=(1, 3))
    assert stats["real_size"] == 100 and stats["real_draws_per_transition"] == 0.01


def test_colored_noise_of_an_empty_horizon_is_empty():  # was a ZeroDivisionError
    proposal = ColoredNoiseProposal(beta=2.0, action_std=1.0)
    eps = proposal.noise((2, 3, 0, 1), like=torch.zeros(1))
    assert eps.shape == (2, 3, 0, 1)


def test_collector_state_round_trips_and_update_weights_still_copies():
    collector = _collector(policy=_sac()[0])
    collector.load_state_dict({"epoch": np.int64(3), "batches": 2})
    assert collector.state_dict() == {"epoch": 3, "batches": 2}
    other = _sac()[0]
    collector.update_policy_weights_(other)
    mine, theirs = TensorDict.from_module(collector.policy), TensorDict.from_module(other)
    assert all(
        torch.equal(a, b) for a, b in zip(mine.values(True, True), theirs.values(True, True))
    )


def test_store_steps_up_to_the_largest_horizon_is_accepted():  # the recipe's schedules
    for store_steps in (1, 3):
        collector = {"horizon": [0, 4, 1, 3], "num_start_states": 4, "store_steps": store_steps}
        assert _imagination(collector).capacity == 4 * store_steps


# -- issue 34 ---------------------------------------------------------------------------------
def _log_steps(root, capacity: int, steps: int) -> None:
    log, flag = DiskTransitionLog(root, capacity=capacity), torch.zeros(1, dtype=torch.bool)
    for i in range(steps):
        next_ = {"observation": torch.ones(3), "reward": torch.full((1,), float(i))}
        next_.update(terminated=flag, truncated=flag, done=flag)
        log.append(TensorDict({"observation": torch.zeros(3), "action": torch.zeros(1),
                               "next": next_}, []))  # fmt: skip


def test_a_reader_that_a_circular_log_overtook_names_the_lost_transitions(tmp_path):
    """Was silent: the log kept the last 5 of 12 steps, ``reader.lost=7`` never reported."""
    _log_steps(tmp_path, capacity=5, steps=12)
    with pytest.raises(TransitionsLostError, match=r"capacity 5\) overwrote transitions 0..6 "
                       r"before they were read: lost 7 of 12 transitions"):  # fmt: skip
        DiskTransitionReader(tmp_path).read_new()
    reader = DiskTransitionReader(tmp_path, allow_loss=True)  # the choice to go on, counted
    rows = reader.read_new()
    assert reader.lost == 7 and rows["next", "reward"].view(-1).tolist() == [7, 8, 9, 10, 11]
    assert len(DiskTransitionReader(tmp_path, start=7).read_new()) == 5  # nothing lost from 7


@pytest.mark.parametrize("width", [3, 0])
def test_seeded_evaluator_refuses_actions_of_another_shape_naming_both(width):
    """Was silent: a [B, 3] policy got the [B, 1] policy's returns (gymnasium reads u[0])."""
    from torchrl_demorl.evaluation import SeededEvaluator

    evaluator = SeededEvaluator("Pendulum-v1", episodes=2, max_steps=5, seed=0)
    wide = TensorDictModule(
        lambda o: torch.zeros(*o.shape[:-1], width), in_keys=["observation"], out_keys=["action"]
    )
    with pytest.raises(ValueError, match=rf"'action' has shape \(2, {width}\), but 2 "
                       r"observations of Pendulum-v1 take actions of shape \(2, 1\)"):  # fmt: skip
        evaluator(wide)
    assert len(evaluator(_policy())) == 2  # the right shape still plays


@pytest.mark.parametrize("key", ["observation", "action"])
def test_world_model_predict_refuses_one_nan_input(key):
    """Was silent: a NaN row with ``terminated=False`` (``forward`` refused it, not predict)."""
    inputs = {"observation": torch.randn(4, 3), "action": torch.zeros(4, 1)}
    inputs[key][2, 0] = NAN
    with pytest.raises(
        NonFiniteError, match=rf"inputs of WorldModel.predict: {key} \(1 NaN, 0 inf of"
    ):
        _world_model().predict(**inputs)
    inputs[key][2, 0] = 0.0
    assert bool(torch.isfinite(_world_model().predict(**inputs)[0]).all())
