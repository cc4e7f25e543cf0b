"""Hardware in the loop: a UDP robot link, a reference robot server, the acting side.

- :mod:`~torchrl_demorl.robots.link.protocol`: the versioned binary packet format
  and the receiver's packet filter (stale, duplicate, out-of-order and malformed
  packets are counted and dropped).
- :mod:`~torchrl_demorl.robots.link.server`: :class:`Leg2RRobotServer`, the Leg2R
  MuJoCo model's 500 Hz torque loop behind the link, a state per policy period (5 ticks
  for Leg2R-v1, 1 for v0), with watchdog, clamps, e-stop, reset.
- :mod:`~torchrl_demorl.robots.link.client`: :class:`RobotLinkEnv`, a gymnasium env
  over the link (``torchrl_demorl/Leg2RLink-v1``: Leg2R-v1's task; ``-v0``: Leg2R-v0's),
  usable through TorchRL's ``GymEnv``.
- :mod:`~torchrl_demorl.robots.link.acting`: the acting process (control-rate loop,
  every transition to disk, policy weights from the learner without pausing).
"""

from __future__ import annotations

from torchrl_demorl.robots.link.client import (
    RobotLinkClient,
    RobotLinkEnv,
    RobotLinkTimeout,
    make_leg2r_link_env,
    resolve_host,
)
from torchrl_demorl.robots.link.protocol import (
    PROTOCOL_VERSION,
    MalformedPacket,
    MessageKind,
    Packet,
    PacketFilter,
    StateFlags,
    decode,
    encode,
)
from torchrl_demorl.robots.link.server import (
    Leg2RRobotServer,
    RobotServerProcess,
    link_task_kwargs,
    start_server_process,
)

__all__ = [
    "PROTOCOL_VERSION",
    "Leg2RRobotServer",
    "MalformedPacket",
    "MessageKind",
    "Packet",
    "PacketFilter",
    "RobotLinkClient",
    "RobotLinkEnv",
    "RobotLinkTimeout",
    "RobotServerProcess",
    "StateFlags",
    "decode",
    "encode",
    "link_task_kwargs",
    "make_leg2r_link_env",
    "resolve_host",
    "start_server_process",
]
