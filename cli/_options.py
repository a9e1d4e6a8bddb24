"""Options shared by several commands, defined once; their choices come from the library."""

from __future__ import annotations

import click

from depthlabels.config import PRESETS
from depthlabels.errors import DepthLabelsError


def parse_hw(value: str | None, what: str) -> tuple[int, int] | None:
    """Parse ``"HxW"`` (e.g. ``512x1408``) into (H, W) with the package's one size validator
    (:func:`depthlabels._parse.parse_image_size`); raises click.BadParameter."""
    if value is None:
        return None
    from depthlabels._parse import parse_image_size
    from depthlabels.errors import ConfigError

    try:
        return parse_image_size(value, what)
    except ConfigError as exc:
        raise click.BadParameter(str(exc), param_hint=what) from None


def hw_callback(ctx: click.Context, param: click.Parameter, value: str | None) -> tuple[int, int] | None:
    """Click callback of an ``HxW`` option: (H, W) or None, a bad value rejected while parsing."""
    return parse_hw(value, param.opts[0])


def config_from_options(preset: str, stride: int | None, output_size: tuple[int, int] | None):
    """The DepthConfig of ``--preset`` with ``--stride`` / ``--output-size`` (parsed (H, W)) applied
    (at most one of them)."""
    from depthlabels import DepthConfig

    if stride is not None and output_size is not None:
        raise click.BadParameter("give --stride or --output-size, not both", param_hint="--output-size")
    overrides = {}
    if stride is not None:
        overrides["stride"] = stride
    if output_size is not None:
        overrides["output_size"] = output_size
    return DepthConfig.preset(preset, **overrides)


def targets_option():
    """``--targets KINDS``: a comma-separated subset of the library's target kinds, parsed by it.

    A function, not a value like the other options, so that only the commands that make
    targets import :mod:`depthlabels.targets` (and numba).
    """
    from depthlabels.targets import TARGET_KINDS, parse_targets

    def parse(ctx: click.Context, param: click.Parameter, value: str) -> tuple[str, ...]:
        return parse_targets(value)  # a ConfigError exits 2 with the library's message

    return click.option(
        "--targets", "kinds", default="objects", show_default=True, callback=parse,
        help=f"Comma-separated subset of {','.join(TARGET_KINDS)} (the LiDAR kinds read the point clouds).",
    )


preset_option = click.option(
    "--preset", default="default", show_default=True, type=click.Choice(sorted(PRESETS)),
    help="DepthConfig preset (docs/conventions.md).",
)
stride_option = click.option("--stride", type=int, default=None, help="Output stride in pixels (overrides the preset).")
output_size_option = click.option("--output-size", default=None, metavar="HxW", callback=hw_callback,
                                  help="Explicit output size (overrides --stride).")


# -- the dataset: --version and --split ------------------------------------------------------------
def dataset_options(split_default: str):
    """Decorator: the ``--version`` and ``--split`` options of a command with ``--dataroot``, resolved.

    An omitted ``--version`` becomes the dataroot's one ``v1.0-*`` table folder
    (:func:`depthlabels.data.nuscenes.detect_version`; none or several: exit 2 naming them). An
    omitted ``--split`` becomes, for ``split_default="required"`` (commands over a whole dataset:
    precompute), an error listing the dataset's splits when it has named splits (``--split all``
    takes every sample), and for ``split_default="validation"`` (eval, gt) the dataset's
    validation split (``val``, ``mini_val`` for v1.0-mini). Nothing is resolved without a
    ``--dataroot`` or when ``--gt`` is given. Place it where the two options go in ``--help``.
    """
    if split_default not in ("required", "validation"):
        raise ValueError(f"split_default: expected 'required' or 'validation', got {split_default!r}")
    split_help = {
        "required": "Split name (train, val, mini_val, ... or a key of VERSION/splits.json), a file of scene names / "
                    "sample tokens, or 'all' for every sample; required when the dataset has named splits.",
        "validation": "Split name (train, val, mini_val, ... or a key of VERSION/splits.json) or a file of scene "
                      "names / sample tokens [default: the dataset's validation split: val, or mini_val for "
                      "v1.0-mini].",
    }[split_default]

    def decorate(func):
        import functools

        @functools.wraps(func)
        def wrapper(*args, **kwargs):
            if kwargs.get("dataroot") is not None and kwargs.get("gt_json") is None and kwargs.get("info") is None:
                kwargs["version"], kwargs["split"] = _resolve_dataset(kwargs["dataroot"], kwargs["version"],
                                                                      kwargs["split"], split_default)
            return func(*args, **kwargs)

        wrapper = click.option("--split", default=None, help=split_help)(wrapper)
        return click.option(
            "--version", "version", default=None, metavar="VERSION",
            help="Table folder under the dataroot (v1.0-trainval, v1.0-mini, ...) [default: the one v1.0-* "
                 "folder there].",
        )(wrapper)

    return decorate


def _resolve_dataset(dataroot: str, version: str | None, split: str | None, split_default: str) -> tuple[str, str]:
    from depthlabels.data.nuscenes import check_version, detect_version
    from depthlabels.data.splits import require_split, validation_split

    # a DatasetError here reaches the group's one error handler: one line, exit 2
    version = detect_version(dataroot) if version is None else version
    check_version(dataroot, version)
    if split is None:
        try:
            split = (require_split(None, version, dataroot) if split_default == "required"
                     else validation_split(version, dataroot))
        except DepthLabelsError as exc:
            raise click.BadParameter(str(exc).removeprefix("split: "), param_hint="--split") from None
    return version, split
