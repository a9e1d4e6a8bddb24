"""What ``depthlabels inspect`` prints: completion, bytes on disk, foreground fraction, damage."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ._reader import open_targets
from ._spec import StoreSpec

__all__ = ["StoreSummary", "summarize_store", "store_bytes", "per_sample_bytes", "verify_store"]


def store_bytes(path: str | Path) -> dict[str, int]:
    """Bytes of each top-level node of a store (metadata included) and ``"total"`` (apparent sizes)."""
    path = Path(path)
    out: dict[str, int] = {}
    for entry in sorted(path.iterdir()):
        if entry.is_dir():
            out[entry.name] = sum(f.stat().st_size for f in entry.rglob("*")
                                  if f.is_file() and not f.name.endswith(".partial"))
        elif entry.is_file():
            out[entry.name] = entry.stat().st_size
    out["total"] = sum(out.values())
    return out


def per_sample_bytes(path: str | Path) -> float:
    """Bytes of the shard files of every array (``done`` and ``sample_token`` included) per done sample."""
    store = open_targets(path)
    sizes = store_bytes(path)
    total = sum(v for k, v in sizes.items() if k not in ("total", "zarr.json"))
    return total / max(int(store.done.sum()), 1)


def verify_store(path: str | Path) -> dict[int, list[str]]:
    """``{index: [problems]}`` of every done sample that does not read back intact (see TargetStore.verify)."""
    return open_targets(path).verify()


@dataclasses.dataclass(frozen=True)
class StoreSummary:
    """What ``depthlabels inspect`` prints.

    Attributes
    ----------
    path : Path
    spec : StoreSpec
    attrs : dict
    total, done : int
        Samples in the store and samples completely written.
    bytes : dict of str → int
        :func:`store_bytes`.
    bytes_per_sample : float
        :func:`per_sample_bytes`.
    files : int
        Files in the store (metadata included).
    fg_fraction : dict of str → float
        Per camera: fraction of output cells with object depth > 0, over the done (intact)
        samples (empty for a ``--no-maps`` store).
    damaged : dict of int → list of str or None
        With ``verify=True``: :meth:`TargetStore.verify` (``{}`` when intact); else None.
    """

    path: Path
    spec: StoreSpec
    attrs: dict
    total: int
    done: int
    bytes: dict
    bytes_per_sample: float
    files: int
    fg_fraction: dict
    damaged: dict | None = None


def summarize_store(path: str | Path, verify: bool = False) -> StoreSummary:
    """Completion, size and per-camera foreground fraction of a store (reads every done sample's depth).

    Without ``verify`` a damaged sample raises StoreError (as any read does); with it, every
    done sample is verified first, the damaged ones are listed and left out of the fractions.
    """
    store = open_targets(path)
    done = store.done
    damaged = store.verify() if verify else None
    idx = np.array([i for i in np.flatnonzero(done) if not damaged or int(i) not in damaged], dtype=np.int64)
    fg = np.zeros(len(store.cameras), dtype=np.float64)
    if store.spec.maps:
        for i in idx:
            fg += (store[int(i)]["depth"] > 0).sum(axis=(1, 2))
    cells = max(len(idx), 1) * store.output_shape[0] * store.output_shape[1]
    sizes = store_bytes(path)
    return StoreSummary(
        path=store.path,
        spec=store.spec,
        attrs=store.attrs,
        total=len(done),
        done=int(done.sum()),
        bytes=sizes,
        bytes_per_sample=per_sample_bytes(path),
        files=sum(1 for f in Path(path).rglob("*") if f.is_file()),
        fg_fraction={cam: float(fg[c] / cells) for c, cam in enumerate(store.cameras)} if store.spec.maps else {},
        damaged=damaged,
    )
