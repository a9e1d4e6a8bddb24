"""Options shared by several commands, defined once; their choices come from the library."""

from __future__ import annotations

import click

from depthlabels.config import PRESETS


def parse_hw(value: str | None, what: str) -> tuple[int, int] | None:
    """Parse ``"HxW"`` (e.g. ``512x1408``) into (H, W); raises click.BadParameter."""
    if value is None:
        return None
    try:
        h_text, w_text = value.lower().split("x")
        h, w = int(h_text), int(w_text)
    except ValueError:
        raise click.BadParameter(f"expected HxW such as 512x1408, got {value!r}", param_hint=what) from None
    if h <= 0 or w <= 0:
        raise click.BadParameter(f"expected positive sizes, got {value!r}", param_hint=what)
    return h, w


def config_from_options(preset: str, stride: int | None, output_size: str | None):
    """The DepthConfig of ``--preset`` with ``--stride`` / ``--output-size`` applied (at most one of them)."""
    from depthlabels import DepthConfig

    if stride is not None and output_size is not None:
        raise click.BadParameter("give --stride or --output-size, not both", param_hint="--output-size")
    overrides = {}
    if stride is not None:
        overrides["stride"] = stride
    if output_size is not None:
        overrides["output_size"] = parse_hw(output_size, "--output-size")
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
output_size_option = click.option("--output-size", default=None, metavar="HxW",
                                  help="Explicit output size (overrides --stride).")
