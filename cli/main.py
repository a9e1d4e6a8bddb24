"""Entry point of the ``depthlabels`` console script and of ``python -m depthlabels``.

Commands live one per module in ``cli/`` (installed as ``depthlabels.cli``) and are imported
only when invoked (or when ``--help`` needs their summary), so the CLI starts fast.

Every error is one line ``error: ...`` on stderr and exit code 2, never a traceback, and
:class:`LazyGroup` is the one place that makes it so: a :class:`depthlabels.DepthLabelsError`,
an OSError on a path (an output folder that is a file, no permission, a full disk) and click's
usage errors (a missing option, a bad value) alike. Any other exception is a bug and keeps its
traceback.
"""

from __future__ import annotations

import importlib

import click

from depthlabels import __version__
from depthlabels.errors import DepthLabelsError

# command name -> (module, attribute, one-line summary)
COMMANDS: dict[str, tuple[str, str, str]] = {
    "targets": ("depthlabels.cli.targets", "targets", "Make object-wise depth targets for one sample of an info pkl."),
    "demo": ("depthlabels.cli.demo", "demo", "Build targets for a small synthetic dataset and write PNGs."),
    "synth": ("depthlabels.cli.synth", "synth", "Write a synthetic nuScenes-format dataroot."),
    "precompute": ("depthlabels.cli.precompute", "precompute",
                   "Precompute depth targets for a dataset into a zarr store."),
    "inspect": ("depthlabels.cli.inspect_store", "inspect_store",
                "Print a store's config, completion, size and fg fraction."),
    "show": ("depthlabels.cli.show", "show", "Write a montage of one sample's cameras with depth maps and boxes."),
    "eval": ("depthlabels.cli.evaluate", "evaluate", "nuScenes detection metrics identical to the official devkit."),
    "gt": ("depthlabels.cli.gt", "gt", "Export filter-ready ground truth to a JSON file for later evals."),
}


class CommandError(click.ClickException):
    """Any error of a command (library, file system, usage) shown as one line ``error: ...``, exit code 2."""

    exit_code = 2

    def show(self, file=None) -> None:
        click.echo(f"error: {self.format_message()}", err=True, file=file)


def os_error_message(exc: OSError) -> str:
    """``path: reason`` of a failed file operation (the path first, as the library's messages do)."""
    where = exc.filename if exc.filename is not None else "file operation"
    return f"{where}: {exc.strerror or exc}"


def usage_error_message(exc: click.UsageError) -> str:
    """click's message, then where the options are listed: ``Missing option '--info'. (see ...)``."""
    path = exc.ctx.command_path if exc.ctx is not None else "depthlabels"
    return f"{exc.format_message()} (see `{path} --help`)"


class LazyGroup(click.Group):
    """A click group whose subcommands are imported on first use and whose errors are one line, exit 2."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        entry = COMMANDS.get(name)
        if entry is None:
            return None
        module_name, attr, _ = entry
        return getattr(importlib.import_module(module_name), attr)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, COMMANDS[name][2]) for name in self.list_commands(ctx)]
        with formatter.section("Commands"):
            formatter.write_dl(rows)

    def make_context(self, info_name, args, parent=None, **extra) -> click.Context:
        """The group's own options (``depthlabels --bad``): usage errors as one line."""
        try:
            return super().make_context(info_name, args, parent=parent, **extra)
        except click.exceptions.NoArgsIsHelpError:
            raise  # plain `depthlabels`: the help text
        except click.UsageError as exc:
            raise CommandError(usage_error_message(exc)) from None

    def invoke(self, ctx: click.Context):
        """Run the subcommand; its usage, library and OS errors become one line and exit 2."""
        try:
            return super().invoke(ctx)
        except click.exceptions.NoArgsIsHelpError:
            raise
        except click.UsageError as exc:
            raise CommandError(usage_error_message(exc)) from None
        except DepthLabelsError as exc:
            raise CommandError(str(exc)) from None
        except BrokenPipeError:
            raise  # stdout closed by the reader (``| head``): click's standalone mode exits quietly
        except OSError as exc:
            raise CommandError(os_error_message(exc)) from None


@click.group("depthlabels", cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="depthlabels")
def cli() -> None:
    """depthlabels: object-wise sparse depth targets, caches and devkit-exact evaluation for nuScenes."""


def main(argv: list[str] | None = None) -> None:
    """Run the CLI on ``argv`` (default: ``sys.argv[1:]``); exits with the command's status."""
    cli.main(args=argv, prog_name="depthlabels")
