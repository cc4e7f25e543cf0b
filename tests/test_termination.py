"""Termination functions agree with the real gymnasium v5 environments."""

from __future__ import annotations

import functools

import gymnasium
import mujoco
import numpy as np
import pytest
import torch

from torchrl_demorl.models.termination import (
    ant_termination,
    get_termination_fn,
    hopper_termination,
    humanoid_termination,
    inverted_double_pendulum_termination,
    inverted_pendulum_termination,
    known_termination_ids,
    no_termination,
    register_termination_fn,
    walker2d_termination,
)

TERMINATING = {
    "Hopper-v5": hopper_termination,
    "Walker2d-v5": walker2d_termination,
    "Ant-v5": ant_termination,
    "Humanoid-v5": humanoid_termination,
    "InvertedPendulum-v5": inverted_pendulum_termination,
    "InvertedDoublePendulum-v5": inverted_double_pendulum_termination,
}
NEVER_TERMINATING = ("HalfCheetah-v5", "Swimmer-v5", "Reacher-v5", "Pusher-v5", "Pendulum-v1")
OBS_DIMS = {
    "Hopper-v5": 11,
    "Walker2d-v5": 17,
    "Ant-v5": 105,
    "Humanoid-v5": 348,
    "InvertedPendulum-v5": 4,
    "InvertedDoublePendulum-v5": 9,
}
ACTION_MODES = ("uniform", "bang_bang", "large", "biased")
N_STEPS = 5000
# Episodes are cut short so that many (noisy) resets happen within N_STEPS.
MAX_EPISODE_STEPS = 150


def _noisy_reset(env, rng: np.random.Generator, scale: float) -> np.ndarray:
    """Reset, then kick the joint velocities so rollouts start far from nominal."""
    obs, _ = env.reset(seed=int(rng.integers(2**31)))
    if scale == 0.0:
        return obs
    model = env.unwrapped
    qvel = model.data.qvel + scale * rng.standard_normal(model.model.nv)
    model.set_state(model.data.qpos.copy(), qvel)
    # A kicked state is a new start state: read the observation the env would give.
    return model._get_obs()


@functools.cache
def _rollouts(env_id: str, n_steps: int = N_STEPS, seed: int = 0) -> dict[str, np.ndarray]:
    """Record (obs, action, next_obs, terminated) from random and perturbed rollouts.

    Every episode draws an action mode (uniform, saturated, 5x out of bounds, or
    uniform with a constant bias) and a reset kick (none or Gaussian velocity
    noise of scale 0.5 to 3).
    """
    env = gymnasium.make(env_id)
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    mid, half = (high + low) / 2, (high - low) / 2
    keys = ("observation", "action", "next_observation", "terminated", "site_z", "post_z")
    data: dict[str, list] = {k: [] for k in keys}
    is_idp = env_id == "InvertedDoublePendulum-v5"
    if is_idp:
        kin_data = mujoco.MjData(env.unwrapped.model)
    t_episode = MAX_EPISODE_STEPS
    mode, bias, obs = "uniform", 0.0, None
    for _ in range(n_steps):
        if t_episode >= MAX_EPISODE_STEPS:
            mode = ACTION_MODES[rng.integers(len(ACTION_MODES))]
            bias = rng.uniform(-0.7, 0.7, size=low.shape)
            obs = _noisy_reset(env, rng, float(rng.choice([0.0, 0.5, 1.0, 3.0])))
            t_episode = 0
        u = rng.uniform(-1.0, 1.0, size=low.shape)
        if mode == "bang_bang":
            u = np.sign(u)
        elif mode == "large":
            u = 5.0 * u  # out of bounds: MuJoCo clamps the controls
        elif mode == "biased":
            u = np.clip(u + bias, -1.0, 1.0)
        action = (mid + half * u).astype(env.action_space.dtype)
        next_obs, _, terminated, truncated, _ = env.step(action)
        data["observation"].append(obs)
        data["action"].append(action)
        data["next_observation"].append(next_obs)
        data["terminated"].append(terminated)
        if is_idp:
            # What gymnasium tests (lagged kinematics) vs. the tip of the post-step qpos.
            data["site_z"].append(env.unwrapped.data.site_xpos[0][2])
            kin_data.qpos[:] = env.unwrapped.data.qpos
            mujoco.mj_kinematics(env.unwrapped.model, kin_data)
            data["post_z"].append(kin_data.site_xpos[0][2])
        obs = next_obs
        t_episode += 1
        if terminated or truncated:
            t_episode = MAX_EPISODE_STEPS
    env.close()
    return {k: np.asarray(v) for k, v in data.items()}


def _predict(fn, data: dict[str, np.ndarray]) -> np.ndarray:
    out = fn(
        torch.as_tensor(data["observation"]),
        torch.as_tensor(data["action"]),
        torch.as_tensor(data["next_observation"]),
    )
    assert out.dtype == torch.bool
    assert out.shape == (len(data["terminated"]), 1)
    return out.squeeze(-1).numpy()


@pytest.mark.parametrize("env_id", sorted(TERMINATING))
def test_agrees_with_gymnasium_on_every_transition(env_id):
    data = _rollouts(env_id)
    terminated = data["terminated"]
    # Both outcomes must be present, otherwise agreement would prove nothing.
    assert 0 < terminated.sum() < len(terminated) - 100, terminated.sum()
    fn = get_termination_fn(env_id)
    assert fn is TERMINATING[env_id]
    predicted = _predict(fn, data)
    if env_id == "InvertedDoublePendulum-v5":
        # Exact against the rule on the post-step qpos (what the observation encodes) ...
        np.testing.assert_array_equal(predicted, data["post_z"] <= 1.0)
        # ... and any disagreement with gymnasium must be explained by the site_xpos lag
        # (lagged and post-step tip heights on opposite sides of 1) and be rare.
        wrong = predicted != terminated
        straddles = (data["site_z"] <= 1.0) != (data["post_z"] <= 1.0)
        assert np.all(straddles[wrong])
        assert wrong.sum() <= 0.001 * len(terminated), wrong.sum()
        return
    wrong_idx = np.flatnonzero(predicted != terminated)
    assert wrong_idx.size == 0, (
        f"{wrong_idx.size} disagreements, first at {wrong_idx[:5]}: "
        f"next_obs={data['next_observation'][wrong_idx[:1]]}, terminated={terminated[wrong_idx[:1]]}"
    )


@pytest.mark.parametrize("env_id", sorted(TERMINATING))
def test_batch_shapes(env_id):
    data = _rollouts(env_id)
    fn = get_termination_fn(env_id)
    flat = _predict(fn, data)
    n = 2 * 3 * 4 * (len(flat) // 24)  # [B, M, H] = [2, 3, n / 6]
    obs, act, nxt = (
        torch.as_tensor(data[k][:n]) for k in ("observation", "action", "next_observation")
    )
    shape = (2, 3, n // 6)
    out = fn(obs.reshape(*shape, -1), act.reshape(*shape, -1), nxt.reshape(*shape, -1))
    assert out.shape == (*shape, 1)
    assert out.dtype == torch.bool
    np.testing.assert_array_equal(out.reshape(-1).numpy(), flat[:n])
    # A single transition (no batch dim) and a float32 batch also work.
    assert fn(obs[0], act[0], nxt[0]).shape == (1,)
    assert fn(obs.float(), act.float(), nxt.float()).shape == (n, 1)


@pytest.mark.parametrize("env_id", NEVER_TERMINATING)
def test_never_terminating_tasks(env_id):
    env = gymnasium.make(env_id)
    obs_dim = env.observation_space.shape[0]
    act_dim = env.action_space.shape[0]
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    observations, actions, next_observations = [], [], []
    for _ in range(100):
        action = env.action_space.sample()
        next_obs, _, terminated, truncated, _ = env.step(action)
        assert not terminated
        observations.append(obs)
        actions.append(action)
        next_observations.append(next_obs)
        obs = next_obs
    env.close()
    fn = get_termination_fn(env_id)
    assert fn is no_termination
    out = fn(*(torch.as_tensor(np.asarray(x)) for x in (observations, actions, next_observations)))
    assert out.shape == (100, 1) and out.dtype == torch.bool and not out.any()
    big = torch.as_tensor(rng.normal(size=(2, 3, 4, obs_dim)) * 1e3)
    out = fn(big, torch.zeros(2, 3, 4, act_dim), big)
    assert out.shape == (2, 3, 4, 1) and not out.any()


def test_none_gives_no_termination():
    assert get_termination_fn(None) is no_termination


def test_unknown_id_lists_known_ids():
    with pytest.raises(ValueError) as info:
        get_termination_fn("Hopper")  # no version-less alias
    message = str(info.value)
    assert "Hopper" in message
    known = known_termination_ids()
    assert known == sorted(known)
    assert set(TERMINATING) | set(NEVER_TERMINATING) <= set(known)
    assert ", ".join(repr(k) for k in known) in message


def test_wrong_type_raises():
    with pytest.raises(TypeError):
        get_termination_fn(3)


@pytest.mark.parametrize("env_id", sorted(TERMINATING))
def test_wrong_obs_dim_raises(env_id):
    fn = get_termination_fn(env_id)
    expected = OBS_DIMS[env_id]
    good = torch.zeros(5, expected)
    bad = torch.zeros(5, expected + 1)
    with pytest.raises(ValueError, match=rf"{expected}.*got {expected + 1}"):
        fn(good, torch.zeros(5, 1), bad)
    with pytest.raises(ValueError, match=rf"observation.*{expected}.*got {expected + 1}"):
        fn(bad, torch.zeros(5, 1), good)


def test_callable_returned_as_is():
    def my_fn(observation, action, next_observation):
        return next_observation[..., :1] > 0

    assert get_termination_fn(my_fn) is my_fn
    partial = functools.partial(hopper_termination, healthy_z_range=(0.5, 2.0))
    assert get_termination_fn(partial) is partial


def test_register_and_refuse_silent_overwrite():
    env_id = "TestOnlyTask-v0"
    assert env_id not in known_termination_ids()
    try:
        register_termination_fn(env_id, no_termination)
        assert get_termination_fn(env_id) is no_termination
        assert env_id in known_termination_ids()
        with pytest.raises(ValueError, match="already registered"):
            register_termination_fn(env_id, hopper_termination)
        assert get_termination_fn(env_id) is no_termination
        # Built-in ids are protected the same way.
        with pytest.raises(ValueError, match="already registered"):
            register_termination_fn("Hopper-v5", no_termination)
        assert get_termination_fn("Hopper-v5") is hopper_termination
        register_termination_fn(env_id, hopper_termination, overwrite=True)
        assert get_termination_fn(env_id) is hopper_termination
        with pytest.raises(TypeError):
            register_termination_fn("Other-v0", "not callable")
    finally:
        from torchrl_demorl.models import termination

        termination._REGISTRY.pop(env_id, None)


def test_hyperparameters_are_keyword_only_and_used():
    nxt = torch.zeros(1, 11)
    nxt[0, 0] = 0.6  # below the default 0.7 but above 0.5
    obs, act = torch.zeros(1, 11), torch.zeros(1, 3)
    assert hopper_termination(obs, act, nxt).item()
    assert not hopper_termination(obs, act, nxt, healthy_z_range=(0.5, 2.0)).item()
    with pytest.raises(TypeError):
        hopper_termination(obs, act, nxt, (-100.0, 100.0))


def test_device_follows_input():
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    for device in devices:
        for env_id, fn in TERMINATING.items():
            x = torch.zeros(2, OBS_DIMS[env_id], device=device)
            assert fn(x, torch.zeros(2, 1, device=device), x).device == x.device
        assert no_termination(x, x, x).device == x.device
