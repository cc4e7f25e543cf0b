"""Tests of the paper's robot tasks: the 2R leg (MuJoCo) and the TG quadruped (PyBullet)."""

from __future__ import annotations

import functools
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pybullet as p
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from torchrl_demorl.robots.leg2r import Leg2REnv, leg2r_termination
from torchrl_demorl.robots.quadruped import QuadrupedTGEnv, quadruped_termination
from torchrl_demorl.robots.registration import (
    LEG2R_ID,
    LEG2R_LINK_ID,
    LEG2R_LINK_V1_ID,
    LEG2R_LINK_V1_KWARGS,
    LEG2R_V1_ID,
    LEG2R_V1_KWARGS,
    QUADRUPED_TG_ID,
    register_envs,
)

# Warnings check_env may raise that are expected: unbounded observation spaces.
_EXPECTED_WARNINGS = ("infinity",)


@pytest.fixture(scope="module", autouse=True)
def _registered():
    register_envs()


@functools.cache
def _mujoco_can_render() -> bool:
    # Leg2REnv refuses (RuntimeError) where MuJoCo would abort the process (GLFW, no
    # display); other back-end failures raise too. mujoco is imported through leg2r
    # here, which picks EGL on headless machines unless MUJOCO_GL says otherwise.
    env = Leg2REnv(render_mode="rgb_array", width=8, height=8)
    try:
        env.reset(seed=0)
        env.render()
        return True
    except Exception:
        return False
    finally:
        env.close()


def _rollout(env, policy, steps, seed):
    """Run ``steps`` steps (stopping on termination); return per-step arrays and info."""
    obs, _ = env.reset(seed=seed)
    out = {"obs": [], "act": [], "next_obs": [], "reward": [], "terminated": []}
    info = {}
    for _ in range(steps):
        act = policy(obs)
        next_obs, reward, terminated, truncated, info = env.step(act)
        for key, value in zip(out, (obs, act, next_obs, reward, terminated)):
            out[key].append(value)
        obs = next_obs
        if terminated or truncated:
            break
    return {k: np.asarray(v) for k, v in out.items()}, info


def _check_env_strict(env, *, skip_render_check=False):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=skip_render_check)
    unexpected = [
        str(w.message)
        for w in caught
        if not any(s in str(w.message) for s in _EXPECTED_WARNINGS)
        and "gymnasium" in (w.filename or "")
    ]
    assert not unexpected, unexpected


# ---------------------------------------------------------------- API conformance
def test_leg_passes_gymnasium_check_env():
    env = gym.make(LEG2R_ID).unwrapped
    _check_env_strict(env, skip_render_check=not _mujoco_can_render())
    env.close()


def test_quadruped_passes_gymnasium_check_env():
    env = gym.make(QUADRUPED_TG_ID).unwrapped
    _check_env_strict(env)
    env.close()


@pytest.mark.parametrize("env_id", [LEG2R_ID, QUADRUPED_TG_ID])
def test_torchrl_check_env_specs(env_id):
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    env = GymEnv(env_id)
    check_env_specs(env, seed=0)
    assert env.observation_spec["observation"].shape[-1] == (12 if env_id == LEG2R_ID else 14)
    env.close()


def test_register_envs_is_idempotent_and_registers_terminations():
    from torchrl_demorl.models.termination import get_termination_fn

    ids = [LEG2R_ID, LEG2R_V1_ID, QUADRUPED_TG_ID, LEG2R_LINK_ID, LEG2R_LINK_V1_ID]
    assert register_envs() == register_envs() == ids
    assert gym.spec(LEG2R_ID).max_episode_steps == gym.spec(LEG2R_V1_ID).max_episode_steps == 1000
    assert gym.spec(LEG2R_V1_ID).kwargs == LEG2R_V1_KWARGS
    # v1 never ends early: its termination (built from its kwargs) never fires
    assert not get_termination_fn(LEG2R_V1_ID)(None, None, torch.ones(4, 18)).any()
    assert gym.spec(QUADRUPED_TG_ID).max_episode_steps == 1000
    assert get_termination_fn(LEG2R_ID) is leg2r_termination
    assert get_termination_fn(QUADRUPED_TG_ID) is quadruped_termination
    assert get_termination_fn(LEG2R_LINK_ID) is leg2r_termination
    # Leg2RLink-v1 is Leg2R-v1 behind the link: its observation, reward unit and rule
    assert gym.spec(LEG2R_LINK_V1_ID).max_episode_steps == 1000
    assert gym.spec(LEG2R_LINK_V1_ID).kwargs == LEG2R_LINK_V1_KWARGS
    assert not get_termination_fn(LEG2R_LINK_V1_ID)(None, None, torch.ones(4, 18)).any()
    env = gym.make(LEG2R_ID)
    _, _ = env.reset(seed=0)
    truncated = False
    for _ in range(1000):
        *_, terminated, truncated, _ = env.step(np.zeros(2, np.float32))
        assert not terminated
    assert truncated  # time limit only
    env.close()


# ---------------------------------------------------------------- 2R leg
def test_leg_pd_on_ik_tracks_and_zero_torque_does_not():
    env = Leg2REnv()
    pd, _ = _rollout(env, env.pd_action, 1000, seed=0)
    zero, _ = _rollout(env, lambda o: np.zeros(2, np.float32), 1000, seed=0)
    assert pd["reward"].mean() >= 0.8, pd["reward"].mean()
    assert zero["reward"].mean() < 0.3, zero["reward"].mean()
    # Tracking error in metres, for the record: PD within a few millimetres.
    err = np.linalg.norm(pd["next_obs"][:, 4:6] - pd["next_obs"][:, 8:10], axis=-1)
    assert err.mean() < 0.005
    env.close()


def test_leg_control_substeps_hold_the_torque_and_advance_the_path_clock():
    fast, slow = Leg2REnv(), Leg2REnv(control_substeps=5)
    assert slow.control_rate == pytest.approx(100.0) and fast.control_rate == pytest.approx(500.0)
    fast.reset(seed=0), slow.reset(seed=0)
    action = np.array([0.3, -0.2], np.float32)
    for _ in range(5):
        fast_obs, *_ = fast.step(action)
    slow_obs, _, _, _, info = slow.step(action)
    # one held 100 Hz step is five 500 Hz steps of the same torque, desired path included
    np.testing.assert_allclose(slow_obs, fast_obs, atol=1e-6)
    assert info["time"] == pytest.approx(0.01)


def test_leg_max_torque_scales_the_action_and_is_bounded_by_the_motors():
    full, small = Leg2REnv(), Leg2REnv(max_torque=1.0)
    full.reset(seed=0), small.reset(seed=0)
    a, *_ = full.step(np.array([1 / 3, -1 / 3], np.float32))
    b, *_ = small.step(np.array([1.0, -1.0], np.float32))
    np.testing.assert_allclose(a, b, atol=1e-6)  # 1 N·m either way
    with pytest.raises(ValueError, match=r"max_torque\[0\] \(N·m\)"):
        Leg2REnv(max_torque=4.0)  # above the motors' 3 N·m peak


def test_leg_tracking_features_are_the_scaled_error_and_the_phase():
    from torchrl_demorl.robots.leg2r import LEG2R_OBS_LAYOUT, LEG2R_TRACKING_LAYOUT

    env = Leg2REnv(tracking_features=True, position_scale=50.0, velocity_scale=5.0)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (len(LEG2R_OBS_LAYOUT) + len(LEG2R_TRACKING_LAYOUT),)
    assert env.observation_space.shape == obs.shape
    for _ in range(30):
        obs, *_ = env.step(env.pd_action(obs))
    np.testing.assert_allclose(obs[12:14], 50.0 * (obs[8:10] - obs[4:6]), atol=1e-5)
    np.testing.assert_allclose(obs[14:16], 5.0 * (obs[10:12] - obs[6:8]), atol=1e-4)
    phase = 2 * np.pi * 30 * env.dt / env.period
    np.testing.assert_allclose(obs[16:18], [np.sin(phase), np.cos(phase)], atol=1e-6)


def test_leg_v1_pd_reference_tracks_at_100_hz():
    # Leg2R-v1's rate: the PD reference's gains for it track within a few millimetres
    env = gym.make("torchrl_demorl/Leg2R-v1").unwrapped
    assert env.control_rate == pytest.approx(100.0)
    pd, _ = _rollout(env, env.pd_action, 1000, seed=0)
    err = np.linalg.norm(pd["next_obs"][40:, 4:6] - pd["next_obs"][40:, 8:10], axis=-1)
    assert err.mean() < 0.004, err.mean()
    zero, _ = _rollout(env, lambda o: np.zeros(2, np.float32), 1000, seed=0)
    assert pd["reward"].mean() > 0.6 > 5 * zero["reward"].mean()


def test_leg_pd_is_robust_to_domain_randomisation():
    env = Leg2REnv(randomize=True)
    pd, _ = _rollout(env, env.pd_action, 500, seed=3)
    assert pd["reward"].mean() >= 0.8
    env.close()


def test_leg_reward_units_discriminate():
    env = Leg2REnv()
    obs = np.zeros(12, np.float32)
    assert env.reward_from_observation(obs) == pytest.approx(1.0)
    obs[4] = 0.01  # 1 cm position error costs exp(-1) of the position term
    assert env.reward_from_observation(obs) == pytest.approx(0.8 * np.exp(-1) + 0.2)
    obs[4], obs[6] = 0.0, 0.1  # 0.1 m/s velocity error costs exp(-1) of the velocity term
    assert env.reward_from_observation(obs) == pytest.approx(0.8 + 0.2 * np.exp(-1))
    env.close()


def test_leg_kinematics_match_mujoco():
    import mujoco

    env = Leg2REnv()
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    for _ in range(50):
        obs, *_ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
    # mj_step leaves kinematics of the step's start; recompute them for the final state.
    mujoco.mj_forward(env.model, env.data)
    site_vel = np.zeros(6)
    mujoco.mj_objectVelocity(
        env.model, env.data, mujoco.mjtObj.mjOBJ_SITE, env._foot_site, site_vel, 0
    )
    site = env.data.site_xpos[env._foot_site]
    np.testing.assert_allclose(obs[4:6], site[[0, 2]], atol=1e-5)
    np.testing.assert_allclose(obs[6:8], site_vel[[3, 5]], atol=1e-4)
    # IK inverts FK on the whole desired path, velocities included.
    p_d, v_d = env.desired_state(np.linspace(0, env.period, 50))
    q, dq = env.inverse_kinematics(p_d, v_d)
    p_fk, v_fk = env.forward_kinematics(q, dq)
    np.testing.assert_allclose(p_fk, p_d, atol=1e-9)
    np.testing.assert_allclose(v_fk, v_d, atol=1e-9)
    assert (q[:, 1] <= 0).all() and (q[:, 1] >= -2.6).all()
    env.close()


def test_leg_desired_path_is_the_configured_semi_ellipse():
    env = Leg2REnv(centre=(0.01, -0.2), semi_axes=(0.05, 0.03), period=0.8)
    p_d, _ = env.desired_state(np.linspace(0, 0.8, 801))
    assert p_d[:, 0].min() == pytest.approx(-0.04) and p_d[:, 0].max() == pytest.approx(0.06)
    assert p_d[:, 1].min() == pytest.approx(-0.2) and p_d[:, 1].max() == pytest.approx(-0.17)
    # Periodic.
    np.testing.assert_allclose(env.desired_state(0.1)[0], env.desired_state(0.9)[0], atol=1e-12)
    env.close()


def test_leg_domain_randomisation_off_by_default_and_seeded():
    env = Leg2REnv()
    env.reset(seed=0)
    nominal = env.model.body_mass.copy()
    env.reset(seed=1)
    np.testing.assert_array_equal(env.model.body_mass, nominal)
    rand = Leg2REnv(randomize=True, mass_scale_range=(0.5, 1.5))
    rand.reset(seed=0)
    m0, g0 = rand.model.body_mass.copy(), rand.model.actuator_gear[:, 0].copy()
    rand.reset(seed=1)
    assert not np.allclose(rand.model.body_mass, m0)
    assert not np.allclose(rand.model.actuator_gear[:, 0], g0)
    rand.reset(seed=0)
    np.testing.assert_array_equal(rand.model.body_mass, m0)
    assert (
        (rand.model.body_mass[1:3] >= 0.5 * nominal[1:3])
        & (rand.model.body_mass[1:3] <= 1.5 * nominal[1:3])
    ).all()
    env.close()
    rand.close()


def test_leg_render_rgb_array():
    if not _mujoco_can_render():
        pytest.skip("no OpenGL back-end for MuJoCo (try MUJOCO_GL=egl or osmesa)")
    env = Leg2REnv(render_mode="rgb_array", width=96, height=64)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (64, 96, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.close()
    env.close()  # closing twice is allowed


# ---------------------------------------------------------------- quadruped
def test_quadruped_tg_walks_forward_and_random_modulations_do_worse():
    env = QuadrupedTGEnv()
    steps = int(round(10.0 / env.dt))  # 10 s of sim time
    zero, info = _rollout(env, lambda o: np.zeros(16, np.float32), steps, seed=0)
    assert len(zero["reward"]) == steps and not zero["terminated"].any()
    assert info["x"] > 1.0, info  # metres forward in 10 s
    assert abs(info["y"]) < 0.5, info
    assert (zero["next_obs"][:, 11] > 0.2).all()  # torso stays up
    zero_return = zero["reward"].sum()
    rng = np.random.default_rng(0)
    for seed in range(2):
        rand, rinfo = _rollout(
            env, lambda o: rng.uniform(-1, 1, 16).astype(np.float32), steps, seed=seed
        )
        fell = bool(rand["terminated"].any())
        assert fell or rand["reward"].sum() < 0.5 * zero_return, (fell, rand["reward"].sum())
        assert rinfo["x"] < info["x"]
    env.close()


def test_quadruped_leg_ik_matches_pybullet():
    env = QuadrupedTGEnv(init_noise=0.0)
    env.reset(seed=0)
    cid, robot = env._client, env._robot
    feet = env.foot_targets(0.07) + np.array([0.01, -0.01, 0.02])  # swing and stance poses
    q = env.leg_inverse_kinematics(feet).reshape(12)
    p.resetBasePositionAndOrientation(robot, [0, 0, 1], [0, 0, 0, 1], physicsClientId=cid)
    for j, qj in zip(env._joints, q):
        p.resetJointState(robot, j, qj, 0.0, physicsClientId=cid)
    base = np.array(p.getBasePositionAndOrientation(robot, physicsClientId=cid)[0])
    toes = np.array([p.getLinkState(robot, t, physicsClientId=cid)[4] for t in env._toes])
    np.testing.assert_allclose(toes - base - env._hip_pos, feet, atol=1e-6)
    env.close()


def test_termination_functions_agree_with_envs():
    # Rollouts that exercise every clause of the fall rule, plus plain walking:
    # random modulations tip the torso over in roll on a side slope and in pitch
    # on a steep uphill; motors too weak to hold the torso collapse it in height.
    scenarios = [
        ({}, "zero", 100),
        ({"terrain": "slope", "slope_roll": 0.2, "slope_pitch": -0.2}, "random", 100),
        ({"terrain": "slope", "slope_pitch": -0.3}, "random", 100),
        ({"kp": 5.0, "kd": 0.5}, "zero", 50),
    ]
    rng = np.random.default_rng(1)
    transitions = []
    for kwargs, policy, steps in scenarios:
        env = QuadrupedTGEnv(**kwargs)
        act = (
            (lambda o: np.zeros(16, np.float32))
            if policy == "zero"
            else (lambda o: rng.uniform(-1, 1, 16).astype(np.float32))
        )
        for seed in range(2):
            transitions.append(_rollout(env, act, steps, seed=seed)[0])
        env.close()
    data = {k: np.concatenate([t[k] for t in transitions]) for k in transitions[0]}
    fallen = data["next_obs"][data["terminated"]]
    assert (np.abs(fallen[:, 0]) > 0.8).any(), "no roll fall seen"
    assert (np.abs(fallen[:, 1]) > 0.8).any(), "no pitch fall seen"
    assert (fallen[:, 11] < 0.15).any(), "no height collapse seen"
    pred = quadruped_termination(
        torch.as_tensor(data["obs"]),
        torch.as_tensor(data["act"]),
        torch.as_tensor(data["next_obs"]),
    )
    assert pred.shape == (len(data["obs"]), 1) and pred.dtype == torch.bool
    np.testing.assert_array_equal(pred.squeeze(-1).numpy(), data["terminated"])
    # Batched over extra leading dims.
    batched = quadruped_termination(
        None, None, torch.as_tensor(data["next_obs"]).reshape(-1, 1, 14)
    )
    assert batched.shape == (len(data["obs"]), 1, 1)
    np.testing.assert_array_equal(batched.reshape(-1).numpy(), data["terminated"])

    leg = Leg2REnv()
    rng = np.random.default_rng(0)
    roll, _ = _rollout(leg, lambda o: rng.uniform(-1, 1, 2).astype(np.float32), 300, seed=0)
    pred = leg2r_termination(
        torch.as_tensor(roll["obs"]),
        torch.as_tensor(roll["act"]),
        torch.as_tensor(roll["next_obs"]),
    )
    np.testing.assert_array_equal(pred.squeeze(-1).numpy(), roll["terminated"])
    assert not pred.any()
    leg.close()


def test_quadruped_slope_from_options_and_observation():
    env = QuadrupedTGEnv(terrain="slope", slope_pitch=0.1)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs[9:11], [0.0, 0.1], atol=1e-6)
    np.testing.assert_allclose(obs[:2], [0.0, 0.1], atol=0.03)  # torso aligned with the slope
    assert 0.25 < obs[11] < 0.35  # standing height above the plane
    obs, _ = env.reset(seed=0, options={"slope_roll": -0.15, "slope_pitch": 0.0})
    np.testing.assert_allclose(obs[9:11], [-0.15, 0.0], atol=1e-6)
    assert 0.25 < obs[11] < 0.35
    with pytest.raises(ValueError, match="slope"):
        env.reset(options={"slope_pitch": 1.0})
    with pytest.raises(ValueError, match="valid"):
        env.reset(options={"friction": 1.0})
    env.close()


def test_quadruped_draws_slopes_and_dynamics_per_episode_from_its_seed():
    import pybullet as pb

    ranges = {"mass": 0.2, "friction": 0.3, "motor_strength": 0.2}
    env = QuadrupedTGEnv(terrain="slope", slope_range=0.1, dynamics_randomization=ranges)
    draws = []
    for seed in (3, 3, 4):
        obs, _ = env.reset(seed=seed)
        draws.append((env.slope.copy(), dict(env.dynamics_scales)))
        np.testing.assert_allclose(obs[9:11], env.slope, atol=1e-6)  # observed as drawn
    assert np.array_equal(draws[0][0], draws[1][0]) and draws[0][1] == draws[1][1]
    assert not np.array_equal(draws[0][0], draws[2][0]) and draws[0][1] != draws[2][1]
    for slope, scales in draws:
        assert (np.abs(slope) <= 0.1).all()
        assert all(abs(scales[k] - 1) <= w for k, w in ranges.items())
    # the draws act on the robot: the base mass, the toes' friction, the motors' gains
    mass = pb.getDynamicsInfo(env._robot, -1, physicsClientId=env._client)[0]
    np.testing.assert_allclose(mass, env._nominal_masses[0] * scales["mass"], rtol=1e-6)
    friction = pb.getDynamicsInfo(env._robot, env._toes[0], physicsClientId=env._client)[1]
    np.testing.assert_allclose(friction, scales["friction"], rtol=1e-6)
    np.testing.assert_allclose(env.kp, 150.0 * scales["motor_strength"])
    env.close()
    # nothing enabled: no draws, the nominal robot, the same seeded episode as before
    plain, zeroed = QuadrupedTGEnv(), QuadrupedTGEnv(dynamics_randomization={"mass": 0.0})
    a, _ = _rollout(plain, lambda o: np.zeros(16, np.float32), 20, seed=0)
    b, _ = _rollout(zeroed, lambda o: np.zeros(16, np.float32), 20, seed=0)
    np.testing.assert_array_equal(a["next_obs"], b["next_obs"])
    assert set(zeroed.dynamics_scales.values()) == {1.0}
    plain.close()
    zeroed.close()


def test_quadruped_render_rgb_array():
    env = QuadrupedTGEnv(render_mode="rgb_array", width=64, height=48)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.close()
    env.close()


# ---------------------------------------------------------------- bad arguments
@pytest.mark.parametrize(
    ("factory", "kwargs", "match"),
    [
        (Leg2REnv, {"period": -1.0}, r"period \(seconds\) must lie in \(0.0, inf\); got -1.0"),
        (Leg2REnv, {"semi_axes": (0.06, 0.0)}, "semi_axes"),
        (Leg2REnv, {"centre": (0.0, -0.4)}, "reachable workspace"),
        (Leg2REnv, {"mass_scale_range": (1.2, 0.8)}, "mass_scale_range"),
        (Leg2REnv, {"render_mode": "human"}, "valid choices: None, 'rgb_array'"),
        (Leg2REnv, {"max_torque": (0.5, 0.5, 0.5)}, "one per joint \\(hip, knee\\)"),
        (
            QuadrupedTGEnv,
            {"terrain": "ice"},
            "unknown terrain 'ice'; valid choices: 'flat', 'slope'",
        ),
        (QuadrupedTGEnv, {"slope_pitch": 0.1}, "terrain='slope'"),
        (QuadrupedTGEnv, {"terrain": "slope", "slope_roll": 0.9}, r"within \[-0.4, 0.4\]"),
        (QuadrupedTGEnv, {"gait_period": 0.0}, "gait_period must be > 0"),
        (QuadrupedTGEnv, {"sim_frequency": 1001}, "multiple"),
        (QuadrupedTGEnv, {"slope_range": 0.1}, "slope_range .* needs terrain='slope'"),
        (QuadrupedTGEnv, {"terrain": "slope", "slope_range": 0.5}, r"slope_range \(rad\)"),
        (
            QuadrupedTGEnv,
            {"dynamics_randomization": {"inertia": 0.1}},
            "valid choices: 'mass', 'friction', 'motor_strength'",
        ),
        (
            QuadrupedTGEnv,
            {"dynamics_randomization": {"mass": 1.0}},
            r"dynamics_randomization\['mass'\]",
        ),
        (QuadrupedTGEnv, {"render_mode": "human"}, "valid choices: None, 'rgb_array'"),
    ],
)
def test_bad_arguments_raise_one_clear_value_error(factory, kwargs, match):
    with pytest.raises(ValueError, match=match):
        factory(**kwargs)


def test_bad_arguments_through_gymnasium_make():
    with pytest.raises(ValueError, match="valid choices: 'flat', 'slope'"):
        gym.make(QUADRUPED_TG_ID, terrain="stairs")
    with pytest.raises(ValueError, match="period"):
        gym.make(LEG2R_ID, period=-0.5)


@pytest.mark.parametrize(
    "factory, size, owner",
    [(Leg2REnv, 2, "Leg2REnv.step"), (QuadrupedTGEnv, 16, "QuadrupedTGEnv.step")],
)
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_robot_envs_refuse_non_finite_actions(factory, size, owner, bad):
    env = factory()
    try:
        env.reset(seed=0)
        action = np.zeros(size, np.float32)
        action[size - 1] = bad
        with pytest.raises(ValueError, match=f"{owner} got a non-finite action"):
            env.step(action)
        # A finite action still steps (the refusal left the simulator usable).
        obs, *_ = env.step(np.zeros(size, np.float32))
        assert np.isfinite(obs).all()
    finally:
        env.close()


def test_model_env_and_planner_import_no_simulator_and_register_nothing():
    # A fresh interpreter: this test process has imported the robots already.
    # torchrl.envs itself imports mujoco (torchrl.envs.custom.mujoco), so the check is
    # that our model-side packages add no simulator module beyond what torchrl loads.
    code = """
import sys
import torchrl.envs, torchrl.collectors, torchrl.objectives
before = set(sys.modules)
import gymnasium as gym
import torchrl_demorl.envs, torchrl_demorl.planners, torchrl_demorl.models
import torchrl_demorl.collectors, torchrl_demorl.data, torchrl_demorl.objectives
added = set(sys.modules) - before
print(sorted(m for m in added if m.split(".")[0] in ("mujoco", "pybullet", "pybullet_data")))
print(sorted(m for m in sys.modules if m.startswith("torchrl_demorl.robots")))
print(sorted(k for k in gym.registry if k.startswith("torchrl_demorl/")))
print("pybullet" in sys.modules)
"""
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    ).stdout.splitlines()[-4:]
    assert out == ["[]", "[]", "[]", "False"], out
