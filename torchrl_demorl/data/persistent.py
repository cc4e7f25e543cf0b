"""Real transitions on disk as they arrive: a memory-mapped log that survives crashes."""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer

from torchrl_demorl.data.mixed import TRANSITION_KEYS
from torchrl_demorl.validation import check_bool, check_int, check_key, check_keys

__all__ = ["LOG_KEYS", "DiskTransitionLog", "DiskTransitionReader", "TransitionsLostError"]

#: What the log keeps of each transition: SAC's keys and the time-limit flag.
LOG_KEYS: tuple[NestedKey, ...] = (*TRANSITION_KEYS, ("next", "truncated"))

_STORAGE = "storage"
_COMMITTED = "committed.int64"


class TransitionsLostError(RuntimeError):
    """A circular :class:`DiskTransitionLog` overwrote transitions before they were read."""


def _open_counter(path: Path, mode: str) -> np.memmap:
    if mode == "r+" and not path.exists():
        # written whole under another name, then renamed: a reader polling the log never
        # sees the counter empty (an mmap of a 0-byte file fails)
        partial = path.with_name(path.name + ".tmp")
        np.zeros(1, dtype=np.int64).tofile(partial)
        os.replace(partial, path)
    return np.memmap(path, dtype=np.int64, mode=mode, shape=(1,))


class DiskTransitionLog:
    """Append-only log of real transitions in a TorchRL ``LazyMemmapStorage``.

    Each :meth:`append` writes one transition into the memory-mapped files of a
    ``TensorDictReplayBuffer(LazyMemmapStorage(scratch_dir=path / "storage"))``,
    then bumps a separate memory-mapped commit counter. Writes to a shared file
    mapping land in the operating system's page cache at once, so a crash of the
    writing process (even SIGKILL) loses no committed transition, and a
    transition is only counted once all its keys are written. (A power loss can
    still lose what the kernel has not yet written back, a few seconds' worth.)

    Opening a log that already holds transitions continues it: a restarted
    run appends after the last committed one. The storage is circular: beyond
    ``capacity`` the oldest transitions are overwritten.

    Why not ``ReplayBuffer.dumps`` checkpoints: those are written every so often
    and lose what arrived since; here nothing is lost and nothing is copied.

    Args:
        path: directory of the log.

    Keyword Args:
        capacity: transitions kept.
        keys: the keys kept of each transition.

    Examples:
        >>> import tempfile
        >>> from tensordict import TensorDict
        >>> step = TensorDict(
        ...     {"observation": torch.zeros(3), "action": torch.zeros(1),
        ...      "next": {"observation": torch.ones(3), "reward": torch.ones(1),
        ...               "terminated": torch.zeros(1, dtype=torch.bool),
        ...               "truncated": torch.zeros(1, dtype=torch.bool),
        ...               "done": torch.zeros(1, dtype=torch.bool)}}, [])
        >>> root = tempfile.mkdtemp()
        >>> log = DiskTransitionLog(root, capacity=100)
        >>> for _ in range(5):
        ...     count = log.append(step)
        >>> del log  # "crash"
        >>> DiskTransitionLog(root, capacity=100).committed  # a restart continues
        5
        >>> reader = DiskTransitionReader(root)
        >>> reader.read_new()["next", "reward"].shape, len(reader.read_new())
        (torch.Size([5, 1]), 0)
    """

    def __init__(
        self,
        path: str | Path,
        *,
        capacity: int,
        keys: Sequence[NestedKey] = LOG_KEYS,
    ) -> None:
        capacity = check_int("capacity", capacity, 1)
        self.keys = tuple(check_key("a logged key", key) for key in keys)
        if not self.keys:
            raise ValueError(f"keys must name at least one entry to log (e.g. {LOG_KEYS})")
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.capacity = capacity
        # existsok=True: reopening maps the files already there instead of failing.
        self.buffer = TensorDictReplayBuffer(
            storage=LazyMemmapStorage(
                self.capacity, scratch_dir=self.path / _STORAGE, existsok=True
            ),
        )
        self._counter = _open_counter(self.path / _COMMITTED, "r+")
        committed = int(self._counter[0])
        if committed > 0:
            self._reopen(committed)

    def _reopen(self, committed: int) -> None:
        stored = TensorDict.load_memmap(self.path / _STORAGE)
        if stored.shape[0] != self.capacity:
            raise ValueError(
                f"{self.path} holds a log of capacity {stored.shape[0]}, not {self.capacity}; "
                "reopen it with the capacity it was made with"
            )
        # Copied to memory before the storage maps the same files again.
        kept = stored[: min(committed, self.capacity)].clone()
        del stored
        self.buffer.extend(kept)
        self.buffer._writer.load_state_dict({"_cursor": committed % self.capacity})

    @property
    def committed(self) -> int:
        """Transitions appended so far, over the log's whole life (restarts included)."""
        return int(self._counter[0])

    def append(self, transition: TensorDictBase) -> int:
        """Write one transition (batch size ``[]``) and commit it; returns the new count."""
        if transition.batch_size != ():
            raise ValueError(
                f"append takes one transition (batch size []); got batch size "
                f"{list(transition.batch_size)}: append its rows one at a time"
            )
        check_keys("the appended transition", transition, self.keys)
        self.buffer.add(transition.select(*self.keys).to("cpu"))
        count = self.committed + 1
        self._counter[0] = count  # after the row: a counted transition is complete
        return count


class DiskTransitionReader:
    """Read a :class:`DiskTransitionLog` that another process writes.

    Args:
        path: the log's directory.

    Keyword Args:
        start: first transition to return (0: all of them).
        allow_loss: what a read does when the circular log has overwritten transitions
            this reader never read (it wraps faster than it is read, or a reader starts
            on a log that has wrapped): ``False`` (default) raises
            :class:`TransitionsLostError` naming how many; ``True`` reads on from the
            oldest kept one, counting the others in :attr:`lost`.

    Examples:
        >>> import tempfile
        >>> len(DiskTransitionReader(tempfile.mkdtemp()).read_new())  # nothing yet
        0
        >>> from tensordict import TensorDict
        >>> flag = torch.zeros(1, dtype=torch.bool)
        >>> step = TensorDict(
        ...     {"observation": torch.zeros(3), "action": torch.zeros(1),
        ...      "next": {"observation": torch.ones(3), "reward": torch.ones(1),
        ...               "terminated": flag, "truncated": flag, "done": flag}}, [])
        >>> root = tempfile.mkdtemp()
        >>> log = DiskTransitionLog(root, capacity=2)
        >>> for _ in range(3):
        ...     _ = log.append(step)
        >>> DiskTransitionReader(root).read_new()
        Traceback (most recent call last):
        ...
        torchrl_demorl.data.persistent.TransitionsLostError: ...lost 1 of 3 transitions...
        >>> reader = DiskTransitionReader(root, allow_loss=True)
        >>> len(reader.read_new()), reader.lost
        (2, 1)
    """

    def __init__(self, path: str | Path, *, start: int = 0, allow_loss: bool = False) -> None:
        self.path = Path(path)
        self.position = check_int("start", start, 0)
        self.allow_loss = check_bool("allow_loss", allow_loss)
        self._stored: TensorDictBase | None = None
        self.lost = 0  # transitions overwritten before this reader got to them

    @property
    def committed(self) -> int:
        counter = self.path / _COMMITTED
        try:  # absent, or (a log written before the atomic counter) not written yet
            if counter.stat().st_size < np.dtype(np.int64).itemsize:
                return 0
        except FileNotFoundError:
            return 0
        return int(_open_counter(counter, "r")[0])

    def read_new(self, *, max_items: int | None = None) -> TensorDictBase:
        """The transitions committed since the last call, as a ``[n]`` TensorDict (a copy)."""
        committed = self.committed
        if max_items is not None:
            committed = min(committed, self.position + max_items)
        if committed <= self.position:
            if self._stored is None:
                return TensorDict({}, batch_size=[0])
            return self._stored[:0].clone()
        if self._stored is None:
            self._stored = TensorDict.load_memmap(self.path / _STORAGE)
        capacity = self._stored.shape[0]
        if committed - self.position > capacity:
            lost = committed - self.position - capacity
            if not self.allow_loss:
                raise TransitionsLostError(
                    f"the transition log {self.path} (capacity {capacity}) overwrote "
                    f"transitions {self.position}..{self.position + lost - 1} before they "
                    f"were read: lost {lost} of {committed} transitions; give the log a "
                    "capacity of at least the run's steps (recipes/hil.py: "
                    "task.link.log_capacity >= task.total_steps), or read it with "
                    "allow_loss=True to go on without them"
                )
            self.lost += lost
            self.position = committed - capacity
        index = torch.arange(self.position, committed) % capacity
        out = self._stored[index].clone()
        self.position = committed
        return out

    def wait(self, count: int, *, timeout: float) -> bool:
        """Wait until ``count`` transitions are committed; ``False`` on timeout."""
        deadline = time.monotonic() + timeout
        while self.committed < count:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True
