"""A reference robot server: the Leg2R MuJoCo model in real time behind the robot link.

It stands in for a motor controller and is a template for one: replace
:meth:`Leg2RRobotServer._actuate` (here one MuJoCo step) with the motor driver's
write-torques / read-encoders call and keep the rest — the fixed-rate loop, the
packet filter, the watchdog, the clamps, the e-stop and the reset routine.

Run it on its own (prints ``READY <host> <port>`` once listening)::

    python -m torchrl_demorl.robots.link.server --port 5600 --watchdog 0.02      # Leg2R-v0
    python -m torchrl_demorl.robots.link.server --port 5600 --task v1            # Leg2R-v1
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import socket
import subprocess
import sys
import time
from dataclasses import dataclass

import numpy as np

from torchrl_demorl.robots.link.protocol import (
    MessageKind,
    Packet,
    PacketFilter,
    StateFlags,
    encode,
)
from torchrl_demorl.validation import check_int

__all__ = [
    "LINK_TASKS",
    "SERVER_STATS",
    "Leg2RRobotServer",
    "RobotServerProcess",
    "link_task_kwargs",
    "start_server_process",
]

#: Server counters sent after the packet filter's in a STATS packet.
SERVER_STATS = (
    "ticks",
    "overruns",
    "max_lateness_ms",
    "watchdog_trips",
    "resets",
    "estops",
    "states",
    "late_commands",
    "missed_windows",
)

#: The reference server's settings per robot-link task (``--task``, ``RobotLinkTask``): the
#: model's keyword arguments and the watchdog and staleness bounds at that task's policy rate.
#: Why these figures: the docstring of :class:`Leg2RRobotServer` (the policy rate's budgets).
LINK_TASKS = {
    "v0": {"env_kwargs": {}, "watchdog": 0.02, "max_age": 0.05},
    "v1": {"env_kwargs": None, "watchdog": 0.03, "max_age": 0.02},  # LEG2R_V1_KWARGS
}


def link_task_kwargs(task: str) -> dict:
    """The reference server's keyword arguments for the link task ``task`` (``v0`` or ``v1``).

    Examples:
        >>> link_task_kwargs("v1")["env_kwargs"]["control_substeps"]
        5
        >>> link_task_kwargs("v2")
        Traceback (most recent call last):
        ...
        ValueError: unknown robot-link task 'v2'; valid choices: v0, v1
    """
    if task not in LINK_TASKS:
        raise ValueError(
            f"unknown robot-link task {task!r}; valid choices: {', '.join(LINK_TASKS)}"
        )
    out = dict(LINK_TASKS[task])
    if out["env_kwargs"] is None:
        from torchrl_demorl.robots.registration import LEG2R_V1_KWARGS

        out["env_kwargs"] = dict(LEG2R_V1_KWARGS)
    return out


class Leg2RRobotServer:
    """The simulated 2R leg at a fixed control rate, commanded over UDP.

    Every tick (``1 / control_hz`` s of wall time, one 2 ms MuJoCo step of the 500 Hz
    torque loop) it reads every datagram waiting on its socket, keeps the valid
    ones (:class:`~torchrl_demorl.robots.link.protocol.PacketFilter`: stale,
    duplicate, out-of-order, malformed packets are counted and dropped) and decides
    the torque; at the end of every policy period (``hold_ticks`` ticks) it sends one
    state packet to the client: the observation and the torques it applied,
    acknowledging the command it applied.

    **Torque loop and policy rate.** The loop runs at the model's 500 Hz whatever the
    task; ``env_kwargs["control_substeps"]`` is the policy's period in ticks
    (:attr:`hold_ticks`: 1 for ``Leg2R-v0``, 5 for ``Leg2R-v1``, whose policy runs at
    100 Hz), and the model is built with one MuJoCo step per tick so that the safety
    clamps below act on every tick of the torque loop, as a motor controller's would. A
    state goes out every ``hold_ticks`` ticks on a fixed grid; a command is applied from
    the first tick after it arrives and held until the next one (zero-order hold). A
    command that arrived by the first tick of its window is held for the whole window:
    the transition is exactly ``Leg2R-v1``'s step (the torque held over 5 substeps, the
    observation after them, tracking features included). One that arrived later acts
    for the rest of the window only (the previous command filled the ticks before it):
    it is counted in ``late_commands`` and its state carries
    ``StateFlags.LATE_COMMAND``. A window in which a commanding client sent nothing is
    counted in ``missed_windows`` (the previous command is held on, up to the watchdog).
    Why a fixed grid, not a window started by each command: the path's clock then
    advances exactly one policy period per state, as in the simulator, so the world
    model sees no jitter in the time step, and a slow client shows up as counted late
    commands and missed windows rather than as a stretched step.

    **Budgets at the policy rate** (:data:`LINK_TASKS`): for ``v1`` the watchdog is 3
    policy periods (30 ms): one missed window is ridden out, the torques are zeroed in
    the third (``v0``'s 20 ms was 10 periods at 500 Hz, but would be 2 at 100 Hz, and
    one late command would trip it); the staleness bound ``max_age`` is 2 policy periods
    (20 ms): a command that waited longer was computed from a state two periods old, and
    ``v0``'s 50 ms (25 periods at 500 Hz) would let a 5-period-old command act.

    Safety, in the order applied:

    - **reset routine**: a ``RESET`` packet makes a PD controller (20 N·m/rad,
      0.5 N·m·s/rad, within the torque clamp) drive the leg to its start pose (the desired path's start); commands are ignored meanwhile.
      Once within ``reset_tolerance`` (rad, rad/s) the episode restarts and the
      reset is acknowledged; after ``reset_timeout`` it restarts anyway with the
      ``RESET_FAILED`` flag. A reset also clears a latched e-stop.
    - **e-stop**: an ``ESTOP`` packet zeroes the torques until the next reset.
    - **watchdog**: no valid command within ``watchdog`` seconds: zero torques.
    - **torque clamp**: commands are clamped to ``[-max_torque, max_torque]``
      (fraction of the action's range: the model's ``max_torque`` N·m, the motors'
      3 N·m peak in ``Leg2R-v0``, 1 N·m in ``Leg2R-v1``).
    - **joint-limit clamp**: each joint has a soft limit ``joint_limit_margin``
      inside its range. Where the joint would pass it even when braking at
      ``limit_decel`` (rad/s², a conservative bound on what the motor achieves),
      torque pushing outward is zeroed and a joint still moving outward gets the
      full braking torque: the leg stops at its limits instead of hitting the stops.
      Not while the watchdog or the e-stop holds the torques at zero: then the
      leg goes limp, the state a robot without a controller must fall back to.

    Args:
        host: address to bind.
        port: UDP port (0: any free port, see :attr:`port`).

    Keyword Args:
        control_hz: torque-loop rate, Hz; must match the model's timestep (500 Hz).
        watchdog: seconds without a valid command before the torques are zeroed.
        max_torque: torque limit as a fraction of the action's range, in ``(0, 1]``.
        joint_limit_margin: distance of the soft limits inside the joint ranges, rad.
        limit_decel: deceleration assumed when braking for a soft limit, rad/s².
        reset_tolerance: joint angle / velocity error that ends the reset routine.
        reset_timeout: longest reset routine, seconds.
        max_age: staleness bound of the packet filter, seconds.
        idle_exit: stop after this many seconds without a valid packet (None: never).
        max_duration: stop after this many seconds (None: never).
        seed: seed of the simulated leg's initial-state noise.
        env_kwargs: keyword arguments of :class:`~torchrl_demorl.robots.leg2r.Leg2REnv`;
            its ``control_substeps`` is the policy period in ticks (:attr:`hold_ticks`).
            ``link_task_kwargs("v1")`` gives ``Leg2R-v1``'s, with its budgets.

    Examples:
        >>> server = Leg2RRobotServer(port=0, idle_exit=0.05)
        >>> server.port > 0, server.hold_ticks
        (True, 1)
        >>> stats = server.run()  # nobody talks to it: it stops after 50 ms
        >>> stats["ticks"] > 0, stats["accepted"]
        (True, 0)
        >>> v1 = Leg2RRobotServer(port=0, **link_task_kwargs("v1"))
        >>> v1.hold_ticks, v1.policy_hz, v1.obs_dim
        (5, 100.0, 18)
        >>> v1.sock.close()
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        control_hz: float = 500.0,
        watchdog: float = 0.02,
        max_torque: float = 1.0,
        joint_limit_margin: float = 0.05,
        limit_decel: float = 100.0,
        reset_tolerance: float = 0.05,
        reset_timeout: float = 2.0,
        max_age: float = 0.05,
        idle_exit: float | None = None,
        max_duration: float | None = None,
        seed: int = 0,
        env_kwargs: dict | None = None,
    ) -> None:
        from torchrl_demorl.robots.leg2r import Leg2REnv

        if not 0.0 < max_torque <= 1.0:
            raise ValueError(f"max_torque must lie in (0, 1] (fraction of peak), got {max_torque}")
        if not watchdog > 0:
            raise ValueError(f"watchdog must be > 0 seconds, got {watchdog!r}")
        env_kwargs = dict(env_kwargs or {})
        #: Ticks of the torque loop per policy period: a state every ``hold_ticks`` ticks.
        self.hold_ticks = check_int(
            "env_kwargs['control_substeps']", env_kwargs.pop("control_substeps", 1), 1
        )
        self.env = Leg2REnv(**env_kwargs)  # one MuJoCo step per tick: this loop holds
        if abs(self.env.dt * control_hz - 1.0) > 1e-6:
            raise ValueError(
                f"control_hz={control_hz} does not match the model's {1 / self.env.dt:g} Hz "
                "(one MuJoCo step per tick)"
            )
        self.period = 1.0 / control_hz
        #: The policy's period (s) and rate (Hz): ``hold_ticks`` torque ticks.
        self.policy_period = self.hold_ticks * self.period
        self.policy_hz = float(control_hz) / self.hold_ticks
        self.watchdog = float(watchdog)
        self.max_torque = float(max_torque)
        self.reset_tolerance = float(reset_tolerance)
        self.limit_decel = float(limit_decel)
        self.reset_timeout = float(reset_timeout)
        self.idle_exit = idle_exit
        self.max_duration = max_duration
        low, high = self.env.model.jnt_range.T
        self.joint_low = low + joint_limit_margin
        self.joint_high = high - joint_limit_margin
        self.obs_dim = self.env.observation_space.shape[0]
        self.act_dim = self.env.action_space.shape[0]
        self.filter = PacketFilter(
            (
                MessageKind.COMMAND,
                MessageKind.RESET,
                MessageKind.ESTOP,
                MessageKind.STATS_REQUEST,
            ),
            payload_sizes={MessageKind.COMMAND: self.act_dim},
            max_age=max_age,
            # Only a reset (an operator's deliberate act) hands the robot to a new client.
            session_starters=(MessageKind.RESET,),
        )
        self.session = int.from_bytes(os.urandom(4), "little")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.host, self.port = self.sock.getsockname()[:2]
        self.stats = dict.fromkeys(SERVER_STATS, 0)
        self._seq = 0
        self._stop = False
        self._seed = seed

    # ------------------------------------------------------------------ helpers
    def _send(self, addr, kind, payload, *, ack=0, echo=0.0, flags=0) -> None:
        self._seq += 1
        packet = Packet(kind, self._seq, time.monotonic(), payload, self.session, ack, echo, flags)
        try:
            self.sock.sendto(encode(packet), addr)
        except OSError:  # client gone (ICMP port unreachable): it is the watchdog's job
            pass

    def _stats_payload(self) -> np.ndarray:
        counts = [self.filter.counts[k] for k in PacketFilter.REASONS]
        return np.array(counts + [self.stats[k] for k in SERVER_STATS], dtype=np.float32)

    def _start_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.env.inverse_kinematics(*self.env.desired_state(0.0))

    def _actuate(self, torque: np.ndarray) -> np.ndarray:
        """Apply ``torque`` for one tick and return the observation (the hardware hook)."""
        obs, *_ = self.env.step(torque)
        return obs

    def stop(self) -> None:
        """Make :meth:`run` return after the current tick."""
        self._stop = True

    # ------------------------------------------------------------------ loop
    def run(self) -> dict:
        """Serve until :meth:`stop`, ``idle_exit`` or ``max_duration``; return the counters."""
        env = self.env
        obs, _ = env.reset(seed=self._seed)
        client = None
        command = np.zeros(self.act_dim)
        applied_seq, applied_echo = 0, 0.0
        last_command_time = -math.inf
        estop, resetting, reset_failed = False, False, False
        reset_seq = reset_echo = reset_start = 0
        start = time.monotonic()
        last_valid = start
        deadline = start
        watchdog_tripped = False
        # The policy window: ticks run since the last state, whether a command came in it,
        # whether the command acting came after the window's first tick (late).
        window_ticks, window_commanded, command_late = 0, False, False
        while not self._stop:
            now = time.monotonic()
            while True:  # drain the socket: act on the newest valid command only
                try:
                    data, addr = self.sock.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # ICMP error from an earlier send on some platforms
                    continue
                packet = self.filter.accept(data, receive_time=now)
                if packet is None:
                    continue
                client, last_valid = addr, now
                if packet.kind == MessageKind.COMMAND and not resetting:
                    command = packet.payload.astype(np.float64)
                    applied_seq, applied_echo = packet.seq, packet.sent_time
                    last_command_time = now
                    window_commanded, command_late = True, window_ticks > 0
                    self.stats["late_commands"] += int(command_late)
                elif packet.kind == MessageKind.RESET:
                    if not resetting:
                        self.stats["resets"] += 1
                        reset_start = now
                    resetting, estop, reset_failed = True, False, False
                    reset_seq, reset_echo = packet.seq, packet.sent_time
                elif packet.kind == MessageKind.ESTOP:
                    if not estop:
                        self.stats["estops"] += 1
                    estop = True
                    applied_seq, applied_echo = packet.seq, packet.sent_time
                elif packet.kind == MessageKind.STATS_REQUEST:
                    self._send(
                        addr,
                        MessageKind.STATS,
                        self._stats_payload(),
                        ack=packet.seq,
                        echo=packet.sent_time,
                    )

            flags = StateFlags.NONE
            just_reset = False
            commanding = False  # this tick applies a client's command
            q, dq = env.data.qpos.copy(), env.data.qvel.copy()
            if resetting:
                flags |= StateFlags.RESETTING
                q0, dq0 = self._start_pose()
                tau = (20.0 * (q0 - q) + 0.5 * (dq0 - dq)) / env.max_torque  # N·m -> action
                tau = np.clip(tau, -self.max_torque, self.max_torque)
                near = np.abs(q - q0).max() < self.reset_tolerance
                slow = np.abs(dq - dq0).max() < 10 * self.reset_tolerance
                timed_out = now - reset_start > self.reset_timeout
                if (near and slow) or timed_out:
                    # The simulated episode restarts here (its clock and the path's phase);
                    # the leg already is at the start pose, up to the task's init noise.
                    obs, _ = env.reset()
                    resetting, reset_failed = False, bool(timed_out and not (near and slow))
                    applied_seq, applied_echo = reset_seq, reset_echo
                    last_command_time = -math.inf  # no torque until a fresh command
                    command = np.zeros(self.act_dim)
                    tau = np.zeros(self.act_dim)
                    flags &= ~StateFlags.RESETTING
                    just_reset = True
            elif estop:
                tau = np.zeros(self.act_dim)
                flags |= StateFlags.ESTOP
            elif now - last_command_time > self.watchdog:
                tau = np.zeros(self.act_dim)
                flags |= StateFlags.WATCHDOG
                if not watchdog_tripped and math.isfinite(last_command_time):
                    self.stats["watchdog_trips"] += 1
                watchdog_tripped = True
            else:
                watchdog_tripped = False
                commanding = math.isfinite(last_command_time)
                tau = np.clip(command, -self.max_torque, self.max_torque)
                if not np.array_equal(tau, command):
                    flags |= StateFlags.TORQUE_CLAMPED
            # Joint limits: where the joint would pass its soft limit even braking at
            # limit_decel, outward torque is cut, and a joint moving outward is braked.
            stop = dq * np.abs(dq) / (2.0 * self.limit_decel)  # signed stopping distance
            high = (q + np.maximum(stop, 0.0) >= self.joint_high) & (tau > 0)
            low = (q + np.minimum(stop, 0.0) <= self.joint_low) & (tau < 0)
            high |= (q + np.maximum(stop, 0.0) >= self.joint_high) & (dq > 0)
            low |= (q + np.minimum(stop, 0.0) <= self.joint_low) & (dq < 0)
            # Zeroed torques stay zero: a robot whose watchdog or e-stop tripped goes limp.
            limp = bool(flags & (StateFlags.WATCHDOG | StateFlags.ESTOP)) or just_reset
            if not limp and (high.any() or low.any()):
                brake = np.where(dq > 0, -self.max_torque, self.max_torque)
                moving_out = (high & (dq > 0)) | (low & (dq < 0))
                tau = np.where(moving_out, brake, np.where(high | low, 0.0, tau))
                flags |= StateFlags.JOINT_LIMIT
            if reset_failed:
                flags |= StateFlags.RESET_FAILED
            if not just_reset:  # a fresh episode's first state is the one reset() gave
                obs = self._actuate(tau)
            self.stats["ticks"] += 1
            window_ticks += 1
            if window_ticks >= self.hold_ticks or just_reset:  # the policy period's end
                if commanding and not window_commanded:
                    self.stats["missed_windows"] += 1
                if command_late:
                    flags |= StateFlags.LATE_COMMAND
                if client is not None:
                    self._send(
                        client,
                        MessageKind.STATE,
                        np.concatenate([obs, tau]),
                        ack=applied_seq,
                        echo=applied_echo,
                        flags=int(flags),
                    )
                    self.stats["states"] += 1
                window_ticks, window_commanded, command_late = 0, False, False

            if self.idle_exit is not None and now - last_valid > self.idle_exit:
                break
            if self.max_duration is not None and now - start > self.max_duration:
                break
            # Fixed rate: the next tick is one period after the last deadline; a late tick
            # is counted and the schedule restarts from now rather than bursting to catch up.
            deadline += self.period
            lateness = time.monotonic() - deadline
            if lateness > 0:
                self.stats["max_lateness_ms"] = max(self.stats["max_lateness_ms"], lateness * 1e3)
                if lateness > self.period:
                    self.stats["overruns"] += 1
                    deadline = time.monotonic()
            else:
                time.sleep(-lateness)
        self.sock.close()
        return {**self.filter.counts, **self.stats}


@dataclass
class RobotServerProcess:
    """A reference server running in a subprocess (from :func:`start_server_process`).

    Args:
        process: the subprocess.
        host: the address it listens on.
        port: its UDP port.
    """

    process: subprocess.Popen
    host: str
    port: int
    _stopped: bool = False
    _final: dict | None = None

    @property
    def address(self) -> tuple[str, int]:
        return self.host, self.port

    def alive(self) -> bool:
        return self.process.poll() is None

    def kill(self) -> None:
        """SIGKILL: the robot side dies without a word (what a crash looks like)."""
        if self.alive():
            self.process.kill()
        self.process.wait(timeout=10)
        self._stopped = True

    def stop(self, timeout: float = 5.0) -> dict | None:
        """Terminate it and return its final counters (``None`` if it printed none)."""
        if self._stopped:
            return self._final
        self._stopped = True
        if self.alive():
            self.process.terminate()
        try:
            out, _ = self.process.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            out, _ = self.process.communicate()
        for line in reversed((out or "").splitlines()):
            if line.startswith("{"):
                self._final = json.loads(line)
                break
        return self._final

    def __enter__(self) -> RobotServerProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def start_server_process(
    *, host: str = "127.0.0.1", port: int = 0, ready_timeout: float = 60.0, **kwargs
) -> RobotServerProcess:
    """Start :class:`Leg2RRobotServer` in a subprocess and wait until it listens.

    Args:
        host: address to bind.
        port: UDP port (0: a free one, read back from the server).
        ready_timeout: seconds to wait for the server to listen.
        **kwargs: :class:`Leg2RRobotServer` keyword arguments (``watchdog``,
            ``max_torque``, ``idle_exit``, ``max_duration``, ...).

    Returns:
        The running server; use it as a context manager or call ``stop()``.

    Examples:
        >>> with start_server_process(idle_exit=0.5, max_duration=30) as server:
        ...     server.alive(), server.port > 0
        (True, True)
    """
    cmd = [sys.executable, "-m", "torchrl_demorl.robots.link.server", "--host", host]
    cmd += ["--port", str(port), "--config", json.dumps(kwargs)]
    process = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1
    )
    deadline = time.monotonic() + ready_timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([process.stdout], [], [], 0.1)
        if ready:
            line = process.stdout.readline()
            if line.startswith("READY"):
                _, bound_host, bound_port = line.split()
                return RobotServerProcess(process, bound_host, int(bound_port))
        if process.poll() is not None:
            break
    process.kill()
    _, err = process.communicate()
    raise RuntimeError(f"robot server did not start within {ready_timeout} s: {err[-2000:]}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=5600)
    parser.add_argument(
        "--task", default=None, choices=sorted(LINK_TASKS), help="the link task's model and budgets"
    )
    parser.add_argument("--watchdog", type=float, default=None, help="seconds (default 0.02)")
    parser.add_argument("--max-torque", type=float, default=None, help="fraction of peak")
    parser.add_argument("--idle-exit", type=float, default=None, help="stop when idle, s")
    parser.add_argument("--max-duration", type=float, default=None, help="stop after, s")
    parser.add_argument("--config", default="{}", help="JSON of Leg2RRobotServer kwargs")
    args = parser.parse_args(argv)
    kwargs = json.loads(args.config)
    if args.task is not None:
        kwargs = {**link_task_kwargs(args.task), **kwargs}
    for name in ("watchdog", "max_torque", "idle_exit", "max_duration"):
        if getattr(args, name) is not None:
            kwargs[name] = getattr(args, name)
    server = Leg2RRobotServer(args.host, args.port, **kwargs)
    import signal

    # SIGTERM ends the loop cleanly so the counters are printed; SIGKILL is a crash.
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    print(f"READY {server.host} {server.port}", flush=True)
    stats = server.run()
    print(json.dumps(stats), flush=True)


if __name__ == "__main__":
    main()
