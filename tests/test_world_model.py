from __future__ import annotations

import io

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import GymEnv
from torchrl.envs.utils import check_env_specs

from torchrl_demorl.data import random_transitions
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel, WorldModelTrainer

OBS, ACT = 17, 6  # HalfCheetah-v5


def make_world_model(seed: int = 0, **kwargs) -> WorldModel:
    torch.manual_seed(seed)
    ens = ProbabilisticEnsemble(OBS + ACT, OBS + 1, hidden_features=64, **kwargs)
    return WorldModel(ens, observation_dim=OBS, action_dim=ACT, termination_fn="HalfCheetah-v5")


@pytest.fixture(scope="module")
def cheetah_data():
    train = random_transitions("HalfCheetah-v5", 3000, seed=0)
    test = random_transitions("HalfCheetah-v5", 1000, seed=1)
    return train, test


@pytest.fixture(scope="module")
def trained(cheetah_data):
    train, test = cheetah_data
    wm = make_world_model()
    trainer = WorldModelTrainer(
        wm, max_epochs=25, min_steps_per_epoch=1, generator=torch.Generator().manual_seed(0)
    )
    metrics = trainer.fit(train)
    return wm, trainer, metrics


def test_holdout_loss_falls_on_real_halfcheetah(cheetah_data):
    train, test = cheetah_data
    wm = make_world_model()
    trainer = WorldModelTrainer(
        wm, max_epochs=1, min_steps_per_epoch=1, generator=torch.Generator().manual_seed(0)
    )
    first = trainer.fit(train)
    before = trainer.elite_mean_mse(test)
    trainer.max_epochs = 25
    later = trainer.fit(train)  # warm start from the first fit
    after = trainer.elite_mean_mse(test)
    assert later["elite_holdout_mse"] < 0.7 * first["elite_holdout_mse"]
    assert after < 0.7 * before
    # Normalised targets: a model that explains nothing scores ~1.
    assert after < 0.5
    assert len(later["holdout_mse"]) == 7 and later["epochs"] >= 1


def test_metrics_and_elites(trained):
    wm, _, metrics = trained
    for key in ("train_mse", "train_nll", "holdout_mse", "holdout_nll"):
        assert len(metrics[key]) == wm.ensemble.num_members
    hold = torch.tensor(metrics["holdout_mse"])
    elites = set(metrics["elites"])
    assert elites == set(wm.ensemble.elites.tolist()) and len(elites) == 5
    # Elites are exactly the members with the lowest holdout error.
    assert hold[list(elites)].max() <= hold[[i for i in range(7) if i not in elites]].min()


def test_spread_is_larger_off_data(trained, cheetah_data):
    wm, _, _ = trained
    _, test = cheetah_data
    obs, act = test["observation"].float(), test["action"]

    def spread(o, a):
        x = wm.input_normalizer.normalize(torch.cat([o, a], -1))
        with torch.no_grad():
            mean, _ = wm.ensemble(x)
        return mean.std(0).mean()

    on_data = spread(obs, act)
    off_data = spread(obs + 8 * obs.std(0), act)  # far outside the training distribution
    assert on_data > 0  # members differ
    assert off_data > 3 * on_data


def test_propagation_modes(trained, cheetah_data):
    wm, _, _ = trained
    _, test = cheetah_data
    obs, act = test["observation"][:60].float(), test["action"][:60]
    wm.sample = False
    try:
        elites = wm.ensemble.elites.tolist()
        per_member = []
        for m in range(wm.ensemble.num_members):
            wm.set_propagation("member", member=m)
            per_member.append(wm.predict(obs, act)[0])
        per_member = torch.stack(per_member)
        wm.set_propagation("ts1")
        slot = wm.draw_members(obs.shape[:-1])
        # Balanced over elites.
        assert torch.bincount(slot, minlength=5).tolist() == [12] * 5
        ts1 = wm.predict(obs, act, member_slot=slot)[0]
        expected = per_member[torch.tensor(elites)[slot], torch.arange(60)]
        torch.testing.assert_close(ts1, expected, rtol=1e-5, atol=1e-5)
        # Fewer inputs than elites take the one-slot-each path: same answer.
        few = wm.predict(obs[:3], act[:3], member_slot=slot[:3])[0]
        torch.testing.assert_close(few, expected[:3], rtol=1e-5, atol=1e-5)
        wm.set_propagation("expectation")
        torch.testing.assert_close(
            wm.predict(obs, act)[0], per_member[elites].mean(0), rtol=1e-5, atol=1e-5
        )
    finally:
        wm.sample = True
        wm.set_propagation("ts1")


def test_sampling_is_reproducible_under_generator(trained, cheetah_data):
    wm, _, _ = trained
    _, test = cheetah_data
    td = TensorDict({"observation": test["observation"][:32]}, [32])
    outs = []
    for _ in range(2):
        wm.generator = torch.Generator().manual_seed(123)
        env = EnsembleModelEnv(wm, action_spec=Bounded(-1.0, 1.0, shape=(ACT,)))
        torch.manual_seed(0)  # random actions from the spec
        outs.append(env.rollout(5, tensordict=env.reset(td.clone()), auto_reset=False))
    wm.generator = None
    torch.testing.assert_close(outs[0]["next", "observation"], outs[1]["next", "observation"])
    assert not torch.equal(outs[0]["next", "observation"][:, 0], outs[0]["observation"][:, 0])


def test_save_load_round_trip(trained, cheetah_data):
    wm, _, _ = trained
    _, test = cheetah_data
    buf = io.BytesIO()
    torch.save(wm.state_dict(), buf)
    buf.seek(0)
    fresh = make_world_model(seed=1)
    fresh.load_state_dict(torch.load(buf))
    assert torch.equal(fresh.ensemble.elites, wm.ensemble.elites)
    assert torch.equal(fresh.input_normalizer.mean, wm.input_normalizer.mean)
    for model in (wm, fresh):
        model.sample = False
    obs, act = test["observation"][:20], test["action"][:20]
    slot = wm.draw_members(obs.shape[:-1])
    a = wm.predict(obs, act, member_slot=slot)
    b = fresh.predict(obs, act, member_slot=slot)
    wm.sample = True
    for x, y in zip(a, b):
        assert torch.equal(x, y)


def test_replay_buffer_input_and_caps(cheetah_data):
    train, _ = cheetah_data
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(5000))
    rb.extend(train[:1000])
    wm = make_world_model()
    metrics = WorldModelTrainer(wm, max_epochs=2, min_steps_per_epoch=1).fit(rb)
    assert metrics["epochs"] == 2 and metrics["num_transitions"] == 1000
    metrics = WorldModelTrainer(wm, max_seconds=0.01).fit(rb)
    assert metrics["epochs"] == 1
    # a stop request (a recipe's SIGTERM) ends the fit after the epoch it arrives in
    calls = []
    metrics = WorldModelTrainer(wm, max_epochs=50, min_steps_per_epoch=1, patience=50).fit(
        rb, stop=lambda: calls.append(1) or len(calls) >= 3
    )
    assert metrics["epochs"] == 3 and metrics["stopped_by"] == "stop"
    assert len(metrics["elites"]) == wm.ensemble.num_elites


def test_early_stopping_stops_before_cap():
    # A trivially learnable target: the holdout stops improving long before 500 epochs.
    torch.manual_seed(0)
    obs = torch.randn(600, 2)
    act = torch.randn(600, 1)
    data = TensorDict(
        {"observation": obs, "action": act, "next": {"observation": obs, "reward": 0 * act}}, [600]
    )
    ens = ProbabilisticEnsemble(3, 3, num_members=3, num_elites=2, hidden_features=16)
    wm = WorldModel(ens, observation_dim=2, action_dim=1)
    metrics = WorldModelTrainer(wm, max_epochs=500, patience=3).fit(data)
    assert metrics["epochs"] < 500


def test_model_env_specs_and_batch_shapes(trained, cheetah_data):
    wm, _, _ = trained
    train, _ = cheetah_data
    env = EnsembleModelEnv.from_env(GymEnv("HalfCheetah-v5"), wm, start_states=train["observation"])
    check_env_specs(env)
    for shape in ([8], [4, 3]):
        obs = train["observation"][: torch.Size(shape).numel()].reshape(*shape, OBS)
        start = TensorDict({"observation": obs}, shape)
        td = env.rollout(6, tensordict=env.reset(start), auto_reset=False)
        assert td.batch_size == torch.Size([*shape, 6])
        # TS1: one member per trajectory for the whole rollout.
        assert (td["model_member"] == td["model_member"][..., :1]).all()
        torch.testing.assert_close(
            td["observation"][..., 1:, :], td["next", "observation"][..., :-1, :]
        )


def test_model_env_keeps_predicted_terminations():
    ens = ProbabilisticEnsemble(3, 3, num_members=2, num_elites=1, hidden_features=8)

    def terminate_right_half(obs, action, next_obs):
        return next_obs[..., :1] > 0

    wm = WorldModel(ens, observation_dim=2, action_dim=1, termination_fn=terminate_right_half)
    env = EnsembleModelEnv(wm, action_spec=Bounded(-1.0, 1.0, shape=(1,)))
    start = TensorDict({"observation": torch.randn(64, 2)}, [64])
    td = env.rollout(3, tensordict=env.reset(start), auto_reset=False, break_when_any_done=False)
    expected = td["next", "observation"][..., :1] > 0
    assert torch.equal(td["next", "terminated"], expected)
    assert torch.equal(td["next", "done"], expected)
    assert expected.any() and not expected.all()


def test_bad_inputs_raise_clear_errors(trained):
    wm, _, _ = trained
    with pytest.raises(ValueError, match=r"observation \[\.\.\., 17\]"):
        wm.predict(torch.zeros(3, 5), torch.zeros(3, ACT))
    with pytest.raises(ValueError, match="batch shapes differ"):
        wm.predict(torch.zeros(3, OBS), torch.zeros(4, ACT))
    with pytest.raises(KeyError, match="missing"):
        wm(TensorDict({"observation": torch.zeros(3, OBS)}, [3]))
    with pytest.raises(ValueError, match="valid choices"):
        wm.set_propagation("ts_inf")
    with pytest.raises(ValueError, match="member in"):
        wm.set_propagation("member", member=9)
    with pytest.raises(ValueError, match="valid choices"):
        make_world_model().termination_fn  # noqa: B018 (constructs fine)
        WorldModel(
            ProbabilisticEnsemble(OBS + ACT, OBS + 1, hidden_features=8),
            observation_dim=OBS,
            action_dim=ACT,
            termination_fn="HalfCheeta-v5",
        )
    with pytest.raises(ValueError, match="in_features"):
        WorldModel(ProbabilisticEnsemble(5, OBS + 1), observation_dim=OBS, action_dim=ACT)
    with pytest.raises(ValueError, match="num_elites"):
        ProbabilisticEnsemble(4, 4, num_members=3, num_elites=4)
    with pytest.raises(ValueError, match="weight_decays"):
        ProbabilisticEnsemble(4, 4, weight_decays=(1e-4,))
    with pytest.raises(KeyError, match="start states"):
        EnsembleModelEnv(wm, action_spec=Bounded(-1.0, 1.0, shape=(ACT,))).reset()
    with pytest.raises(ValueError, match="action_dim"):
        EnsembleModelEnv(wm, action_spec=Bounded(-1.0, 1.0, shape=(2,)))
    with pytest.raises(KeyError, match="missing"):
        WorldModelTrainer(wm).fit(TensorDict({"observation": torch.zeros(10, OBS)}, [10]))


def test_compiled_layers_match_eager():
    torch.manual_seed(0)
    ens = ProbabilisticEnsemble(5, 4, num_members=3, num_elites=2, hidden_features=16)
    x = torch.randn(3, 10, 5)
    with torch.no_grad():
        eager = ens(x)
        ens.compile_layers()
        compiled = ens(x)
        # Another batch size and the elites' cached weights: no recompile needed to be right.
        x2 = torch.randn(2, 7, 5)
        compiled2 = ens(x2, ens.elites)
    for a, b in zip(eager, compiled):
        torch.testing.assert_close(a, b)
    ens.__dict__.pop("_compiled_layers")
    with torch.no_grad():
        eager2 = ens(x2, ens.elites)
    for a, b in zip(eager2, compiled2):
        torch.testing.assert_close(a, b)


def test_one_member_forward_follows_in_place_updates_loads_and_replaced_storage():
    """The kept per-member weight views (no autograd) never serve stale weights."""
    ens = ProbabilisticEnsemble(4, 3, num_members=3, num_elites=2, hidden_features=8)
    other = ProbabilisticEnsemble(4, 3, num_members=3, num_elites=2, hidden_features=8)
    x, one = torch.randn(1, 5, 4), torch.tensor([1])

    def fresh(model):  # the member's forward from its slice, computed anew
        h = x
        for i, (w, b) in enumerate(zip(model.weights, model.biases)):
            h = torch.baddbmm(b[1:2], h, w[1:2])
            h = torch.nn.functional.silu(h) if i < len(model.weights) - 1 else h
        return h.chunk(2, -1)[0]

    with torch.no_grad():
        before = ens(x, members=one)[0]
        assert torch.allclose(before, fresh(ens), atol=1e-6)
        ens.weights[0].add_(0.5)  # an optimiser step: in place
        assert not torch.allclose(ens(x, members=one)[0], before)
        assert torch.allclose(ens(x, members=one)[0], fresh(ens), atol=1e-6)
        ens.load_state_dict(other.state_dict())
        assert torch.allclose(ens(x, members=one)[0], fresh(other), atol=1e-6)
        ens.weights[2].data = 2 * ens.weights[2].data  # a new storage behind the parameter
        assert torch.allclose(ens(x, members=one)[0], fresh(ens), atol=1e-6)
