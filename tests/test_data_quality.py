"""Diagnostics of what SAC is fed, against the real simulator (issue 18's item 1)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_demorl.evaluation import (
    SimulatorReplay,
    critic_overestimation,
    label_errors,
    pool_statistics,
)
from torchrl_demorl.objectives import make_sac_loss, make_sac_modules


def _true_transitions(replay: SimulatorReplay, obs: torch.Tensor, action: torch.Tensor):
    true = replay.returns(obs, lambda x, h: action, horizon=1)
    return TensorDict(
        {
            "observation": obs,
            "action": action,
            "next": {
                "reward": true.returns.float().unsqueeze(-1),
                "observation": true.final_observation,
                "terminated": true.terminated.unsqueeze(-1),
            },
        },
        [obs.shape[0]],
    )


def _inverted_pendulum_states(n: int) -> torch.Tensor:
    generator = torch.Generator().manual_seed(0)
    return 0.05 * torch.randn(n, 4, generator=generator)


def test_label_errors_find_a_reward_bias_and_a_next_state_error_in_mujoco():
    replay = SimulatorReplay("InvertedPendulum-v5", gamma=1.0)
    obs = _inverted_pendulum_states(16)
    action = torch.linspace(-1.0, 1.0, 16).unsqueeze(-1)
    exact = _true_transitions(replay, obs, action)
    clean = label_errors(exact, replay)
    assert abs(clean["reward_bias"]) < 1e-6 and clean["next_observation_rmse"] < 1e-5
    assert clean["terminated_mismatch"] == 0.0
    biased = exact.clone()
    biased["next", "reward"] += 0.25
    biased["next", "observation"] += 0.1
    errors = label_errors(biased, replay)
    assert errors["reward_bias"] == pytest.approx(0.25, abs=1e-5)
    assert errors["next_observation_rmse"] == pytest.approx(0.1, abs=1e-4)


def test_label_errors_refuse_missing_keys_empty_and_non_finite_input():
    replay = SimulatorReplay("Pendulum-v1")
    good = _true_transitions(replay, torch.tensor([[1.0, 0.0, 0.0]]), torch.zeros(1, 1))
    with pytest.raises(KeyError, match=r"lacks \('next', 'reward'\)"):
        label_errors(good.exclude(("next", "reward")), replay)
    with pytest.raises(ValueError, match="no transitions"):
        label_errors(good[:0], replay)
    bad = good.clone()
    bad["action"][0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        label_errors(bad, replay)


def test_critic_overestimation_sees_a_critic_shifted_upwards():
    torch.manual_seed(0)
    actor, qvalue = make_sac_modules(3, Bounded(-2.0, 2.0, shape=(1,)), hidden_sizes=(16,))
    loss, _ = make_sac_loss(actor, qvalue, gamma=0.9)
    replay = SimulatorReplay("Pendulum-v1", gamma=0.9)
    obs = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    torch.manual_seed(1)
    before = critic_overestimation(loss, obs, replay, horizon=20)
    with torch.no_grad():
        loss.qvalue_network_params["module", "2", "bias"] += 50.0  # every critic +50
    torch.manual_seed(1)
    after = critic_overestimation(loss, obs, replay, horizon=20)
    assert after["soft_return"] == pytest.approx(before["soft_return"])  # same real rollouts
    assert after["overestimation"] - before["overestimation"] == pytest.approx(50.0, abs=1e-3)
    assert before["soft_return"] < 0  # Pendulum's rewards are <= 0, entropy terms are small
    with pytest.raises(ValueError, match="gamma"):
        critic_overestimation(loss, obs, SimulatorReplay("Pendulum-v1", gamma=0.99))


def test_pool_statistics_counts_draws_and_terminals():
    pool = TensorDict({"next": {"terminated": torch.tensor([[True]] + [[False]] * 3)}}, [4])
    stats = pool_statistics(pool, draws=400)
    assert stats == {"pool_size": 4, "terminal_share": 0.25, "draws_per_transition": 100.0}
    with pytest.raises(ValueError, match="draws must be an integer >= 0"):
        pool_statistics(pool, draws=-1)


def test_reuse_statistics_count_draws_per_transition_of_each_buffer():
    from torchrl_demorl.evaluation import reuse_statistics

    terminated = torch.zeros(400, 1, dtype=torch.bool)
    terminated[:3] = True
    pool = TensorDict({"next": {"terminated": terminated}}, [400])
    # MBPO's split of a 256 batch at real ratio 0.05, 20 updates x 250 steps a round
    stats = reuse_statistics(5000, pool, updates=5000, split=(13, 243))
    assert stats["imagined_draws_per_transition"] == pytest.approx(5000 * 243 / 400)
    assert stats["real_draws_per_transition"] == pytest.approx(5000 * 13 / 5000)
    assert stats["terminal_share"] == pytest.approx(3 / 400)
    assert (stats["real_size"], stats["imagined_size"]) == (5000, 400)
    empty = reuse_statistics(10, TensorDict({}, [0]), updates=4, split=(8, 0))
    assert empty["imagined_draws_per_transition"] == 0.0
    assert empty["terminal_share"] != empty["terminal_share"]  # nan: no pool to measure
    with pytest.raises(ValueError):
        reuse_statistics(10, pool, updates=-1, split=(1, 1))


def test_newest_transitions_are_the_last_written_rows_evenly_subsampled():
    from torchrl_demorl.data import make_transition_buffer
    from torchrl_demorl.evaluation import newest_transitions

    rb = make_transition_buffer(10)
    rb.extend(TensorDict({"x": torch.arange(4.0)}, [4]))
    assert newest_transitions(rb, 2)["x"].tolist() == [3.0, 2.0]  # not yet full
    rb.extend(TensorDict({"x": torch.arange(4.0, 13.0)}, [9]))  # wraps: 10, 11, 12 at 0, 1, 2
    assert newest_transitions(rb, 4)["x"].tolist() == [12.0, 11.0, 10.0, 9.0]
    assert newest_transitions(rb, 100)["x"].shape == (10,)  # at most the buffer
    state = torch.get_rng_state()
    picked = newest_transitions(rb, 9, count=3)["x"].tolist()
    assert picked == [12.0, 8.0, 4.0] and torch.equal(state, torch.get_rng_state())


def test_seeded_evaluator_matches_one_episode_at_a_time_and_stops_terminated_episodes():
    """Lockstep returns equal a plain gymnasium loop per episode (reset seed ``seed + i``);
    InvertedPendulum's episodes under a destabilising feedback end at different steps, each at its own
    ``terminated``."""
    import gymnasium as gym
    from tensordict.nn import TensorDictModule

    from torchrl_demorl.evaluation import SeededEvaluator

    push = TensorDictModule(
        lambda o: (-3.0 * o[..., 1:2]).clamp(-3, 3),
        in_keys=["observation"],
        out_keys=["action"],
    )
    evaluator = SeededEvaluator("InvertedPendulum-v5", episodes=4, max_steps=200, seed=7)
    returns = evaluator(push)
    env, expected = gym.make("InvertedPendulum-v5"), []
    for i in range(4):
        obs, _ = env.reset(seed=7 + i)
        total, done, steps = 0.0, False, 0
        while not done and steps < 200:
            action = np.clip(-3.0 * np.float32(obs[1]), -3, 3)
            obs, r, terminated, truncated, _ = env.step(np.array([action], dtype=np.float32))
            total, done, steps = total + float(r), terminated or truncated, steps + 1
        expected.append(total)
    assert returns == pytest.approx(expected)
    assert max(returns) < 200  # every episode terminated early
    assert len(set(returns)) > 1  # at different steps


def test_seeded_evaluator_refuses_bad_settings_and_a_policy_without_action():
    from tensordict.nn import TensorDictModule

    from torchrl_demorl.evaluation import SeededEvaluator

    with pytest.raises(ValueError, match="episodes must be an integer >= 1"):
        SeededEvaluator("Pendulum-v1", episodes=0, max_steps=5, seed=0)
    with pytest.raises(ValueError, match="not a registered gymnasium env"):
        SeededEvaluator("Pendulum-v9", episodes=1, max_steps=5, seed=0)
    with pytest.raises(ValueError, match="seed must be an integer >= 0"):
        SeededEvaluator("Pendulum-v1", episodes=1, max_steps=5, seed=-1)
    evaluator = SeededEvaluator("Pendulum-v1", episodes=1, max_steps=5, seed=0)
    writes_act = TensorDictModule(lambda o: o[..., :1], in_keys=["observation"], out_keys=["act"])
    with pytest.raises(KeyError, match="wrote no 'action'"):
        evaluator(writes_act)
