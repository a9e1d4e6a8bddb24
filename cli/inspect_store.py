"""``depthlabels inspect``: a target store's config, completion, size and foreground fraction."""

from __future__ import annotations

import json

import click

from ._format import format_bytes


@click.command("inspect")
@click.argument("store", type=click.Path(file_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document instead of text.")
@click.option("--tokens", is_flag=True,
              help="List the samples instead: index, token and done/pending, one sample a line.")
def inspect_store(store, as_json, tokens) -> None:
    """Print STORE's configuration, completion (done / total), bytes on disk and per sample, and the
    fraction of foreground cells per camera (over the done samples); or, with --tokens, its samples."""
    from depthlabels.store import open_targets, summarize_store

    if tokens:
        targets = open_targets(store)
        samples = [(i, token, bool(done)) for i, (token, done) in enumerate(zip(targets.sample_tokens, targets.done))]
        if as_json:
            click.echo(json.dumps([{"index": i, "token": t, "done": d} for i, t, d in samples], indent=2))
        else:
            click.echo("\n".join(f"{i}\t{t}\t{'done' if d else 'pending'}" for i, t, d in samples))
        return
    s = summarize_store(store)
    attrs = s.attrs
    if as_json:
        click.echo(json.dumps({
            "path": str(s.path), "format_version": attrs["format_version"],
            "depthlabels_version": attrs.get("depthlabels_version"), "config": attrs["config"],
            "config_hash": attrs["config_hash"], "dataset": attrs.get("dataset"), "cameras": attrs["cameras"],
            "image_size": attrs["image_size"], "output_shape": attrs["output_shape"], "image": attrs.get("image"),
            "targets": attrs["targets"], "done": s.done, "total": s.total, "bytes": s.bytes,
            "bytes_per_sample": s.bytes_per_sample, "fg_fraction": s.fg_fraction,
        }, indent=2))
        return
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
        f"frame:      {h}x{w} px -> output {oh}x{ow} cells; targets: {', '.join(attrs['targets'])}",
        f"config:     {config}",
        f"config_hash: {attrs['config_hash']}",
        f"completion: {s.done}/{s.total} samples done ({100.0 * s.done / max(s.total, 1):.1f}%)",
        f"bytes:      {format_bytes(s.bytes['total'])} on disk, {format_bytes(s.bytes_per_sample)} per sample ("
        + ", ".join(f"{k} {format_bytes(v)}" for k, v in s.bytes.items() if k not in ("total", "zarr.json")) + ")",
        "foreground fraction per camera (object depth > 0):",
    ]
    lines += [f"  {cam:<18} {frac:.4f}" for cam, frac in s.fg_fraction.items()]
    click.echo("\n".join(lines))
