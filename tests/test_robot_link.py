"""Hardware-in-the-loop: the robot link against the reference server in a subprocess on 127.0.0.1.

Every loop here is bounded in steps and time, and every server stops by itself
(``idle_exit``, ``max_duration``) if a test dies before stopping it.
"""

from __future__ import annotations

import functools
import os
import threading
import time

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import multiprocessing as mp
from torchrl.envs.utils import check_env_specs

from torchrl_demorl.data import DiskTransitionLog, DiskTransitionReader
from torchrl_demorl.robots import (
    LEG2R_LINK_ID,
    LEG2R_LINK_V1_ID,
    LEG2R_V1_ID,
    LEG2R_V1_KWARGS,
    Leg2REnv,
)
from torchrl_demorl.robots.link import (
    Leg2RRobotServer,
    MessageKind,
    Packet,
    PacketFilter,
    RobotLinkClient,
    RobotLinkTimeout,
    StateFlags,
    decode,
    encode,
    link_task_kwargs,
    start_server_process,
)
from torchrl_demorl.robots.link.acting import SharedPolicyWeights, run_acting_loop
from torchrl_demorl.robots.link.client import make_leg2r_link_torchrl_env

WATCHDOG = 0.1  # s (a loaded 2-core machine stalls the server for up to ~0.1 s)
# Staleness bound of these tests' server and clients: staleness has its own unit test, and
# here a stalled server must not turn the raw clients' (never resent) commands stale.
MAX_AGE = 0.5  # s
MAX_TORQUE = 0.8  # fraction of peak: distinguishable from the client's [-1, 1] clip
OBS, ACT = 12, 2


@pytest.fixture(scope="module")
def server():
    # idle_exit: it waits while the v1 server's tests run (``robot``)
    with start_server_process(
        watchdog=WATCHDOG,
        max_torque=MAX_TORQUE,
        max_age=MAX_AGE,
        idle_exit=120.0,
        max_duration=600.0,
    ) as running:
        yield running


#: Per link task: the link's gymnasium id, the server's model, the observation size.
TASKS = {
    "v0": (LEG2R_LINK_ID, {}, 12),
    "v1": (LEG2R_LINK_V1_ID, link_task_kwargs("v1")["env_kwargs"], 18),
}


@pytest.fixture(scope="module", params=sorted(TASKS))
def robot(request, server):
    """The reference server of each link task (v0: the module's ``server``), with its
    ``task``, ``env_id`` and ``obs_dim`` attached: the safety tests run against both."""
    env_id, env_kwargs, obs_dim = TASKS[request.param]
    if request.param == "v0":
        running = server
    else:
        running = start_server_process(
            watchdog=WATCHDOG,
            max_torque=MAX_TORQUE,
            max_age=MAX_AGE,
            idle_exit=20.0,
            max_duration=240.0,
            env_kwargs=env_kwargs,
        )
    running.task, running.env_id, running.obs_dim = request.param, env_id, obs_dim
    yield running
    if running is not server:
        running.stop()


def _client(server) -> RobotLinkClient:
    obs = getattr(server, "obs_dim", OBS)
    return RobotLinkClient(*server.address, observation_dim=obs, action_dim=ACT, max_age=MAX_AGE)


def _states_for(client, seconds: float):
    """Every valid state received during ``seconds`` (no commands sent)."""
    out, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            out.append((time.monotonic(), client.wait_state(min_ack=0, timeout=0.05)))
        except RobotLinkTimeout:
            pass
    return out


# ---------------------------------------------------------------- protocol (in-process)
def test_packets_round_trip_and_every_malformation_has_its_counter():
    packet = Packet(MessageKind.STATE, seq=9, sent_time=1.5, payload=np.arange(14), ack=4,
                    echo_time=1.25, flags=int(StateFlags.WATCHDOG), session=77)  # fmt: skip
    back = decode(encode(packet))
    assert (back.kind, back.seq, back.ack, back.session, back.flags) == (
        MessageKind.STATE, 9, 4, 77, int(StateFlags.WATCHDOG))  # fmt: skip
    assert back.sent_time == 1.5 and back.echo_time == 1.25
    np.testing.assert_array_equal(back.payload, np.arange(14, dtype=np.float32))

    good = encode(Packet(MessageKind.COMMAND, seq=1, sent_time=0.0, payload=[0.1, 0.2]))
    flipped = bytearray(good)
    flipped[50] ^= 0xFF  # a payload bit: only the checksum can tell
    wrong_version = bytearray(good)
    wrong_version[4] = 99
    nan = encode(Packet(MessageKind.COMMAND, seq=1, sent_time=0.0, payload=[np.nan, 0]))
    cases = {
        "truncated": good[:-3],
        "bad_magic": b"XXXX" + good[4:],
        "bad_version": bytes(wrong_version),
        "bad_checksum": bytes(flipped),
        "bad_length": good + b"\x00",
        "non_finite": nan,
    }
    for reason, data in cases.items():
        f = PacketFilter([MessageKind.COMMAND])
        assert f.accept(data, receive_time=0.0) is None, reason
        assert f.counts[reason] == 1 and f.rejected == 1, (reason, f.counts)


def test_filter_rejects_duplicate_out_of_order_stale_and_foreign_packets():
    f = PacketFilter(
        [MessageKind.COMMAND, MessageKind.RESET],
        payload_sizes={MessageKind.COMMAND: 2},
        max_age=0.05,
        session_starters=[MessageKind.RESET],
    )

    def cmd(seq, sent, session=1, payload=(0.0, 0.0), kind=MessageKind.COMMAND):
        return encode(Packet(kind, seq=seq, sent_time=sent, payload=payload, session=session))

    assert f.accept(cmd(1, 10.0), receive_time=10.001) is not None
    assert f.accept(cmd(1, 10.0), receive_time=10.002) is None  # replayed: duplicate
    assert f.accept(cmd(3, 10.01), receive_time=10.011) is not None
    assert f.accept(cmd(2, 10.005), receive_time=10.012) is None  # overtaken: out of order
    assert f.accept(cmd(4, 10.02), receive_time=10.2) is None  # 180 ms late: stale
    assert f.accept(cmd(5, 10.3, session=2), receive_time=10.301) is None  # other client
    assert f.accept(cmd(6, 10.3, payload=(0.0,)), receive_time=10.301) is None
    assert f.accept(encode(Packet(MessageKind.STATE, seq=7, sent_time=10.3)), receive_time=10.3) is None  # fmt: skip
    # A reset from a new session (a restarted client) starts a new sequence.
    assert f.accept(cmd(1, 10.4, session=2, payload=(), kind=MessageKind.RESET), receive_time=10.401)  # fmt: skip
    assert f.accept(cmd(2, 10.41, session=2), receive_time=10.411) is not None
    expected = {"accepted": 4, "duplicate": 1, "out_of_order": 1, "stale": 1,
                "wrong_session": 1, "bad_payload_size": 1, "unexpected_kind": 1}  # fmt: skip
    assert {k: v for k, v in f.counts.items() if v} == expected


# ---------------------------------------------------------------- against the server
def test_full_episodes_through_the_link_track_like_the_simulator(robot):
    # PD on the IK of the desired path, closed over the link at the policy's rate (500 Hz
    # for v0, 100 Hz for v1): it must track as in the simulator (0.97 per step there for
    # v0, 0.90 for v1 in its 3 cm unit), i.e. the link keeps the loop real-time.
    pd = Leg2REnv(**TASKS[robot.task][1])
    env = gym.make(robot.env_id, port=robot.port, max_episode_steps=300, timeout=1.0)
    try:
        for _ in range(2):
            obs, _ = env.reset()
            rewards, truncated, steps = [], False, 0
            while not truncated:
                obs, reward, terminated, truncated, info = env.step(pd.pd_action(obs))
                assert not terminated
                rewards.append(reward)
                steps += 1
            assert steps == 300
            assert np.mean(rewards[100:]) > 0.8, np.mean(rewards[100:])
        latency = env.unwrapped.latency_stats()
        # v0: a state every 2 ms tick; v1: the state closing the command's 10 ms window
        bound_ms = {"v0": 10.0, "v1": 20.0}[robot.task]  # v1: two policy periods
        assert latency["count"] == 600 and latency["p50_ms"] < bound_ms, latency
        if robot.task == "v1":
            assert latency["p50_ms"] > 2.0, latency  # not the next tick's state: the window's
    finally:
        env.close()
    pd.close()


def test_torchrl_gymenv_over_the_link_crosses_episode_boundaries(server):
    env = make_leg2r_link_torchrl_env(port=server.port, max_episode_steps=60, timeout=1.0)
    try:
        check_env_specs(env)
        rollout = env.rollout(130, break_when_any_done=False)
        assert rollout.batch_size == torch.Size([130])
        assert int(rollout["next", "truncated"].sum()) == 2  # steps 60 and 120
        assert torch.isfinite(rollout["next", "observation"]).all()
    finally:
        env.close()


def test_a_v1_link_episode_runs_at_the_policy_rate_with_leg2r_v1_specs():
    """Leg2RLink-v1 (``task=leg2r_link``): the server's 500 Hz torque loop sends a state every
    5 ticks on a fixed grid, so an episode steps at 100 Hz in the robot's time (the path's
    phase advances 10 ms per step, or whole periods more where a loaded client missed a
    window, each counted by the server) and in wall time, with Leg2R-v1's specs."""
    from torchrl.envs import GymEnv

    steps = 150
    in_process = GymEnv(LEG2R_V1_ID, device="cpu")
    with start_server_process(
        **link_task_kwargs("v1"), idle_exit=10.0, max_duration=120.0
    ) as v1:  # the v1 task's own budgets: watchdog 30 ms, staleness 20 ms
        env = make_leg2r_link_torchrl_env(
            env_id=LEG2R_LINK_V1_ID, port=v1.port, max_episode_steps=steps, timeout=1.0
        )
        try:
            for key in ("observation_spec", "action_spec", "reward_spec", "done_spec"):
                assert getattr(env, key) == getattr(in_process, key), key
            assert env.observation_spec["observation"].shape == (18,)
            check_env_specs(env)
            pd = Leg2REnv(**LEG2R_V1_KWARGS)

            def policy(td):
                return td.set("action", torch.as_tensor(pd.pd_action(td["observation"].numpy())))

            td = env.reset()  # the reset routine first: the wall clock times steps only
            began = time.monotonic()
            rollout = env.rollout(steps, policy, auto_reset=False, tensordict=td)
            elapsed = time.monotonic() - began
            link_env = env._env.unwrapped
            robot_stats = link_env.client.stats()
        finally:
            env.close()
        final = v1.stop()
    in_process.close()
    assert rollout.batch_size == torch.Size([steps])
    assert bool(rollout["next", "truncated"][-1]) and not rollout["next", "done"][:-1].any()
    # the robot's clock: the phase (sin, cos: the last two entries) advances whole policy
    # periods on the server's fixed grid, never a stretched step; a step whose command missed
    # its window (a loaded machine) comes back one grid state later, counted by the server
    obs = torch.cat([rollout["observation"][:1], rollout["next", "observation"]]).double()
    phase = torch.atan2(obs[:, 16], obs[:, 17])
    periods = torch.remainder(phase.diff(), 2 * torch.pi) / (2 * torch.pi * 0.01 / 0.5)
    torch.testing.assert_close(periods, periods.round(), atol=1e-3, rtol=0)
    extra = periods.round().long() - 1
    assert (extra >= 0).all() and (extra == 0).float().mean() > 0.5, extra
    assert int(extra.sum()) <= final["missed_windows"], (int(extra.sum()), final)
    # the wall clock: never faster than the robot's 100 Hz; a loaded 2-core machine slows it
    assert steps * 0.01 * 0.9 < elapsed < steps * 0.01 * 4, elapsed
    assert robot_stats["states"] >= steps and final["ticks"] >= 5 * final["states"] - 5
    # the PD reference tracks through the link (0.22 cm in the simulator, 0.23 cm through the
    # link on a quiet machine; 1.2 cm measured beside four learning runs on 2 cores, where its
    # commands come late; zero torque: 10.2 cm)
    error = rollout["next", "observation"][20:, 4:6] - rollout["next", "observation"][20:, 8:10]
    assert float(error.norm(dim=-1).mean()) < 0.02
    latency = link_env.latency_stats()
    assert latency["count"] >= steps and latency["p50_ms"] < 12.0, latency  # + check_env_specs


def test_a_v1_server_holds_each_command_for_its_window_and_flags_late_ones():
    """In-process (no sockets timing): a command held over the 5-tick window gives exactly
    Leg2R-v1's step; one that came a tick late is flagged and counted."""
    server = Leg2RRobotServer(port=0, **link_task_kwargs("v1"), idle_exit=1.0, max_duration=10.0)
    assert (server.hold_ticks, server.policy_hz, server.obs_dim) == (5, 100.0, 18)
    thread = threading.Thread(target=server.run)
    thread.start()
    client = RobotLinkClient(server.host, server.port, observation_dim=18, action_dim=2)
    try:
        client.reset(timeout=5.0)
        seq = client.command([0.3, -0.2])
        state = client.wait_state(min_ack=seq, timeout=1.0)
        np.testing.assert_allclose(state.payload[18:], [0.3, -0.2], atol=1e-6)
        flagged = 0
        for _ in range(10):  # answer each state 2.5 ticks (5 ms) late
            time.sleep(0.005)
            seq = client.command([0.1, 0.0])
            state = client.wait_state(min_ack=seq, timeout=1.0)
            flagged += bool(state.flags & StateFlags.LATE_COMMAND)
            np.testing.assert_allclose(state.payload[18:], [0.1, 0.0], atol=1e-6)
        stats = client.stats()
    finally:
        client.close()
        server.stop()
        thread.join()
    # a server stalled past the command's arrival applies it on its window's first tick (not
    # late for the robot): on a loaded machine some go unflagged
    assert flagged >= 5 and stats["late_commands"] >= flagged, (flagged, stats)
    assert stats["states"] * 5 <= stats["ticks"] + 5


def test_garbage_truncated_and_replayed_packets_are_rejected_counted_and_not_acted_on(robot):
    client, OBS = _client(robot), robot.obs_dim
    try:
        client.reset(timeout=5.0)
        before = client.stats()
        big = client.command([0.7, 0.0])
        client.wait_state(min_ack=big, timeout=0.5)
        replay = encode(
            Packet(MessageKind.COMMAND, big, time.monotonic(), [0.7, 0.0], client.session)
        )  # fmt: skip  (the same seq as `big`)
        small = client.command([0.1, 0.0])
        client.wait_state(min_ack=small, timeout=0.5)
        rng = np.random.default_rng(0)
        for _ in range(3):
            client.send_raw(rng.bytes(64))  # garbage
        for _ in range(2):
            client.send_raw(replay[:-7])  # truncated
        client.send_raw(replay)  # replayed: overtaken by `small`
        client.send_raw(replay)
        state = client.wait_state(min_ack=small, timeout=0.5)
        # The robot still applies the last valid command, not the replayed one.
        np.testing.assert_allclose(state.payload[OBS:], [0.1, 0.0], atol=1e-6)
        after = client.stats()
    finally:
        client.close()
    delta = {k: after[k] - before[k] for k in PacketFilter.REASONS}
    assert delta["bad_magic"] == 3
    assert delta["truncated"] == 2
    assert delta["out_of_order"] == 2
    assert delta["accepted"] == 3  # the two commands and the stats request
    assert sum(delta.values()) == 10


def test_a_client_that_stops_sending_sees_torques_zeroed_within_twice_the_watchdog(robot):
    client, OBS = _client(robot), robot.obs_dim
    try:
        client.reset(timeout=5.0)
        for _ in range(25):  # 50 ms of commands
            seq = client.command([0.1, -0.1])
            state = client.wait_state(min_ack=seq, timeout=0.5)
        last_sent = time.monotonic()
        np.testing.assert_allclose(state.payload[OBS:], [0.1, -0.1], atol=1e-6)
        assert not state.flags & StateFlags.WATCHDOG
        zeroed_at = None
        for received, state in _states_for(client, 4 * WATCHDOG):
            if state.flags & StateFlags.WATCHDOG:
                np.testing.assert_array_equal(state.payload[OBS:], 0.0)
                zeroed_at = zeroed_at or received
            elif not state.flags & StateFlags.JOINT_LIMIT:  # before the trip, it still acts
                np.testing.assert_allclose(state.payload[OBS:], [0.1, -0.1], atol=1e-6)
        assert zeroed_at is not None, "the watchdog never tripped"
        assert zeroed_at - last_sent < 2 * WATCHDOG, zeroed_at - last_sent
        assert zeroed_at - last_sent > 0.5 * WATCHDOG  # not before the period ran out
    finally:
        client.close()


def test_limits_clamp_out_of_range_commands_and_stop_joints_at_their_range(robot):
    client, OBS = _client(robot), robot.obs_dim
    try:
        client.reset(timeout=5.0)
        seq = client.command([5.0, -5.0])  # raw link: no client-side clip
        state = client.wait_state(min_ack=seq, timeout=0.5)
        np.testing.assert_allclose(state.payload[OBS:], [MAX_TORQUE, -MAX_TORQUE], atol=1e-6)
        assert state.flags & StateFlags.TORQUE_CLAMPED
        # Full hip torque forward for 0.4 s: the hip must stop at its limit (1.5708 rad;
        # the soft limit is 0.05 rad inside it). MuJoCo's own stop alone lets it reach 1.78.
        hip, at_limit, hip_cut = [], 0, 0
        for _ in range(200):
            seq = client.command([1.0, 0.0])
            state = client.wait_state(min_ack=seq, timeout=0.5)
            hip.append(state.payload[0])
            if state.flags & StateFlags.JOINT_LIMIT:
                at_limit += 1
                # the flag is for any joint (the knee may hit its own limit while the hip
                # still pushes): count the flagged states whose hip torque was cut
                hip_cut += int(state.payload[OBS] <= 0.0)  # zeroed or braking
        assert at_limit > 0, f"the hip never reached its limit (max {max(hip):.3f} rad)"
        assert hip_cut > 0, "the hip's outward torque was never cut at its limit"
        assert max(hip) < np.pi / 2 + 0.02
        with pytest.raises(ValueError, match="non-finite action"):
            client.command([np.nan, 0.0])
    finally:
        client.close()


def test_estop_latches_zero_torque_until_the_next_reset(robot):
    client, OBS = _client(robot), robot.obs_dim
    try:
        client.reset(timeout=5.0)
        client.estop()
        for _ in range(10):
            seq = client.command([0.5, 0.5])
            state = client.wait_state(min_ack=0, timeout=0.5)
        assert state.flags & StateFlags.ESTOP
        np.testing.assert_array_equal(state.payload[OBS:], 0.0)
        client.reset(timeout=5.0)
        seq = client.command([0.5, 0.5])
        state = client.wait_state(min_ack=seq, timeout=0.5)
        assert not state.flags & StateFlags.ESTOP
        np.testing.assert_allclose(state.payload[OBS:], [0.5, 0.5], atol=1e-6)
    finally:
        client.close()


def _check_log_is_a_real_trajectory(rows):
    """Consecutive logged transitions chain up: next observation = following observation."""
    obs, nxt, done = rows["observation"], rows["next", "observation"], rows["next", "done"]
    assert torch.isfinite(obs).all() and obs.abs().sum(-1).gt(0).all()  # no empty rows
    cont = ~done[:-1, 0]
    torch.testing.assert_close(nxt[:-1][cont], obs[1:][cont])


def test_a_reader_polling_a_log_being_created_sees_zero_not_an_error(tmp_path):
    """The race that killed the killer thread below on an idle machine: the writer had
    created its counter file but not yet written it, and the reader's mmap of the empty
    file raised (``ValueError: mmap length is greater than file size``)."""
    (tmp_path / "committed.int64").touch()  # a counter created, not yet written
    assert DiskTransitionReader(tmp_path).committed == 0
    log = DiskTransitionLog(tmp_path / "fresh", capacity=10)  # the writer's counter is whole
    assert DiskTransitionReader(tmp_path / "fresh").committed == log.committed == 0
    assert not list((tmp_path / "fresh").glob("*.tmp"))


def test_a_robot_that_never_answers_the_first_reset_is_reported_not_raised(tmp_path):
    """Issue 34: the env was built and seeded (a reset) outside the loop's ``try``, so the
    acting process died without a result and the learner waited ``acting_timeout``."""
    factory = functools.partial(
        make_leg2r_link_torchrl_env, port=9, timeout=0.05, reset_timeout=0.2
    )  # nothing listens on the discard port
    queue = mp.get_context("spawn").Queue()
    result = run_acting_loop(
        factory, None, log_path=tmp_path / "log", capacity=10, total_steps=5, result_queue=queue
    )
    assert "RobotLinkTimeout: robot at 127.0.0.1:9 did not answer a reset" in result["error"]
    assert result["steps"] == 0 and queue.get(timeout=5)["error"] == result["error"]


def test_server_killed_mid_episode_gives_the_clear_error_and_every_transition_is_on_disk(
    tmp_path, server
):
    timeout = 0.5  # above the ~0.1 s stalls a loaded 2-core machine gives the server
    doomed = start_server_process(watchdog=WATCHDOG, idle_exit=10.0, max_duration=60.0)
    log_path = tmp_path / "log"
    killed_at = {}

    def kill_mid_episode():
        DiskTransitionReader(log_path).wait(150, timeout=30.0)
        killed_at["t"] = time.monotonic()
        doomed.kill()

    killer = threading.Thread(target=kill_mid_episode)
    killer.start()
    factory = functools.partial(
        make_leg2r_link_torchrl_env, port=doomed.port, timeout=timeout, max_episode_steps=1000
    )
    result = run_acting_loop(
        factory, None, log_path=log_path, capacity=5000, total_steps=3000, max_seconds=30.0
    )
    ended = time.monotonic()
    killer.join()
    assert result["error"] is not None and "did not answer" in result["error"], result
    assert "RobotLinkTimeout" in result["error"]
    assert ended - killed_at["t"] < timeout + 0.5  # the clear error came within the timeout
    assert 150 <= result["steps"] < 1000  # mid-episode
    rows = DiskTransitionReader(log_path).read_new()
    assert len(rows) == result["steps"] == result["committed"]
    _check_log_is_a_real_trajectory(rows)

    # A restarted run picks the log up and appends after it (against a live robot).
    factory = functools.partial(make_leg2r_link_torchrl_env, port=server.port, timeout=timeout)
    again = run_acting_loop(
        factory, None, log_path=log_path, capacity=5000, total_steps=len(rows) + 50
    )
    assert again["error"] is None and again["steps"] == 50
    reader = DiskTransitionReader(log_path)
    all_rows = reader.read_new()
    assert len(all_rows) == len(rows) + 50
    torch.testing.assert_close(all_rows[: len(rows)].to_dict(), rows.to_dict())


def test_acting_process_takes_fresh_weights_without_pausing_and_a_kill_loses_nothing(
    tmp_path, server
):
    # The policy's action is its bias: which weights acted is visible in the log.
    linear = torch.nn.Linear(OBS, ACT)
    torch.nn.init.zeros_(linear.weight)
    torch.nn.init.zeros_(linear.bias)
    policy = TensorDictModule(linear, in_keys=["observation"], out_keys=["action"])
    ctx = mp.get_context("spawn")
    weights = SharedPolicyWeights(policy, context=ctx)
    log_path = tmp_path / "log"
    factory = functools.partial(make_leg2r_link_torchrl_env, port=server.port, timeout=1.0)
    actor = ctx.Process(
        target=run_acting_loop,
        args=(factory, policy),
        kwargs=dict(
            log_path=log_path,
            capacity=10_000,
            total_steps=10_000,
            weights=weights,
            max_seconds=60.0,
        ),
        daemon=True,
    )
    actor.start()
    reader = DiskTransitionReader(log_path)
    try:
        assert reader.wait(100, timeout=60.0), "the acting process logged nothing"
        published = reader.committed  # logged before the new weights exist
        with torch.no_grad():
            linear.bias.fill_(0.25)
        weights.publish(policy)
        assert reader.wait(published + 200, timeout=10.0)
    finally:
        os.kill(actor.pid, 9)  # SIGKILL: the acting side crashes
        actor.join(timeout=10)
    rows = reader.read_new()
    assert len(rows) == reader.committed >= published + 200
    _check_log_is_a_real_trajectory(rows)
    actions = rows["action"][:, 0]
    assert (actions[:published] == 0).all()  # the old weights before the publication
    switched = int((actions == 0.25).nonzero()[0])
    assert published <= switched <= published + 25  # picked up within a few steps
    assert (actions[switched:] == 0.25).all()
    # Reopening the log after the crash continues it where it stopped.
    assert DiskTransitionLog(log_path, capacity=10_000).committed == len(rows)


def test_a_robot_host_that_does_not_resolve_is_named():
    """Issue 34: ``socket.gaierror: [Errno -2] Name or service not known`` from a bind."""
    with pytest.raises(ValueError, match=r"robot host 'robot.invalid' does not resolve to an "
                       r"IPv4 address \(.*\); give the robot controller's IP address"):  # fmt: skip
        RobotLinkClient("robot.invalid", 5600, observation_dim=OBS, action_dim=ACT)


def test_a_client_reaches_a_robot_on_another_host():
    """Its socket was bound to the robot's address: any host but this machine failed
    (``OSError: [Errno 99] Cannot assign requested address``)."""
    client = RobotLinkClient("192.0.2.7", 5600, observation_dim=OBS, action_dim=ACT)
    try:
        assert client.sock.getpeername() == ("192.0.2.7", 5600)
    finally:
        client.close()
