"""``depthlabels inspect``: a target store's config, completion, size and foreground fraction."""

from __future__ import annotations

import json

import click

from ._format import format_bytes


@click.command("inspect")
@click.argument("store", type=click.Path(file_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document instead of text.")
@click.option("--verify", is_flag=True,
              help="Read back every done sample (every array, checksums verified); list the damaged ones and exit "
                   "with code 2 when there are any.")
@click.option("--tokens", is_flag=True,
              help="List the samples instead: index, token and done/pending, one sample a line.")
def inspect_store(store, as_json, verify, tokens) -> None:
    """Print STORE's configuration, completion (done / total), files and bytes on disk, and the
    fraction of foreground cells per camera (over the done samples); or, with --tokens, its samples."""
    from depthlabels.errors import StoreError
    from depthlabels.store import open_targets, summarize_store

    if tokens:
        targets = open_targets(store)
        samples = [(i, token, bool(done)) for i, (token, done) in enumerate(zip(targets.sample_tokens, targets.done))]
        if as_json:
            click.echo(json.dumps([{"index": i, "token": t, "done": d} for i, t, d in samples], indent=2))
        else:
            click.echo("\n".join(f"{i}\t{t}\t{'done' if d else 'pending'}" for i, t, d in samples))
        return

    s = summarize_store(store, verify=verify)
    damaged = s.damaged or {}
    attrs = s.attrs
    if as_json:
        doc = {
            "path": str(s.path), "format_version": attrs["format_version"],
            "depthlabels_version": attrs.get("depthlabels_version"), "config": attrs["config"],
            "config_hash": attrs["config_hash"], "dataset": attrs.get("dataset"), "cameras": attrs["cameras"],
            "image_size": attrs["image_size"], "output_shape": attrs["output_shape"], "image": attrs.get("image"),
            "targets": attrs["targets"], "maps": attrs["maps"], "shard_size": attrs["shard_size"],
            "done": s.done, "total": s.total, "files": s.files, "bytes": s.bytes,
            "bytes_per_sample": s.bytes_per_sample, "fg_fraction": s.fg_fraction,
        }
        if verify:
            tokens = open_targets(store).sample_tokens
            doc["damaged"] = [{"index": i, "token": tokens[i], "problems": p} for i, p in sorted(damaged.items())]
        click.echo(json.dumps(doc, indent=2))
    else:
        dataset = attrs.get("dataset") or {}
        h, w = attrs["image_size"]
        oh, ow = attrs["output_shape"]
        config = " ".join(f"{k}={json.dumps(v)}" for k, v in attrs["config"].items())
        lines = [
            f"store:      {s.path}",
            f"format:     {attrs['format']} v{attrs['format_version']} (written by depthlabels "
            f"{attrs.get('depthlabels_version')})",
            f"dataset:    {dataset.get('version')} split={dataset.get('split')} dataroot={dataset.get('dataroot')}",
            f"cameras:    {len(attrs['cameras'])}: {', '.join(attrs['cameras'])}",
            f"frame:      {h}x{w} px -> output {oh}x{ow} cells; targets: {', '.join(attrs['targets'])}"
            + ("" if attrs["maps"] else " (no dense maps)"),
            f"config:     {config}",
            f"config_hash: {attrs['config_hash']}",
            f"completion: {s.done}/{s.total} samples done ({100.0 * s.done / max(s.total, 1):.1f}%), "
            f"{attrs['shard_size']} samples per shard",
            f"bytes:      {format_bytes(s.bytes['total'])} in {s.files} files, {format_bytes(s.bytes_per_sample)} "
            "per sample (" + ", ".join(f"{k} {format_bytes(v)}" for k, v in s.bytes.items()
                                       if k not in ("total", "zarr.json")) + ")",
        ]
        if s.fg_fraction:
            lines.append("foreground fraction per camera (object depth > 0):")
            lines += [f"  {cam:<18} {frac:.4f}" for cam, frac in s.fg_fraction.items()]
        if verify:
            tokens = open_targets(store).sample_tokens
            lines.append(f"verify:     {s.done - len(damaged)}/{s.done} done samples intact, {len(damaged)} damaged")
            lines += [f"  damaged {i} {tokens[i]}: " + "; ".join(p) for i, p in sorted(damaged.items())]
        click.echo("\n".join(lines))
    if damaged:
        raise StoreError(f"{s.path}: {len(damaged)} damaged sample(s); rerun precompute with the same options "
                         "to repair them")
