"""How a DataLoader worker sends a batch of targets to the main process, cheaply.

torch moves each tensor of a worker's batch through its own shared-memory file and passes its
descriptor through the worker's pipe (~0.1 ms a tensor on each side). Pickled as bytes through
the pipe instead, a targets-only batch (~0.3 MB at batch 8, stride 16, 6 cameras) costs
~0.3 ms of CPU on each side, most of it in the pipe's system calls (64 KB at a time). Both cost
more than making the targets. So a worker process keeps one pool of slots in shared memory,
which reaches the main process once, with the first batch that uses it. After that, a batch is
copied into a free slot and only its layout goes through the pipe (~1 KB); the main process's
tensors are views of the slot (no copy), and the slot is free again when they are all gone.

A batch goes as bytes through the pipe (every int64 array in the narrowest integer type that
holds its values, ``bins``: uint8) when no slot is free (the main process holds on to many
batches) or it is larger than a slot, and through torch's shared memory when it is large (images).
"""

from __future__ import annotations

import itertools
import os
import uuid
import weakref
from typing import Any, Mapping

import numpy as np
import torch

__all__ = ["PIPE_BYTES", "TargetsBatch", "batch_from_wire", "batch_from_slot"]

#: Batches up to this size (bytes of their tensors) go from a DataLoader worker through a slot or
#: as bytes through its pipe; larger ones (images) through shared memory, torch's way.
PIPE_BYTES = 4 << 20

_SLOTS = 8  # per worker; a DataLoader has at most prefetch_factor * num_workers batches in flight
_ALIGN = 64
_HEADER = _ALIGN  # the slots' busy flags (uint8), then the slots


class TargetsBatch(dict):
    """The dict :func:`~depthlabels.model.collate_targets` makes: tensors with a leading B axis,
    lists for other values. Pickled in a DataLoader worker (which is how a batch leaves it), a small
    batch goes through the worker's slot pool or pipe (see the module's docstring)."""

    def __init__(self, *args: Any, narrow: Mapping[str, np.ndarray] | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.narrow = dict(narrow or {})  # int64 tensors' values in a narrower dtype, when known

    def __reduce__(self):
        wire = getattr(self, "wire", None)
        if wire is not None and self._made_from != self._contents():  # changed since prepare()
            if isinstance(wire, _SlotMessage):
                wire.release()
            wire = None
        if wire is None:
            wire = self.wire = self._wire()
            self._made_from = self._contents()
        if wire is False:
            return (TargetsBatch, (dict(self),))
        if isinstance(wire, _SlotMessage):
            return wire.reduce()
        return (batch_from_wire, (wire,))

    def prepare(self) -> TargetsBatch:
        """In a DataLoader worker: make what is sent now, in the worker's thread, rather than in the
        queue's feeder thread (which pickles while holding the GIL the worker needs)."""
        if torch.utils.data.get_worker_info() is not None:
            wire = self._small() and _WorkerPool.get().put(self)
            self.wire, self._made_from = wire or self._wire(), self._contents()
        return self

    def _contents(self) -> list[tuple[str, int]]:
        return [(k, id(v)) for k, v in self.items()]

    def _small(self) -> bool:
        """Whether the batch goes through a slot or the pipe: CPU tensors without grad, PIPE_BYTES at most."""
        tensors = [v for v in self.values() if isinstance(v, torch.Tensor)]
        return sum(v.nbytes for v in tensors) <= PIPE_BYTES and not any(
            v.device.type != "cpu" or v.requires_grad for v in tensors)

    def _wire(self) -> dict[str, Any] | bool:
        """Numpy arrays (int64 ones narrowed) and other values, or False for torch's shared memory."""
        if not self._small():
            return False
        return {k: (_Narrowed(self.narrow[k]) if k in self.narrow else _to_wire(v)) if isinstance(v, torch.Tensor)
                else v for k, v in self.items()}


class _Narrowed:
    """An int64 array sent in a narrower integer type."""

    def __init__(self, array: np.ndarray) -> None:
        self.array = array


def _to_wire(tensor: torch.Tensor) -> np.ndarray | _Narrowed:
    """A tensor's numpy array; an int64 one narrowed to uint8 / int16 when its values fit."""
    array = tensor.numpy()
    if array.dtype == np.int64 and array.size:
        lo, hi = int(array.min()), int(array.max())
        for narrow in (np.uint8, np.int16):
            info = np.iinfo(narrow)
            if info.min <= lo and hi <= info.max:
                return _Narrowed(array.astype(narrow))
    return array


def batch_from_wire(arrays: dict[str, Any]) -> TargetsBatch:
    """The batch that came as bytes through the pipe."""
    out = TargetsBatch()
    for key, value in arrays.items():
        if isinstance(value, _Narrowed):
            value = value.array.astype(np.int64)
        out[key] = torch.from_numpy(value) if isinstance(value, np.ndarray) else value
    return out


# ---- the slot pool ------------------------------------------------------------------------------


class _WorkerPool:
    """A worker process's slots in shared memory: a uint8 tensor of ``_HEADER`` busy flags (1 while the
    main process has not copied a slot out) and ``_SLOTS`` slots of ``capacity`` bytes."""

    _current: _WorkerPool | None = None  # of this process
    _ids = itertools.count()

    def __init__(self, capacity: int) -> None:
        self.pid = os.getpid()
        self.id = (self.pid, uuid.uuid4().hex, next(self._ids))  # unique across pid reuse
        self.capacity = capacity
        self.tensor = torch.zeros(_HEADER + _SLOTS * capacity, dtype=torch.uint8).share_memory_()
        self.memory = self.tensor.numpy()
        self.sent = False  # set when the first message that uses the pool is pickled

    @classmethod
    def get(cls) -> _WorkerPool:
        """This process's pool (one made after a fork is the child's own)."""
        pool = cls._current
        if pool is None or pool.pid != os.getpid():
            pool = cls._current = _EmptyPool()
        return pool

    def put(self, batch: Mapping[str, Any]) -> _SlotMessage | None:
        """``batch``'s tensors copied into a free slot, or None (no free slot: send it through the pipe)."""
        layout, offset = [], 0
        for key, value in batch.items():
            if isinstance(value, torch.Tensor):
                layout.append((key, str(value.numpy().dtype.str), tuple(value.shape), offset))
                offset += -(-value.nbytes // _ALIGN) * _ALIGN
            else:
                layout.append((key, None, value, None))
        if offset > self.capacity:  # a larger batch than the pool's first: a larger pool
            pool = _WorkerPool._current = _WorkerPool(max(2 * self.capacity, _capacity(offset)))
            return pool.put(batch)
        free = np.flatnonzero(self.memory[:_SLOTS] == 0)
        if not free.size:
            return None
        slot = int(free[0])
        base = _HEADER + slot * self.capacity
        for key, dtype, shape, start in layout:
            if dtype is not None:
                array = batch[key].numpy()
                view = np.ndarray(shape, np.dtype(dtype), self.memory, base + start)
                view[...] = array
        self.memory[slot] = 1
        return _SlotMessage(self, slot, layout)


class _EmptyPool(_WorkerPool):
    """No pool yet: the first batch makes one sized for it."""

    def __init__(self) -> None:
        self.pid = os.getpid()
        self.capacity = 0


def _capacity(nbytes: int) -> int:
    """Slot size for batches of ``nbytes``: a quarter more, in 64 KB steps."""
    return -(-(nbytes + nbytes // 4) // (64 << 10)) * (64 << 10)


class _SlotMessage:
    """What the pipe carries for a batch in a slot: the pool (only with its first message), the slot
    and the arrays' layout in it."""

    def __init__(self, pool: _WorkerPool, slot: int, layout: list) -> None:
        self.pool, self.slot, self.layout = pool, slot, layout

    def release(self) -> None:
        """Free the slot without sending it (the batch changed after it was copied in)."""
        self.pool.memory[self.slot] = 0

    def reduce(self):
        # Pickled in the queue's feeder thread, in the order the batches are sent: the first
        # message of a pool carries it, and the main process unpickles that one first.
        tensor = None if self.pool.sent else self.pool.tensor
        self.pool.sent = True
        return (batch_from_slot, (self.pool.id, tensor, self.pool.capacity, self.slot, self.layout))


#: The main process's view of the workers' pools, by pool id.
_RECEIVED: dict[tuple, tuple[torch.Tensor, np.ndarray]] = {}


def batch_from_slot(pool_id: tuple, tensor: torch.Tensor | None, capacity: int, slot: int,
                    layout: list) -> TargetsBatch:
    """In the main process: the batch in ``slot`` of a worker's pool, as tensors viewing the slot.

    The slot is freed (its flag reset, so the worker may write it again) when the last of them is
    gone: they view one array of the slot, whose finalizer resets the flag.
    """
    if tensor is not None:
        _receive_pool(pool_id, tensor)
    memory = _RECEIVED.get(pool_id, (None, None))[1]
    if memory is None:
        raise RuntimeError(f"depthlabels: a DataLoader worker (pid {pool_id[0]}) sent a batch through a "
                           "shared-memory pool this process has not received; batches of a worker must be "
                           "unpickled in the process that started it, in the order they were sent")
    base = _HEADER + slot * capacity
    owner = _SlotOwner(memory[base:base + capacity])
    weakref.finalize(owner, _free_slot, memory, slot)
    held = np.asarray(owner)  # every tensor below views it, and keeps ``owner`` alive
    out = TargetsBatch()
    for key, dtype, shape, start in layout:
        if dtype is None:
            out[key] = shape  # a value other than a tensor
        else:
            out[key] = torch.from_numpy(np.ndarray(shape, np.dtype(dtype), held, start))
    return out


class _SlotOwner:
    """A slot's bytes as an object that numpy's views keep alive. (Views of a numpy view keep the
    array that owns the memory, the whole pool, instead: a finalizer on the slice would run at once.)"""

    def __init__(self, array: np.ndarray) -> None:
        self._array = array
        self.__array_interface__ = array.__array_interface__


def _free_slot(memory: np.ndarray, slot: int) -> None:
    memory[slot] = 0


def _receive_pool(pool_id: tuple, tensor: torch.Tensor) -> None:
    """Keep a new pool; drop the pools of workers that are gone and the pool it replaces."""
    pid = pool_id[0]
    for old in list(_RECEIVED):
        # a worker's earlier pool: its batches were all unpickled before this one (one pipe, in order)
        if old[0] == pid or not _alive(old[0]):
            del _RECEIVED[old]
    _RECEIVED[pool_id] = (tensor, tensor.numpy())


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process under a reused pid: keep the pool
        return True
    return True
