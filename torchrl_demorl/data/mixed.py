"""Mixed sampling from the real buffer ``D_ENV`` and the imagined buffer ``D_MPC``."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import LazyTensorStorage, ReplayBuffer, TensorDictReplayBuffer

from torchrl_demorl.validation import (
    check_device,
    check_int,
    check_key,
    check_keys,
    check_range,
    key_name,
)

#: The keys SAC's loss reads; both buffers store (at least) these.
TRANSITION_KEYS: tuple[NestedKey, ...] = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "terminated"),
    ("next", "done"),
)


def make_transition_buffer(
    capacity: int, *, device: torch.device | str = "cpu", batch_size: int | None = None
) -> TensorDictReplayBuffer:
    """A TorchRL ``TensorDictReplayBuffer`` over a ``LazyTensorStorage``.

    Args:
        capacity: maximum number of transitions (oldest are overwritten).

    Keyword Args:
        device: storage device.
        batch_size: default sample size.

    Examples:
        >>> rb = make_transition_buffer(1000)
        >>> len(rb)
        0
    """
    capacity = check_int("buffer capacity", capacity, 1)
    if batch_size is not None:
        batch_size = check_int("batch_size", batch_size, 1)
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(capacity, device=check_device(device)), batch_size=batch_size
    )


def imagined_capacity(
    *, start_states: int, horizon: int, rounds_per_epoch: int, retain_epochs: int
) -> int:
    """``D_MPC`` capacity as MBPO sizes it: transitions per epoch x epochs retained.

    Examples:
        >>> imagined_capacity(start_states=400, horizon=15, rounds_per_epoch=4, retain_epochs=5)
        120000
    """
    counts = (start_states, horizon, rounds_per_epoch, retain_epochs)
    names = ("start_states", "horizon", "rounds_per_epoch", "retain_epochs")
    start_states, horizon, rounds_per_epoch, retain_epochs = (
        check_int(name, count, 1) for name, count in zip(names, counts, strict=True)
    )
    return start_states * horizon * rounds_per_epoch * retain_epochs


class MixedReplayBuffer:
    """Samples ``real_ratio`` of each batch from ``D_ENV``, the rest from ``D_MPC``.

    MBPO trains SAC on 5% real and 95% imagined transitions; MoPAC on 80%
    real. The real count is ``round(real_ratio * batch_size)``, the same in
    every batch (MBPO and mbrl-lib take ``int()``; rounding is within half a
    row of the ratio, and draws no random number, so the rest of a run's
    random stream does not depend on it). A ratio strictly inside ``(0, 1)``
    that rounds to no real row (``0.05`` of ``8`` is ``0.4``) or no imagined
    row is refused, naming the smallest batch that gives one: silently
    training on one buffer alone is not what the ratio asked for. While ``D_MPC`` is empty (before the first imagined rollout, or in
    the model-free preset) the whole batch comes from ``D_ENV``. Only
    :data:`TRANSITION_KEYS` (or ``keys``) are returned, so extra keys of
    either buffer (e.g. ``truncated``, the model's member index) don't clash.

    With ``imagined_key`` each batch also says which rows came from ``D_MPC``: a bool
    ``[batch_size]`` entry, ``True`` on the imagined rows (the last ones of a batch),
    e.g. for :class:`~torchrl_demorl.objectives.PlannedActionConstraint`; the mark is one
    cached tensor per split, set into each batch (a few us, ~1 % of a batch's sampling).

    Args:
        real: the real-transition buffer ``D_ENV``.
        imagined: the imagined-transition buffer ``D_MPC`` (or ``None``).

    Keyword Args:
        real_ratio: fraction in ``[0, 1]`` of each batch drawn from ``D_ENV``.
        batch_size: total batch size.
        keys: keys to return.
        imagined_key: where to mark the imagined rows (``None``: no mark, as before); a key
            of its own, not one of ``keys`` (the mark would overwrite it).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> def fake(n, value):
        ...     return TensorDict({"observation": torch.full((n, 2), value), "action": torch.zeros(n, 1),
        ...         "next": {"observation": torch.zeros(n, 2), "reward": torch.zeros(n, 1),
        ...                  "terminated": torch.zeros(n, 1, dtype=torch.bool),
        ...                  "done": torch.zeros(n, 1, dtype=torch.bool)}}, [n])
        >>> real, imagined = make_transition_buffer(100), make_transition_buffer(100)
        >>> _ = real.extend(fake(50, 1.0)); _ = imagined.extend(fake(50, 0.0))
        >>> batch = MixedReplayBuffer(real, imagined, real_ratio=0.25, batch_size=8).sample()
        >>> int(batch["observation"][:, 0].sum())  # 2 of 8 are real
        2
        >>> mixed = MixedReplayBuffer(real, imagined, real_ratio=0.25, batch_size=8,
        ...     imagined_key="imagined")
        >>> mixed.sample()["imagined"].tolist()
        [False, False, True, True, True, True, True, True]
    """

    def __init__(
        self,
        real: ReplayBuffer,
        imagined: ReplayBuffer | None,
        *,
        real_ratio: float,
        batch_size: int,
        keys: Sequence[NestedKey] = TRANSITION_KEYS,
        imagined_key: NestedKey | None = None,
    ) -> None:
        for name, buffer in (("real", real), ("imagined", imagined)):
            if not isinstance(buffer, ReplayBuffer) and not (name == "imagined" and buffer is None):
                raise TypeError(
                    f"{name} must be a torchrl ReplayBuffer (e.g. make_transition_buffer)"
                    f"{' or None' if name == 'imagined' else ''}, got {type(buffer).__name__}"
                )
        self.real = real
        self.imagined = imagined
        self.batch_size = check_int("batch_size", batch_size, 1)
        if isinstance(keys, str):  # it would iterate over its letters
            raise TypeError(
                f"keys must be a list of keys, got the one key {keys!r}: use [{keys!r}]"
            )
        self.keys = [check_key("each of keys", key) for key in keys]
        if not self.keys:
            raise ValueError("keys must name at least one key to return; got none")
        if imagined_key is not None:
            check_key("imagined_key", imagined_key)
            names = {key_name(key) for key in self.keys}
            if key_name(imagined_key) in names or any(
                n.startswith(key_name(imagined_key) + ".") for n in names
            ):
                raise ValueError(
                    f"imagined_key={imagined_key!r} is one of the returned keys: the mark would "
                    "overwrite the transitions' own entry; use a key of its own, e.g. 'imagined'"
                )
        self.imagined_key = imagined_key
        self._marks: dict[tuple[int, int], torch.Tensor] = {}
        self.real_ratio = real_ratio

    @property
    def real_ratio(self) -> float:
        return self._real_ratio

    @real_ratio.setter
    def real_ratio(self, value: float) -> None:
        value = check_range("real_ratio", value, 0, 1)
        num_real = round(self.batch_size * value)
        if 0.0 < value < 1.0 and num_real in (0, self.batch_size):
            which, share = ("real", value) if num_real == 0 else ("imagined", 1.0 - value)
            smallest = math.ceil(0.5 / share + 1e-9)
            raise ValueError(
                f"real_ratio={value:g} of batch_size={self.batch_size} is "
                f"{self.batch_size * value:g} real rows, which rounds to no {which} row in every "
                f"batch: use batch_size >= {smallest}, or real_ratio 0 or 1 for one buffer alone"
            )
        self._real_ratio = value

    def split(self) -> tuple[int, int]:
        """``(real, imagined)`` counts of the next batch.

        Examples:
            >>> from tensordict import TensorDict
            >>> real, imagined = make_transition_buffer(10), make_transition_buffer(10)
            >>> _ = real.extend(TensorDict({"x": torch.zeros(5)}, [5]))
            >>> _ = imagined.extend(TensorDict({"x": torch.zeros(5)}, [5]))
            >>> MixedReplayBuffer(real, imagined, real_ratio=0.05, batch_size=256).split()
            (13, 243)
            >>> MixedReplayBuffer(real, imagined, real_ratio=0.05, batch_size=8)
            Traceback (most recent call last):
            ...
            ValueError: real_ratio=0.05 of batch_size=8 is 0.4 real rows, which rounds to no real row in every batch: use batch_size >= 11, or real_ratio 0 or 1 for one buffer alone
        """
        if self.imagined is None or len(self.imagined) == 0:
            return self.batch_size, 0
        num_real = 0 if len(self.real) == 0 else round(self.batch_size * self._real_ratio)
        return num_real, self.batch_size - num_real

    def sample(self) -> TensorDictBase:
        """One mixed batch of ``batch_size`` transitions."""
        num_real, num_imagined = self.split()
        if num_real and len(self.real) == 0:
            raise RuntimeError("both replay buffers are empty: nothing to sample")
        parts = {}
        for name, buffer, count in (
            ("the real buffer (D_ENV)", self.real, num_real),
            ("the imagined buffer (D_MPC)", self.imagined, num_imagined),
        ):
            if count:
                part = buffer.sample(count)
                check_keys(f"{name}'s transitions", part, self.keys)
                parts[name] = part.select(*self.keys)
        if len(parts) == 1:
            return self._mark(next(iter(parts.values())), num_real)
        (real_name, real), (imagined_name, imagined) = parts.items()
        for key in self.keys:  # torch.cat would promote dtypes or fail with no key named
            a, b = real.get(key), imagined.get(key)
            if a.shape[1:] != b.shape[1:] or a.dtype != b.dtype:
                raise ValueError(
                    f"{key!r} differs between {real_name} ({a.dtype}, {list(a.shape[1:])} per "
                    f"transition) and {imagined_name} ({b.dtype}, {list(b.shape[1:])}): both "
                    "buffers must store the same transitions"
                )
        return self._mark(torch.cat([real, imagined], 0), num_real)

    def _mark(self, batch: TensorDictBase, num_real: int) -> TensorDictBase:
        """``imagined_key``: ``True`` on the rows after the first ``num_real`` (the imagined)."""
        if self.imagined_key is None:
            return batch
        n = batch.shape[0]
        cached = self._marks.get((n, num_real))
        if cached is None:  # one tensor per split, reused (read-only: do not write into it)
            device = batch.get(self.keys[0]).device
            cached = self._marks[(n, num_real)] = torch.arange(n, device=device) >= num_real
        return batch.set(self.imagined_key, cached)
