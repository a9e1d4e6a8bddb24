"""OnlineTargetsDataset: augmented images, matrices and online targets of one draw; the same in worker processes."""

from __future__ import annotations

import numpy as np
import pytest

from tests.model._torch import import_torch

torch = import_torch()

import depthlabels as dl  # noqa: E402
from depthlabels.augment import BEVAugConfig, ImageAugConfig  # noqa: E402
from depthlabels.model import OnlineTargetsDataset, collate_targets  # noqa: E402
from depthlabels.model.dataset import read_image  # noqa: E402
from depthlabels.training import DatasetSource, OnlineTargets  # noqa: E402

POLICY = ImageAugConfig(final_dim=(64, 176), resize_lim=(0.1, 0.13), rot_lim=(-8.0, 8.0), rand_flip=True,
                        per_camera=True)
CONFIG = dl.DepthConfig(stride=8, num_bins=16)


@pytest.fixture(scope="module")
def source(synth_root):
    return DatasetSource.from_tables(synth_root, "v1.0-mini")


def test_items_are_the_augmented_sample(source):
    online = OnlineTargets(CONFIG, POLICY, BEVAugConfig.preset("bevdet"), seed=4)
    data = OnlineTargetsDataset(source, online)
    assert len(data) == len(source) == 20
    item = data[7]
    expect = online(source[7], 7, epoch=0)
    assert item["token"] == source[7].token
    assert item["images"].shape == (6, 3, 64, 176) and item["bins"].shape == (6, 8, 22)
    np.testing.assert_array_equal(item["bins"].numpy(), expect.targets.bins)
    np.testing.assert_allclose(item["lidar2img"].numpy(), expect.lidar2img, rtol=1e-6, atol=1e-3)
    np.testing.assert_allclose(item["bev"].numpy(), expect.augmentation.bev.matrix, atol=1e-6)
    frames = expect.augmentation.frames
    assert any(f.flip for f in frames) and any(abs(f.rotate_deg) > 1 for f in frames)  # this draw has both
    for m, (cam, frame) in enumerate(zip(source[7].cameras, frames)):
        warped = frame.warp(read_image(cam.filename)).transpose(2, 0, 1).astype(np.float32) / 255.0
        np.testing.assert_allclose(item["images"][m].numpy(), warped, atol=1e-6)
    data.set_epoch(1)
    assert not np.array_equal(data[7]["lidar2img"].numpy(), item["lidar2img"].numpy())


def test_worker_processes_draw_the_same_augmentations(source):
    online = OnlineTargets(CONFIG, POLICY, BEVAugConfig.preset("bevdet"), seed=9)
    data = OnlineTargetsDataset(source, online, images=False)
    batches = {}
    for workers in (0, 2):
        loader = torch.utils.data.DataLoader(data, batch_size=4, num_workers=workers, collate_fn=collate_targets)
        batches[workers] = [b for _, b in zip(range(2), loader)]
    for a, b in zip(batches[0], batches[2]):
        assert a["token"] == b["token"] and "images" not in a
        assert torch.equal(a["bins"], b["bins"]) and torch.equal(a["lidar2img"], b["lidar2img"])


def test_lidar_kinds_read_the_points(synth_root, tmp_path):
    from depthlabels.data.synth import write_synthetic_dataset

    root = write_synthetic_dataset(tmp_path / "lidar", scenes=1, samples=2, seed=1, lidar=True, sweeps=0,
                                   results=False)
    source = DatasetSource.from_tables(root, "v1.0-mini")
    online = OnlineTargets(CONFIG, POLICY, targets=("objects", "lidar", "object-lidar"))
    item = OnlineTargetsDataset(source, online, images=False)[1]
    assert item["lidar_depth"].shape == item["depth"].shape and bool((item["lidar_depth"] > 0).any())
    with pytest.raises(dl.ConfigError, match="OnlineTargets"):
        OnlineTargetsDataset(source, CONFIG)


def _rows_equal_items(batch, items):
    assert batch["token"] == [it["token"] for it in items]
    for key, value in items[0].items():
        if isinstance(value, torch.Tensor):
            assert batch[key].dtype == value.dtype, key
            assert torch.equal(batch[key], torch.stack([it[key] for it in items])), key


@pytest.mark.parametrize("workers", [0, 2])
def test_loader_batches_are_the_items_whatever_the_batch_size_and_workers(source, workers):
    """A DataLoader's batch (fetched whole, __getitems__) holds exactly the items data[i] gives one by one,
    for any batch size, order and worker count; torch's default collate of the same fetch agrees."""
    online = OnlineTargets(CONFIG, POLICY, BEVAugConfig.preset("bevdet"), seed=3)
    data = OnlineTargetsDataset(source, online, images=False)
    order = [13, 2, 7, 7, 19, 0, 5, 11, 3, 8, 1]
    items = {i: data[i] for i in set(order)}
    for batch_size in (1, 4, 5):
        loader = torch.utils.data.DataLoader(data, batch_size=batch_size, sampler=order, num_workers=workers,
                                             collate_fn=collate_targets)
        batches = list(loader)
        assert len(batches) == -(-len(order) // batch_size)
        for k, batch in zip(range(0, len(order), batch_size), batches):
            _rows_equal_items(batch, [items[i] for i in order[k:k + batch_size]])
    default = next(iter(torch.utils.data.DataLoader(data, batch_size=4, sampler=order)))  # torch's default_collate
    _rows_equal_items(default, [items[i] for i in order[:4]])


def test_set_epoch_reaches_persistent_workers(source):
    """The epoch lives in shared memory: workers that persist between epochs draw the new epoch's
    augmentations (a plain attribute would stay at the epoch the workers were started in)."""
    online = OnlineTargets(CONFIG, POLICY, BEVAugConfig.preset("bevdet"), seed=5)
    data = OnlineTargetsDataset(source, online, images=False)
    loader = torch.utils.data.DataLoader(data, batch_size=4, num_workers=2, persistent_workers=True,
                                         collate_fn=collate_targets)
    epochs = []
    for epoch in (0, 1):
        data.set_epoch(epoch)
        epochs.append(torch.cat([b["lidar2img"] for b in loader]))
    assert not torch.equal(epochs[0], epochs[1])
    for epoch, got in enumerate(epochs):
        data.set_epoch(epoch)
        assert torch.equal(got, torch.stack([data[i]["lidar2img"] for i in range(len(data))])), epoch


def test_a_pickled_dataset_shares_the_epoch(source):
    """Pickled as a spawned worker gets it (ForkingPickler), the dataset still reads the epoch from
    the shared memory the parent's set_epoch writes, not from a copy made when it was pickled."""
    from multiprocessing.reduction import ForkingPickler
    import pickle

    data = OnlineTargetsDataset(source, OnlineTargets(CONFIG, POLICY, seed=5), images=False)
    data.set_epoch(2)
    copied = pickle.loads(ForkingPickler.dumps(data))
    assert copied.epoch == 2
    data.set_epoch(7)
    assert copied.epoch == 7 and data.epoch == 7
    copied.set_epoch(9)
    assert data.epoch == 9


def _send(batch):
    """A batch through a worker's queue and back: what ForkingPickler makes of it, then unpickled."""
    import pickle
    from multiprocessing.reduction import ForkingPickler

    return pickle.loads(ForkingPickler.dumps(batch))


def _in_a_worker(monkeypatch):
    from depthlabels.model import _transport

    monkeypatch.setattr(torch.utils.data, "get_worker_info", lambda: object())
    monkeypatch.setattr(_transport._WorkerPool, "_current", None)  # no pool yet
    return _transport


def test_a_batch_sent_through_the_pipe_arrives_as_it_was(monkeypatch):
    """With no free slot, a worker sends a small batch as bytes through its pipe: the same values and
    dtypes back, int64 arrays narrowed on the way whatever their range. A large batch goes torch's
    shared-memory way, and outside a worker (pickle, copy, ForkingPickler) a batch is a plain dict."""
    import copy
    import pickle

    transport = _in_a_worker(monkeypatch)

    class _Full:  # a pool with every slot held
        def put(self, batch, reserved=None):
            return None

    monkeypatch.setattr(transport._WorkerPool, "get", classmethod(lambda cls: _Full()))
    for top in (16, 300, 70000):  # uint8, int16, no narrower type
        bins = torch.arange(2 * 6 * 4 * 5, dtype=torch.int64).reshape(2, 6, 4, 5) % (top + 1)
        batch = collate_targets([{"token": "a", "bins": bins[0], "fg": bins[0] > 3, "depth": bins[0].float()},
                                 {"token": "b", "bins": bins[1], "fg": bins[1] > 3, "depth": bins[1].float()}])
        assert transport._reduce_for_queue(batch)[0] is transport.batch_from_wire
        back = _send(batch)
        assert back["token"] == ["a", "b"] and set(back) == set(batch)
        for key in ("bins", "fg", "depth"):
            assert back[key].dtype == batch[key].dtype and torch.equal(back[key], batch[key]), (top, key)
    lazy = transport.TargetsBatch(token=["a"], z=torch.tensor([[1 + 2j, 3 - 1j]]).conj(),
                                  n=torch._neg_view(torch.tensor([[1.0, 2.0]])))
    assert lazy["z"].is_conj() and lazy["n"].is_neg()
    back = _send(lazy)  # conjugate / negative views: their values (torch's own sending drops the bits)
    assert torch.equal(back["z"], torch.tensor([[1 - 2j, 3 + 1j]])) and torch.equal(back["n"], torch.tensor([[-1.0, -2.0]]))
    big = collate_targets([{"token": "a", "images": torch.zeros(transport.PIPE_BYTES // 4 + 1)}])
    assert transport._reduce_for_queue(big)[0] is transport.TargetsBatch
    assert torch.equal(_send(big)["images"], big["images"])
    monkeypatch.setattr(torch.utils.data, "get_worker_info", lambda: None)  # the main process
    for copied in (pickle.loads(pickle.dumps(batch)), copy.copy(batch), copy.deepcopy(batch), _send(batch)):
        assert type(copied) is transport.TargetsBatch and torch.equal(copied["bins"], batch["bins"])


def test_worker_batches_stay_intact_while_held_and_their_slots_come_back(source):
    """A worker's batch arrives as views of a shared-memory slot of its pool. A batch the main process
    holds keeps its slot: the worker writes later batches elsewhere (or through its pipe when every
    slot is held), so a held batch never changes; a batch let go frees its slot for the next ones."""
    import gc

    from depthlabels.model import _transport

    online = OnlineTargets(CONFIG, POLICY, BEVAugConfig.preset("bevdet"), seed=4)
    data = OnlineTargetsDataset(source, online, images=False)
    order = [i % len(source) for i in range(7 * 2 * (_transport._SLOTS + 3))]  # more batches than slots
    expect = [collate_targets([data[i] for i in order[k:k + 7]]) for k in range(0, len(order), 7)]
    loader = torch.utils.data.DataLoader(data, batch_size=7, sampler=order, num_workers=2,
                                         collate_fn=collate_targets)
    held = []
    for k, batch in enumerate(loader):
        if k == 0 or k >= len(expect) - 2 * (_transport._SLOTS + 1):  # the first, and the last slots' worth
            held.append((k, batch))
        for j, kept in held:  # every held batch, after each new one arrived
            for key in ("bins", "fg", "depth", "lidar2img", "bev"):
                assert torch.equal(kept[key], expect[j][key]), (j, k, key)
        del batch
    assert _transport._RECEIVED, "no batch came through a slot"
    pools = [memory for _, memory in _transport._RECEIVED.values()]
    assert any(memory[:_transport._SLOTS].any() for memory in pools)  # held batches hold their slots
    del held, kept
    gc.collect()
    assert not any(memory[:_transport._SLOTS].any() for memory in pools)  # all let go: every slot free


def _in_slot_offset(tensor):
    """Where ``tensor`` would be sent from in a fresh slot that holds its bytes, or None (copied)."""
    from depthlabels.model import _transport as transport

    pool = transport._WorkerPool(1 << 16)
    slot = pool.reserve()
    base = torch.from_numpy(slot.empty(tuple(tensor.shape), transport._numpy_dtype(tensor)))
    base.copy_(tensor.resolve_conj().resolve_neg())
    view = base.conj() if tensor.is_conj() else torch._neg_view(base) if tensor.is_neg() else base
    return slot.offset_of(view)


def test_a_worker_batch_is_sent_as_it_is_when_sent(source, monkeypatch):
    """A collate function that wraps collate_targets may change the batch (add or replace a key, change a
    tensor in place, collate the same items twice, copy or pickle it): what the worker sends is the batch
    as it is when its queue pickles it, through a slot of its own; a tensor numpy has no type for
    goes torch's way. (The queue pickles in its feeder thread, when the batch is sent.)"""
    import copy
    import pickle

    transport = _in_a_worker(monkeypatch)
    online = OnlineTargets(CONFIG, POLICY, BEVAugConfig.preset("bevdet"), seed=6)
    data = OnlineTargetsDataset(source, online, images=False)
    first = collate_targets(data.__getitems__([0, 1]))  # no pool yet: made in plain memory
    first["depth"].zero_()
    first["extra"] = torch.ones(3)
    back = _send(first)  # makes the pool, copied in
    assert not back["depth"].any() and torch.equal(back["extra"], torch.ones(3))
    pool = transport._WorkerPool._current
    items = data.__getitems__([2, 3])  # made in a slot
    one, two = collate_targets(items), collate_targets(items)  # the same tensors, twice
    one["bins"].clamp_(max=5)  # in place, in the slot: both see it
    expect = one["bins"].clone()
    for kept in (pickle.loads(pickle.dumps(one)), copy.copy(one), copy.deepcopy(one)):  # plain, in a worker too
        assert type(kept) is transport.TargetsBatch and torch.equal(kept["bins"], expect)
    got_one, got_two = _send(one), _send(two)
    assert torch.equal(got_one["bins"], expect) and torch.equal(got_two["bins"], expect)
    assert got_one["bins"].numpy().__array_interface__["data"][0] != got_two["bins"].numpy().__array_interface__["data"][0]
    taken = int(pool.memory[:pool.slots].sum())
    del got_one
    import gc

    gc.collect()
    assert int(pool.memory[:pool.slots].sum()) == taken - 1  # each its own slot: one let go, one held
    assert torch.equal(got_two["bins"], expect)
    bf16 = collate_targets(data.__getitems__([4]))
    bf16["weight"] = torch.ones(2, dtype=torch.bfloat16)  # numpy has no bfloat16
    assert transport._reduce_for_queue(bf16)[0] is transport.TargetsBatch
    assert torch.equal(_send(bf16)["weight"], bf16["weight"])
    views = collate_targets(data.__getitems__([5]))  # made in a slot; a collate function's lazy views of it
    complex_map = views["depth"].to(torch.complex64) * (1 + 2j)
    views["conj"], views["neg"] = complex_map.conj(), torch._neg_view(views["depth"])
    assert views["conj"].is_conj() and views["neg"].is_neg()
    got = _send(views)  # their values, not the bytes under them
    assert torch.equal(got["conj"], complex_map.conj().resolve_conj()) and torch.equal(got["neg"], -views["depth"])
    for lazy in ("conj", "neg"):  # a lazy view of a slot's bytes is copied out resolved, never sent from them
        assert _in_slot_offset(views[lazy]) is None and _in_slot_offset(views[lazy].resolve_conj().resolve_neg()) == 0


def test_a_worker_makes_its_batch_in_the_slot_it_sends_and_frees_what_it_does_not_send(source, monkeypatch):
    """In a worker (once its pool exists), a batch's maps are made in a free slot and sent from there
    with no copy; a slot whose batch is dropped unsent (another collate function) is free again."""
    import gc

    transport = _in_a_worker(monkeypatch)
    online = OnlineTargets(CONFIG, POLICY, BEVAugConfig.preset("bevdet"), seed=2)
    data = OnlineTargetsDataset(source, online, images=False)
    _send(collate_targets(data.__getitems__([0, 1, 2])))  # the first batch makes the pool, copied in
    pool = transport._WorkerPool._current
    items = data.__getitems__([3, 4, 5])
    assert items.slot is not None and items.slot.pool is pool
    made, slot = items.slot.used, items.slot.slot
    batch = collate_targets(items)
    for key, tensor in batch.items():
        if isinstance(tensor, torch.Tensor):
            assert items.slot.offset_of(tensor.numpy()) is not None, key
    reduced = transport._reduce_for_queue(batch)
    assert reduced[0] is transport.batch_from_slot and reduced[1][3] == slot and items.slot.used == made  # no copy
    expect = collate_targets([OnlineTargetsDataset(source, online, images=False)[i] for i in (3, 4, 5)])
    got = reduced[0](*reduced[1])
    for key in ("bins", "fg", "depth", "lidar2img", "bev"):
        assert got[key].dtype == expect[key].dtype and torch.equal(got[key], expect[key]), key
    unsent = data.__getitems__([6, 7])
    other = unsent.slot.slot
    assert pool.memory[other] == 1
    del unsent
    gc.collect()
    assert pool.memory[other] == 0  # dropped unsent: its slot is free again


_FRESH = """
import sys
import depthlabels as dl
from depthlabels.augment import BEVAugConfig, ImageAugConfig
from depthlabels.model import OnlineTargetsDataset, collate_targets
from depthlabels.training import DatasetSource, OnlineTargets
from depthlabels._kernels.online import augment_kernel, batch_targets_kernel
source = DatasetSource.from_tables(sys.argv[1], "v1.0-mini")
policy = ImageAugConfig(final_dim=(64, 176), resize_lim=(0.1, 0.13), rot_lim=(-8.0, 8.0), rand_flip=True)
for config in (dl.DepthConfig(stride=8, num_bins=16), dl.DepthConfig(stride=16, num_bins=300)):  # uint8, int16 bins
    online = OnlineTargets(config, policy, BEVAugConfig.preset("bevdet"), seed=1)
    data = OnlineTargetsDataset(source, online, images=False)
    loaded = [set(k.signatures) for k in (augment_kernel, batch_targets_kernel)]
    collate_targets(data.__getitems__([0, 3, 4]))
    print(all(loaded), [set(k.signatures) for k in (augment_kernel, batch_targets_kernel)] == loaded)
"""


def test_the_dataset_loads_the_kernels_its_batches_call(synth_root):
    """Made (before a DataLoader forks its workers), the dataset has loaded the kernels with the very
    types its batches pass: the workers inherit them, and compile or load nothing on their first
    batch. In a fresh process, where nothing else has called the kernels."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _FRESH, str(synth_root)], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "True"] * 2, out.stdout + out.stderr
