"""Client side of the robot link: a socket wrapper and a gymnasium env over it."""

from __future__ import annotations

import functools
import math
import os
import socket
import time
from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np

from torchrl_demorl.robots._actions import checked_action
from torchrl_demorl.robots.link.protocol import (
    MessageKind,
    Packet,
    PacketFilter,
    StateFlags,
    encode,
)

__all__ = [
    "RobotLinkClient",
    "RobotLinkEnv",
    "RobotLinkTimeout",
    "make_leg2r_link_env",
    "make_leg2r_link_torchrl_env",
    "resolve_host",
]


class RobotLinkTimeout(TimeoutError):
    """The robot did not answer within the timeout (server down, cable out, e-stop hardware)."""


def resolve_host(host: str) -> str:
    """``host``'s IPv4 address, or one ``ValueError`` naming it (not a bare ``gaierror``).

    Examples:
        >>> resolve_host("127.0.0.1")
        '127.0.0.1'
        >>> resolve_host("robot.invalid")
        Traceback (most recent call last):
        ...
        ValueError: robot host 'robot.invalid' does not resolve to an IPv4 address (...); give the robot controller's IP address (e.g. '192.168.0.7') or a host name this machine resolves
    """
    if not isinstance(host, str) or not host:
        raise ValueError(f"robot host must be a non-empty string; got {host!r}")
    try:
        return socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0]
    except (socket.gaierror, UnicodeError) as err:
        reason = getattr(err, "strerror", None) or str(err)
        raise ValueError(
            f"robot host {host!r} does not resolve to an IPv4 address ({reason}); give the "
            "robot controller's IP address (e.g. '192.168.0.7') or a host name this machine "
            "resolves"
        ) from None


class RobotLinkClient:
    """Send commands to a robot server and receive its states, over UDP.

    Args:
        host: the robot's address.
        port: the robot's UDP port.

    Keyword Args:
        observation_dim: observation entries in a state packet.
        action_dim: torque entries in a command (and in a state, the applied ones).
        max_age: staleness bound of the packet filter, seconds.

    Examples:
        >>> import threading
        >>> from torchrl_demorl.robots.link.server import Leg2RRobotServer
        >>> server = Leg2RRobotServer(port=0, idle_exit=0.2, max_duration=30)
        >>> thread = threading.Thread(target=server.run); thread.start()
        >>> client = RobotLinkClient(server.host, server.port, observation_dim=12, action_dim=2)
        >>> state = client.reset(timeout=5.0)
        >>> seq = client.command([0.1, 0.0])
        >>> state = client.wait_state(min_ack=seq, timeout=0.5)
        >>> state.ack == seq, state.payload.shape
        (True, (14,))
        >>> client.close(); thread.join()
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 5600,
        *,
        observation_dim: int,
        action_dim: int,
        max_age: float = 0.05,
    ) -> None:
        self.address = (host, int(port))
        self.observation_dim = int(observation_dim)
        self.action_dim = int(action_dim)
        address = (resolve_host(host), int(port))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # connect() (no bind to the robot's address, which fails for any robot but this
        # machine): the local port and interface are the ones that reach it, only the
        # robot's datagrams are delivered, and a dead robot's "port unreachable" surfaces
        # as ConnectionRefusedError instead of silence.
        try:
            self.sock.connect(address)
        except OSError as err:
            self.sock.close()
            raise ConnectionError(
                f"cannot open a UDP link to the robot at {host}:{port} ({err.strerror or err})"
            ) from None
        self.session = int.from_bytes(os.urandom(4), "little")
        self.seq = 0
        self.filter = PacketFilter(
            (MessageKind.STATE, MessageKind.STATS),
            payload_sizes={MessageKind.STATE: self.observation_dim + self.action_dim},
            max_age=max_age,
        )
        self.superseded = 0  # valid states that acknowledged an older packet than awaited
        self._sent_at: dict[int, float] = {}
        self.last_state: Packet | None = None
        self.last_state_time = -math.inf

    def send(self, kind: MessageKind, payload=()) -> int:
        """Send one packet; returns its sequence number."""
        self.seq += 1
        now = time.monotonic()
        packet = Packet(kind, self.seq, now, payload, self.session)
        try:
            self.sock.send(encode(packet))
        except ConnectionRefusedError:  # the robot's port is closed: wait_state says so
            pass
        return self.seq

    def send_raw(self, data: bytes) -> None:
        """Send bytes as they are (tests: garbage, truncated and replayed packets)."""
        try:
            self.sock.send(data)
        except ConnectionRefusedError:
            pass

    def command(self, torques) -> int:
        """Send normalised torques; returns the command's sequence number."""
        torques = checked_action(torques, size=self.action_dim, owner="RobotLinkClient.command")
        self._drain()
        return self.send(MessageKind.COMMAND, torques)

    def estop(self) -> int:
        """Latch the robot's e-stop (torques zero until the next reset)."""
        return self.send(MessageKind.ESTOP)

    def _drain(self) -> None:
        # States queued while nobody read are stale by now; drop them unread so they
        # neither count as rejections nor delay the answer to the next command.
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recv(65536)
        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
            pass

    def _receive(self, deadline: float, kind: MessageKind):
        """Next valid packet of ``kind`` before ``deadline``; ``None`` on timeout."""
        refused = False
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None, refused
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                return None, refused
            except ConnectionRefusedError:
                refused = True
                time.sleep(min(left, 1e-3))
                continue
            packet = self.filter.accept(data, receive_time=time.monotonic())
            if packet is not None and packet.kind == kind:
                return packet, refused

    def _timeout_error(self, what: str, timeout: float, refused: bool) -> RobotLinkTimeout:
        since = time.monotonic() - self.last_state_time
        last = f"last valid state {since:.3f} s ago" if math.isfinite(since) else "no state yet"
        why = "; its port is closed (server not running)" if refused else ""
        return RobotLinkTimeout(
            f"robot at {self.address[0]}:{self.address[1]} did not answer {what} within "
            f"{timeout:g} s ({last}{why}); check that the robot server runs and the link is up"
        )

    def wait_state(self, *, min_ack: int, timeout: float, ready: bool = False) -> Packet:
        """The first valid state acknowledging packet ``min_ack`` or a later one.

        Args:
            min_ack: sequence number the state must acknowledge (at least).
            timeout: seconds to wait.
            ready: also require the robot not to be resetting.

        Raises:
            RobotLinkTimeout: no such state within ``timeout``.
        """
        deadline = time.monotonic() + timeout
        refused = False
        while True:
            packet, was_refused = self._receive(deadline, MessageKind.STATE)
            refused |= was_refused
            if packet is None:
                raise self._timeout_error(f"packet {min_ack}", timeout, refused)
            self.last_state, self.last_state_time = packet, time.monotonic()
            if packet.ack < min_ack or (ready and packet.flags & StateFlags.RESETTING):
                self.superseded += 1
                continue
            return packet

    def reset(self, *, timeout: float = 5.0, resend_every: float = 0.1) -> Packet:
        """Run the robot's reset routine; returns the episode's first state.

        The reset request is resent every ``resend_every`` seconds (a datagram may
        be lost) until the robot acknowledges one with a state that is not resetting.
        """
        deadline = time.monotonic() + timeout
        first = None
        self._drain()
        while True:
            seq = self.send(MessageKind.RESET)
            first = first or seq
            try:
                return self.wait_state(
                    min_ack=first,
                    timeout=min(resend_every, max(deadline - time.monotonic(), 1e-3)),
                    ready=True,
                )
            except RobotLinkTimeout:
                if time.monotonic() >= deadline:
                    raise self._timeout_error("a reset", timeout, False) from None

    def stats(self, *, timeout: float = 1.0) -> dict[str, float]:
        """The robot's counters (its packet filter's, then the server's own)."""
        from torchrl_demorl.robots.link.server import SERVER_STATS

        seq = self.send(MessageKind.STATS_REQUEST)
        deadline = time.monotonic() + timeout
        while True:
            packet, refused = self._receive(deadline, MessageKind.STATS)
            if packet is None:
                raise self._timeout_error("a stats request", timeout, refused)
            if packet.ack >= seq:
                names = PacketFilter.REASONS + SERVER_STATS
                return dict(zip(names, packet.payload.tolist()))

    def close(self) -> None:
        self.sock.close()


class RobotLinkEnv(gym.Env):
    """A gymnasium env whose steps are a round trip to a robot server.

    ``step(action)`` sends the (clipped) normalised torques and returns the first
    state that acknowledges them (resending them every ``resend_every`` seconds
    while unanswered, and raising :class:`RobotLinkTimeout` after ``timeout``): the observation after the robot applied them
    for one control period. The robot keeps its own clock (the server ticks at its
    control rate whether or not commands come), so the acting loop must keep up
    with it. ``info`` carries the round-trip time, the torques the robot actually
    applied (after its clamps, watchdog and e-stop) and its status flags.

    Usable through TorchRL: ``GymEnv("torchrl_demorl/Leg2RLink-v0", port=...)``.

    Args:
        host: robot address.
        port: robot UDP port.

    Keyword Args:
        observation_dim: observation size.
        action_dim: action size.
        reward_fn: ``reward_fn(observation) -> float`` (robots send states, not rewards).
        timeout: seconds a step waits for the robot before :class:`RobotLinkTimeout`.
        reset_timeout: seconds a reset may take.
        max_age: staleness bound of the packet filter, seconds.
        estop_on_close: latch the robot's e-stop when the env closes.
        resend_every: seconds after which an unanswered command is sent again (as a
            new packet) until ``timeout``.

    Examples:
        >>> import threading
        >>> from torchrl_demorl.robots.link.server import Leg2RRobotServer
        >>> server = Leg2RRobotServer(port=0, idle_exit=0.2, max_duration=30)
        >>> thread = threading.Thread(target=server.run); thread.start()
        >>> env = make_leg2r_link_env(port=server.port)
        >>> obs, info = env.reset()
        >>> obs, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
        >>> obs.shape, 0.0 <= reward <= 1.0, info["round_trip_s"] < 0.1
        ((12,), True, True)
        >>> env.close(); thread.join()
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 5600,
        *,
        observation_dim: int,
        action_dim: int,
        reward_fn,
        timeout: float = 0.1,
        reset_timeout: float = 5.0,
        max_age: float = 0.05,
        estop_on_close: bool = True,
        resend_every: float = 0.01,
    ) -> None:
        if not timeout > 0 or not reset_timeout > 0:
            raise ValueError(f"timeouts must be > 0 s, got {timeout!r}, {reset_timeout!r}")
        self.client = RobotLinkClient(
            host, port, observation_dim=observation_dim, action_dim=action_dim, max_age=max_age
        )
        self.reward_fn = reward_fn
        self.timeout = float(timeout)
        self.reset_timeout = float(reset_timeout)
        self.estop_on_close = estop_on_close
        self.observation_dim, self.action_dim = int(observation_dim), int(action_dim)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(action_dim,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(
            -np.inf, np.inf, shape=(observation_dim,), dtype=np.float32
        )
        self.round_trip_times: deque[float] = deque(maxlen=100_000)
        self.resend_every = float(resend_every)
        self.resent = 0  # commands sent again because the first went unanswered
        self.late_commands = 0  # steps whose command the robot flagged LATE_COMMAND

    def _split(self, packet: Packet) -> tuple[np.ndarray, dict[str, Any]]:
        obs = packet.payload[: self.observation_dim].copy()
        info = {
            "applied_torque": packet.payload[self.observation_dim :].copy(),
            "flags": int(packet.flags),
        }
        return obs, info

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        obs, info = self._split(self.client.reset(timeout=self.reset_timeout))
        return obs, info

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = checked_action(action, size=self.action_dim, owner="RobotLinkEnv.step")
        action = np.clip(action, -1.0, 1.0)
        deadline = time.monotonic() + self.timeout
        first = None
        while True:
            # A command can be lost, or dropped as stale by a robot that stalled; resend
            # it (a new packet: new seq, new timestamp) until one is acknowledged.
            seq = self.client.command(action)
            first = first or seq
            sent = time.monotonic()
            wait = min(self.resend_every, deadline - sent)
            try:
                packet = self.client.wait_state(min_ack=first, timeout=max(wait, 1e-4))
                break
            except RobotLinkTimeout as err:
                if time.monotonic() >= deadline:
                    raise self.client._timeout_error(
                        f"command {first} (resent up to {seq})", self.timeout, "closed" in str(err)
                    ) from None
                self.resent += 1
        rtt = time.monotonic() - sent
        self.round_trip_times.append(rtt)
        obs, info = self._split(packet)
        info["round_trip_s"] = rtt
        # the foot's distance to the desired point (m), as Leg2REnv's info has it
        info["tracking_error"] = float(np.linalg.norm(obs[4:6] - obs[8:10]))
        self.late_commands += int(bool(packet.flags & StateFlags.LATE_COMMAND))
        return obs, float(self.reward_fn(obs)), False, False, info

    def latency_stats(self) -> dict[str, float]:
        """Round-trip times of the steps so far: count, p50, p99, max (ms); the commands
        resent, the steps whose command the robot flagged late, the valid states skipped
        as acknowledging an older command (``superseded``) and the states this side's
        packet filter dropped (``dropped``: stale, malformed, ...; ``dropped_by``: per
        reason).

        Examples:
            >>> env = RobotLinkEnv(port=9, observation_dim=1, action_dim=1, reward_fn=len)
            >>> env.round_trip_times.extend([0.001, 0.002, 0.003])
            >>> env.latency_stats()["p50_ms"]
            2.0
            >>> env.close()
        """
        rtt = np.asarray(self.round_trip_times) * 1e3
        if rtt.size == 0:
            return {"count": 0}
        counts = self.client.filter.counts
        return {
            "count": int(rtt.size),
            "resent": self.resent,
            "late_commands": self.late_commands,
            "superseded": self.client.superseded,
            "dropped": self.client.filter.rejected,
            "dropped_by": {k: v for k, v in counts.items() if v and k != "accepted"},
            "p50_ms": float(np.percentile(rtt, 50)),
            "p99_ms": float(np.percentile(rtt, 99)),
            "max_ms": float(rtt.max()),
        }

    def close(self) -> None:
        if self.estop_on_close and self.client.seq > 0:
            self.client.estop()
        self.client.close()


def make_leg2r_link_env(
    host: str = "127.0.0.1",
    port: int = 5600,
    *,
    timeout: float = 0.1,
    reset_timeout: float = 5.0,
    max_age: float = 0.05,
    estop_on_close: bool = True,
    resend_every: float = 0.01,
    position_scale: float = 100.0,
    velocity_scale: float = 10.0,
    tracking_features: bool = False,
) -> RobotLinkEnv:
    """The 2R leg behind the link: 12 observations (18 with ``tracking_features``), 2 torques.

    ``torchrl_demorl/Leg2RLink-v0`` is these defaults (Leg2R-v0 behind a server at 500 Hz);
    ``torchrl_demorl/Leg2RLink-v1`` (``registration.LEG2R_LINK_V1_KWARGS``) is Leg2R-v1's
    observation (tracking features) and reward unit, with the staleness bound and the resend
    period at its 100 Hz policy rate (2 policy periods each: an answer normally comes one
    period after the command, so resending sooner would duplicate every command). The
    reward is :func:`~torchrl_demorl.robots.leg2r.leg2r_reward` of the observation the robot
    sends. Keyword arguments as :class:`RobotLinkEnv`; the scales and ``tracking_features``
    as ``Leg2REnv`` (they must match the robot server's model).

    Examples:
        >>> env = make_leg2r_link_env(port=9)  # no traffic until reset()
        >>> env.observation_space.shape, env.action_space.shape
        ((12,), (2,))
        >>> env.close()
        >>> import gymnasium as gym, torchrl_demorl.robots
        >>> env = gym.make("torchrl_demorl/Leg2RLink-v1", port=9)
        >>> env.observation_space.shape, env.unwrapped.resend_every
        ((18,), 0.02)
        >>> env.close()
    """
    from torchrl_demorl.robots.leg2r import LEG2R_OBS_LAYOUT, LEG2R_TRACKING_LAYOUT, leg2r_reward
    from torchrl_demorl.validation import check_bool

    tracking_features = check_bool("tracking_features", tracking_features)
    obs_dim = len(LEG2R_OBS_LAYOUT) + len(LEG2R_TRACKING_LAYOUT) * tracking_features
    return RobotLinkEnv(
        host,
        port,
        observation_dim=obs_dim,
        action_dim=2,
        reward_fn=functools.partial(
            leg2r_reward, position_scale=position_scale, velocity_scale=velocity_scale
        ),
        timeout=timeout,
        reset_timeout=reset_timeout,
        max_age=max_age,
        estop_on_close=estop_on_close,
        resend_every=resend_every,
    )


def make_leg2r_link_torchrl_env(
    host: str = "127.0.0.1",
    port: int = 5600,
    *,
    max_episode_steps: int = 1000,
    device: str = "cpu",
    env_id: str | None = None,
    **kwargs,
):
    """TorchRL's ``GymEnv`` over ``torchrl_demorl/Leg2RLink-v0`` (a picklable env factory).

    Importing this module's package registers the gymnasium id, so this also works
    in a freshly spawned acting process.

    Args:
        host: robot address.
        port: robot UDP port.

    Keyword Args:
        max_episode_steps: time limit of an episode.
        device: TorchRL device of the env's tensors.
        env_id: the link's gymnasium id (None: ``Leg2RLink-v0``; ``Leg2RLink-v1``).
        **kwargs: :func:`make_leg2r_link_env` keyword arguments.

    Examples:
        >>> env = make_leg2r_link_torchrl_env(port=9)
        >>> env.observation_spec["observation"].shape, env.action_spec.shape
        (torch.Size([12]), torch.Size([2]))
        >>> env.close()
    """
    from torchrl.envs import GymEnv

    import torchrl_demorl.robots  # noqa: F401  (registers the gymnasium ids)
    from torchrl_demorl.robots.registration import LEG2R_LINK_ID

    return GymEnv(
        env_id or LEG2R_LINK_ID,
        device=device,
        max_episode_steps=max_episode_steps,
        host=host,
        port=port,
        **kwargs,
    )
