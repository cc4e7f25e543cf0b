"""The robot link's wire format: a small, versioned binary protocol over UDP.

One datagram is one packet, little-endian::

    offset size  field
    0      4     magic        b"DMRL"
    4      1     version      PROTOCOL_VERSION
    5      1     kind         MessageKind (command, state, reset, e-stop, stats request, stats)
    6      2     flags        StateFlags on states, 0 otherwise
    8      4     session      random per client: a restarted client starts a new sequence
    12     8     seq          sender's sequence number, strictly increasing within a session
    20     8     ack          on a state: seq of the last command (or reset) the robot applied
    28     8     sent_time    sender's clock (s) when sent
    36     8     echo_time    on a state: sent_time of the acknowledged packet (round-trip time)
    44     2     count        number of float32 payload entries
    46     4*n   payload      float32: torques (command), observation + applied torques (state)
    ...    4     crc32        zlib.crc32 of every byte before it

Why UDP and not TCP: a late torque command is worse than a lost one. TCP would
retransmit and deliver stale commands in a burst; here every packet stands
alone, a lost one is replaced by the next, and the receiver drops anything
stale, duplicated, out of order or malformed (:class:`PacketFilter`), counting
each reason.
"""

from __future__ import annotations

import enum
import math
import struct
import zlib
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "HEADER",
    "MAGIC",
    "PROTOCOL_VERSION",
    "MalformedPacket",
    "MessageKind",
    "Packet",
    "PacketFilter",
    "StateFlags",
    "decode",
    "encode",
]

MAGIC = b"DMRL"
PROTOCOL_VERSION = 1
#: Header layout (before the payload); the trailer is one ``<I`` checksum.
HEADER = struct.Struct("<4sBBHIQQddH")
_CRC = struct.Struct("<I")
#: The most float32 entries one packet carries (keeps a datagram far below 64 KiB).
MAX_PAYLOAD = 1024


class MessageKind(enum.IntEnum):
    """What a packet is."""

    COMMAND = 1  # client -> robot: normalised torques
    STATE = 2  # robot -> client: observation + the torques actually applied
    RESET = 3  # client -> robot: run the reset routine (also clears an e-stop)
    ESTOP = 4  # client -> robot: zero torques until the next reset
    STATS_REQUEST = 5  # client -> robot: send the robot's packet counters
    STATS = 6  # robot -> client: the counters, in PacketFilter.REASONS order


class StateFlags(enum.IntFlag):
    """Robot status bits carried by every state packet."""

    NONE = 0
    WATCHDOG = 1  # no valid command within the watchdog period: torques zeroed
    ESTOP = 2  # e-stop latched: torques zeroed
    RESETTING = 4  # the reset routine is driving the leg to its start pose
    TORQUE_CLAMPED = 8  # the last command exceeded the torque limit and was clamped
    JOINT_LIMIT = 16  # a torque pushing a joint past its limit was zeroed
    RESET_FAILED = 32  # the reset routine did not reach the start pose in time
    # The acknowledged command arrived after its policy window's first tick: it acted for
    # fewer ticks than the window (the previous command filled the rest). Never at
    # a policy period of one tick (Leg2R-v0).
    LATE_COMMAND = 64


class MalformedPacket(ValueError):
    """A datagram that is not a valid packet; ``reason`` is a :class:`PacketFilter` counter."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class Packet:
    """One decoded packet.

    Args:
        kind: what the packet is.
        seq: sender's sequence number.
        sent_time: sender's clock when sent, seconds.
        payload: float32 entries.
        session: sender's session id.
        ack: seq of the packet a state acknowledges.
        echo_time: ``sent_time`` of the acknowledged packet.
        flags: :class:`StateFlags` bits.

    Examples:
        >>> Packet(MessageKind.COMMAND, seq=1, sent_time=0.5, payload=np.zeros(2)).payload.dtype
        dtype('float32')
    """

    kind: MessageKind
    seq: int
    sent_time: float
    payload: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    session: int = 0
    ack: int = 0
    echo_time: float = 0.0
    flags: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", MessageKind(self.kind))
        object.__setattr__(
            self, "payload", np.ascontiguousarray(self.payload, dtype=np.float32).reshape(-1)
        )


def encode(packet: Packet) -> bytes:
    """Serialise ``packet`` (header, float32 payload, crc32).

    Args:
        packet: the packet.

    Returns:
        The datagram.

    Examples:
        >>> data = encode(Packet(MessageKind.COMMAND, seq=7, sent_time=1.0, payload=[0.5, -1]))
        >>> len(data), data[:4]
        (58, b'DMRL')
        >>> decode(data).seq, decode(data).payload.tolist()
        (7, [0.5, -1.0])
    """
    if packet.payload.size > MAX_PAYLOAD:
        raise ValueError(f"payload of {packet.payload.size} entries exceeds {MAX_PAYLOAD}")
    body = (
        HEADER.pack(
            MAGIC,
            PROTOCOL_VERSION,
            int(packet.kind),
            int(packet.flags),
            int(packet.session) & 0xFFFFFFFF,
            int(packet.seq),
            int(packet.ack),
            float(packet.sent_time),
            float(packet.echo_time),
            packet.payload.size,
        )
        + packet.payload.astype("<f4").tobytes()
    )
    return body + _CRC.pack(zlib.crc32(body))


def decode(data: bytes) -> Packet:
    """Parse and check one datagram.

    Args:
        data: the datagram's bytes.

    Returns:
        The packet.

    Raises:
        MalformedPacket: with ``reason`` one of ``truncated``, ``bad_magic``,
            ``bad_version``, ``bad_checksum``, ``bad_length``, ``bad_kind``,
            ``non_finite``.

    Examples:
        >>> try:
        ...     decode(b"garbage that is long enough to hold a header, but is not a packet")
        ... except MalformedPacket as err:
        ...     err.reason
        'bad_magic'
    """
    if len(data) < HEADER.size + _CRC.size:
        raise MalformedPacket(
            "truncated", f"{len(data)} bytes is shorter than a header ({HEADER.size + 4})"
        )
    magic, version, kind, flags, session, seq, ack, sent, echo, count = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise MalformedPacket("bad_magic", f"magic {magic!r} is not {MAGIC!r}")
    if version != PROTOCOL_VERSION:
        raise MalformedPacket(
            "bad_version", f"protocol version {version}, this side speaks {PROTOCOL_VERSION}"
        )
    expected = HEADER.size + 4 * count + _CRC.size
    if len(data) != expected:
        reason = "truncated" if len(data) < expected else "bad_length"
        raise MalformedPacket(reason, f"{len(data)} bytes for {count} floats (want {expected})")
    (crc,) = _CRC.unpack_from(data, expected - _CRC.size)
    if crc != zlib.crc32(data[: expected - _CRC.size]):
        raise MalformedPacket("bad_checksum", "crc32 does not match")
    try:
        kind = MessageKind(kind)
    except ValueError:
        raise MalformedPacket("bad_kind", f"unknown message kind {kind}") from None
    payload = np.frombuffer(data, dtype="<f4", count=count, offset=HEADER.size).astype(np.float32)
    if not (np.isfinite(payload).all() and math.isfinite(sent) and math.isfinite(echo)):
        raise MalformedPacket("non_finite", "NaN or infinite value in the packet")
    return Packet(kind, seq, sent, payload, session, ack, echo, flags)


class PacketFilter:
    """Receiver-side admission: checks, sequencing and staleness, with a counter per reason.

    A packet is acted on only if it decodes (:func:`decode`), has one of the
    ``kinds`` expected by this side, the payload length that kind needs, comes
    from the current session, carries a sequence number above every one accepted
    before (a duplicate or a replayed packet has one at or below it), and is not
    stale. Staleness does not assume the two clocks agree: ``delay = receive_time -
    sent_time`` is clock offset plus transit, its running minimum estimates the
    offset plus the fastest transit, and a packet whose delay exceeds that minimum
    by more than ``max_age`` spent too long on the way.

    A packet of ``session_starters`` (the client's reset) from another session,
    if not stale, starts a new session: a restarted client is accepted again.

    Args:
        kinds: the message kinds this side accepts.

    Keyword Args:
        payload_sizes: required payload length per kind (kinds absent: any length).
        max_age: how much later than the fastest packet seen a packet may arrive, s.
        session_starters: kinds that may open a new session.

    Examples:
        >>> f = PacketFilter([MessageKind.COMMAND], payload_sizes={MessageKind.COMMAND: 2})
        >>> cmd = lambda seq: encode(Packet(MessageKind.COMMAND, seq=seq, sent_time=0.0, payload=[0, 0]))
        >>> [f.accept(cmd(s), receive_time=0.001) is not None for s in (1, 2, 2, 1, 3)]
        [True, True, False, False, True]
        >>> f.counts["accepted"], f.counts["duplicate"], f.counts["out_of_order"]
        (3, 1, 1)
        >>> f.accept(b"\\x00" * 10, receive_time=0.0) is None, f.counts["truncated"]
        (True, 1)
    """

    #: Counter names, in the order a STATS packet carries them.
    REASONS = (
        "accepted",
        "truncated",
        "bad_magic",
        "bad_version",
        "bad_checksum",
        "bad_length",
        "bad_kind",
        "non_finite",
        "unexpected_kind",
        "bad_payload_size",
        "wrong_session",
        "duplicate",
        "out_of_order",
        "stale",
    )

    def __init__(
        self,
        kinds,
        *,
        payload_sizes: dict | None = None,
        max_age: float = 0.05,
        session_starters=(),
    ) -> None:
        if not max_age > 0:
            raise ValueError(f"max_age must be > 0 seconds, got {max_age!r}")
        self.kinds = frozenset(MessageKind(k) for k in kinds)
        self.payload_sizes = {MessageKind(k): int(v) for k, v in (payload_sizes or {}).items()}
        self.max_age = float(max_age)
        self.session_starters = frozenset(MessageKind(k) for k in session_starters)
        self.counts = dict.fromkeys(self.REASONS, 0)
        self.session: int | None = None
        self.last_seq = 0
        self._min_delay = math.inf

    @property
    def rejected(self) -> int:
        """Packets dropped for any reason."""
        return sum(v for k, v in self.counts.items() if k != "accepted")

    def _reject(self, reason: str) -> None:
        self.counts[reason] += 1

    def accept(self, data: bytes, *, receive_time: float) -> Packet | None:
        """The packet if it may be acted on, else ``None`` (and one counter goes up).

        Args:
            data: the datagram.

        Keyword Args:
            receive_time: this side's clock when it arrived, seconds.
        """
        try:
            packet = decode(data)
        except MalformedPacket as err:
            self._reject(err.reason)
            return None
        if packet.kind not in self.kinds:
            self._reject("unexpected_kind")
            return None
        size = self.payload_sizes.get(packet.kind)
        if size is not None and packet.payload.size != size:
            self._reject("bad_payload_size")
            return None
        delay = receive_time - packet.sent_time
        if delay - self._min_delay > self.max_age:
            self._reject("stale")
            return None
        if packet.session != self.session:
            if packet.kind not in self.session_starters and self.session is not None:
                self._reject("wrong_session")
                return None
            self.session, self.last_seq = packet.session, 0
        if packet.seq == self.last_seq:
            self._reject("duplicate")
            return None
        if packet.seq < self.last_seq:
            self._reject("out_of_order")
            return None
        self.last_seq = packet.seq
        self._min_delay = min(self._min_delay, delay)
        self.counts["accepted"] += 1
        return packet
