"""How a DataLoader worker sends a batch of targets to the main process, cheaply.

torch moves each tensor of a worker's batch through its own shared-memory file and passes its
descriptor through the worker's pipe (~0.1 ms a tensor on each side). Pickled as bytes through
the pipe instead, a targets-only batch (~0.3 MB at batch 8, stride 16, 6 cameras) costs
~0.3 ms of CPU on each side on the 2-core development machine, most of it in the pipe's system
calls (64 KB at a time). Both cost more than making the targets. So a worker process keeps one
pool of slots in shared memory, which reaches the main process once, with the first batch that
uses it. A batch is made in a free slot (``OnlineTargetsDataset`` makes its maps there) or copied
into one when it is sent, and only its layout goes through the pipe (~1 KB); the main process's
tensors view the slot (no copy), and the slot is free again when they are all gone. A batch
larger than the pool's slots gets a new pool of larger slots.

This is how :class:`TargetsBatch` is pickled by ``multiprocessing``'s ``ForkingPickler`` (a
DataLoader worker's queue) inside a worker, when it sends the batch. Everywhere else (``pickle``,
``copy``, ``torch.save``, ``ForkingPickler`` in the main process) it is an ordinary dict of tensors.
A batch goes as bytes through the pipe (an int64 array as uint8 or int16 when its values fit)
when no slot is free (the main process holds on to that many batches, or to views of them), and
torch's way when it is large (images, over ``PIPE_BYTES``) or holds a tensor numpy cannot (bfloat16).

Limits. The main process keeps a worker's pool mapped until a newer pool arrives from that worker
or any pool arrives after the worker is gone, so the last loader's pools (a few MB) stay mapped
until the next loader's arrive. The busy flags are plain byte stores: the worker's writes reach
the main process before the pipe message that names them (a system call orders them), and the
main process frees a slot after its last read of it, which x86 keeps in order; weakly ordered
CPUs are not proven safe.
"""

from __future__ import annotations

import itertools
import math
import os
import threading
import uuid
import weakref
from multiprocessing.reduction import ForkingPickler
from typing import Any, Mapping

import numpy as np
import torch

__all__ = ["PIPE_BYTES", "TargetsBatch", "batch_from_wire", "batch_from_slot"]

#: Batches up to this size (bytes of their tensors) go from a DataLoader worker through a slot or
#: as bytes through its pipe; larger ones (images) through shared memory, torch's way.
PIPE_BYTES = 4 << 20

#: Slots of a worker's pool: at most _SLOTS (each batch in flight, and each the main process holds,
#: takes one; with none free a batch goes through the pipe) and at most _POOL_BYTES in all, but 3 at least.
_SLOTS = 8
_POOL_BYTES = 16 << 20
_ALIGN = 64
_HEADER = _ALIGN  # the slots' busy flags (uint8), then the slots


class TargetsBatch(dict):
    """The dict :func:`~depthlabels.model.collate_targets` makes: tensors with a leading B axis,
    lists for other values. Sent from a DataLoader worker, a small batch goes through the worker's
    slot pool (see the module's docstring); otherwise it pickles and copies as a plain dict does."""

    def __init__(self, *args: Any, slot: SlotBuffer | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.slot = slot  # the worker's slot its maps were made in, if any

    def __reduce__(self):
        return (TargetsBatch, (dict(self),))


def _reduce_for_queue(batch: TargetsBatch):
    """``ForkingPickler``'s reduction of a :class:`TargetsBatch`: in a DataLoader worker, a small
    batch through a slot of the worker's pool, or as bytes through the pipe when no slot is free.

    It runs in the queue's feeder thread when the batch is sent, so it sees the batch as it is
    then (changed after ``collate_targets`` or not). Whatever it cannot send this way (a tensor
    numpy cannot hold) goes torch's way: an exception here would lose the batch.
    """
    if torch.utils.data.get_worker_info() is not None and _small(batch):
        try:
            message = _WorkerPool.get().put(batch, batch.slot)
            if message is not None:
                return message.reduce()
            return (batch_from_wire, ({k: (_to_wire(v) if isinstance(v, torch.Tensor) else v)
                                       for k, v in batch.items()},))
        except TypeError:  # a dtype numpy has no type for (bfloat16, ...)
            pass
    return (TargetsBatch, (dict(batch),))


ForkingPickler.register(TargetsBatch, _reduce_for_queue)


def _small(batch: Mapping[str, Any]) -> bool:
    """Whether a batch goes through a slot or the pipe: dense (strided) CPU tensors without grad,
    PIPE_BYTES at most; others (sparse...) go torch's way. Conjugate and negative views are sent
    resolved (torch's own way drops those bits)."""
    tensors = [v for v in batch.values() if isinstance(v, torch.Tensor)]
    return all(v.layout == torch.strided and v.is_cpu and not v.requires_grad for v in tensors) and sum(
        v.nbytes for v in tensors) <= PIPE_BYTES


class _Narrowed:
    """An int64 array sent in a narrower integer type."""

    def __init__(self, array: np.ndarray) -> None:
        self.array = array


def _to_wire(tensor: torch.Tensor) -> np.ndarray | _Narrowed:
    """A tensor's numpy array; an int64 one narrowed to uint8 / int16 when its values fit."""
    array = tensor.resolve_conj().resolve_neg().numpy()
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
    """A worker process's slots in shared memory: a uint8 tensor of ``_HEADER`` busy flags (1 from
    the moment a slot is taken until the main process lets go of its batch) and ``slots`` slots of
    ``capacity`` bytes. Slots are taken by the worker's thread (``__getitems__``) and its queue's
    feeder thread (sending), under a lock."""

    _current: _WorkerPool | None = None  # of this process
    _ids = itertools.count()

    def __init__(self, capacity: int) -> None:
        self.pid = os.getpid()
        self.id = (self.pid, uuid.uuid4().hex, next(self._ids))  # unique across pid reuse
        self.capacity = capacity
        self.slots = max(3, min(_SLOTS, _POOL_BYTES // capacity))
        self.tensor = torch.zeros(_HEADER + self.slots * capacity, dtype=torch.uint8).share_memory_()
        self.memory = self.tensor.numpy()
        self.sent = False  # set when the first message that uses the pool is pickled
        self._lock = threading.Lock()

    @classmethod
    def get(cls) -> _WorkerPool:
        """This process's pool (one made after a fork is the child's own)."""
        pool = cls._current
        if pool is None or pool.pid != os.getpid():
            pool = cls._current = _EmptyPool()
        return pool

    def reserve(self) -> SlotBuffer | None:
        """A free slot, taken (None: every slot is taken)."""
        with self._lock:
            slot = self.memory[:self.slots].tobytes().find(0)  # the first free one
            if slot < 0:
                return None
            self.memory[slot] = 1
        return SlotBuffer(self, slot)

    def put(self, batch: Mapping[str, Any], reserved: SlotBuffer | None = None) -> _SlotMessage | None:
        """The message of ``batch`` in a slot: its tensors that already lie in ``reserved`` (a slot taken
        for it and not sent yet) stay where they are, the others are copied in. None when no slot is
        free (send it through the pipe)."""
        tensors = {k: v for k, v in batch.items() if isinstance(v, torch.Tensor)}
        dtypes = {k: _numpy_dtype(v) for k, v in tensors.items()}  # TypeError: none (bfloat16...)
        usable = reserved is not None and reserved.pool is self and not reserved.claimed
        starts = {k: reserved.offset_of(v) for k, v in tensors.items()} if usable else {}
        buffer = reserved if usable and reserved.room_for(tensors, starts) else None
        if buffer is None:
            starts = {}
            total = sum(_aligned(v.nbytes) for v in tensors.values())
            if total > self.capacity:  # a larger batch than the pool's first: a larger pool
                pool = _WorkerPool._current = _WorkerPool(max(2 * self.capacity, _capacity(total)))
                return pool.put(batch)
            buffer = self.reserve()
            if buffer is None:
                return None
        layout = []
        for key, value in batch.items():
            if key not in tensors:
                layout.append((key, None, value, None))
                continue
            start = starts.get(key)
            if start is None:  # not made in this slot: copied in
                array = tensors[key].resolve_conj().resolve_neg().numpy()
                copy = buffer.empty(array.shape, array.dtype)
                copy[...] = array
                start = buffer.offset_of(copy)
            layout.append((key, dtypes[key], tuple(value.shape), start))
        buffer.claimed = True  # a second batch made of the same tensors is copied into a slot of its own
        return _SlotMessage(buffer, layout)


class _EmptyPool(_WorkerPool):
    """No pool yet: the first batch makes one sized for it."""

    def __init__(self) -> None:
        self.pid = os.getpid()
        self.capacity = self.slots = 0

    def reserve(self) -> None:
        return None


#: numpy's dtype string of each torch dtype met so far.
_DTYPE_STR: dict[torch.dtype, str] = {}


def _numpy_dtype(tensor: torch.Tensor) -> str:
    """The numpy dtype string of a tensor's dtype; TypeError for one numpy has no type for."""
    found = _DTYPE_STR.get(tensor.dtype)
    if found is None:
        found = _DTYPE_STR[tensor.dtype] = torch.empty(0, dtype=tensor.dtype).numpy().dtype.str
    return found


def _aligned(nbytes: int) -> int:
    return -(-nbytes // _ALIGN) * _ALIGN


def _capacity(nbytes: int) -> int:
    """Slot size for batches of ``nbytes``: a quarter more, in 64 KB steps."""
    return -(-(nbytes + nbytes // 4) // (64 << 10)) * (64 << 10)


class SlotBuffer:
    """A slot taken in a worker for one batch: :meth:`empty` makes its arrays in place, so the batch
    is made where it is sent from and needs no copy.

    The slot is free again when the arrays made in it are all gone, unless the batch was sent
    (:meth:`hand_over`): the main process then frees it when it lets go of the batch.
    """

    def __init__(self, pool: _WorkerPool, slot: int) -> None:
        self.pool, self.slot = pool, slot
        self._bytes, self._release = _slot_bytes(pool.memory, slot, pool.capacity)  # what arrays made here view
        self._address = self._bytes.__array_interface__["data"][0]
        self.used = 0
        self.claimed = False  # a message holds the slot

    def empty(self, shape: tuple[int, ...], dtype: Any) -> np.ndarray:
        """An uninitialised array in the slot (a plain ``np.empty`` one when the slot is full)."""
        dtype = np.dtype(dtype)
        nbytes = math.prod(shape) * dtype.itemsize
        if self.used + nbytes > self._bytes.size:
            return np.empty(shape, dtype)
        out = np.ndarray(shape, dtype, self._bytes, self.used)
        self.used += _aligned(nbytes)
        return out

    def offset_of(self, array: np.ndarray | torch.Tensor) -> int | None:
        """Where a C-contiguous array (or tensor) made in this slot starts (bytes), else None."""
        if isinstance(array, torch.Tensor):  # data_ptr: ~10x cheaper than numpy's __array_interface__
            address = array.data_ptr()
            contiguous = array.is_contiguous() and not (array.is_conj() or array.is_neg())  # as the bytes read
        else:
            address, contiguous = array.__array_interface__["data"][0], array.flags.c_contiguous
        at = address - self._address
        if contiguous and 0 <= at and at + array.nbytes <= self.used:
            return at
        return None

    def room_for(self, tensors: Mapping[str, torch.Tensor], starts: Mapping[str, int | None]) -> bool:
        """Whether the tensors not made here (``starts[key]`` None) fit in what is left of the slot."""
        need = sum(_aligned(v.nbytes) for k, v in tensors.items() if starts[k] is None)
        return self.used + need <= self._bytes.size

    def hand_over(self) -> None:
        """The batch was sent: the main process frees the slot (the worker's arrays may go first)."""
        self._release.detach()


class _SlotMessage:
    """What the pipe carries for a batch in a slot: the pool (only with its first message), the slot
    and the arrays' layout in it."""

    def __init__(self, buffer: SlotBuffer, layout: list) -> None:
        self.buffer, self.layout = buffer, layout

    def reduce(self):
        # Pickled in the queue's feeder thread, in the order the batches are sent: the first
        # message of a pool carries it, and the main process unpickles that one first.
        pool = self.buffer.pool
        tensor = None if pool.sent else pool.tensor
        pool.sent = True
        self.buffer.hand_over()
        return (batch_from_slot, (pool.id, tensor, pool.capacity, self.buffer.slot, self.layout))


def reserve_slot() -> SlotBuffer | None:
    """In a DataLoader worker whose pool exists: a free slot to make a batch in; else None."""
    if torch.utils.data.get_worker_info() is None:
        return None
    return _WorkerPool.get().reserve()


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
    held, _ = _slot_bytes(memory, slot, capacity)  # every tensor below views it
    out = TargetsBatch()
    for key, dtype, shape, start in layout:
        if dtype is None:
            out[key] = shape  # a value other than a tensor
        else:
            out[key] = torch.from_numpy(np.ndarray(shape, np.dtype(dtype), held, start))
    return out


def _slot_bytes(memory: np.ndarray, slot: int, capacity: int) -> tuple[np.ndarray, weakref.finalize]:
    """Slot ``slot``'s bytes of a pool's ``memory``, as a uint8 array whose views free the slot
    (reset its busy flag) when the last of them is gone; and that finalizer."""
    start = _HEADER + slot * capacity
    owner = _SlotOwner(memory[start:start + capacity])
    release = weakref.finalize(owner, _free_slot, memory, slot)
    return np.asarray(owner), release  # the array and its views keep ``owner`` alive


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
            _RECEIVED.pop(old, None)  # another thread (pin_memory's) may have dropped it first
    _RECEIVED[pool_id] = (tensor, tensor.numpy())


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process under a reused pid: keep the pool
        return True
    return True
