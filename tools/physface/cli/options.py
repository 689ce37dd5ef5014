"""Options shared by every stage, defined once, and the glue that turns library errors into CLI errors."""

from __future__ import annotations

import functools
import logging
import os
import sys
from pathlib import Path

import click

from ..io import InputError, existing_ancestor, outputs_together

log = logging.getLogger("physface")


class OutputPath(click.ParamType):
    """An output file (or folder, ``folder=True``) that can be written: checked when the command line is read,
    before any work. Its folder need not exist; the nearest existing folder above it must be writable."""

    name = "path"

    def __init__(self, folder: bool = False):
        self.folder = folder

    def convert(self, value, param, ctx):
        path = Path(value)
        if path.exists() and path.is_dir() != self.folder:
            kinds = ("a file", "a folder") if self.folder else ("a folder", "a file")
            self.fail(f"{value} is {kinds[0]}, expected {kinds[1]}", param, ctx)
        parent = existing_ancestor(path if self.folder else path.parent)
        if not parent.is_dir():
            self.fail(f"cannot create {value}: {parent} is a file", param, ctx)
        if not os.access(parent, os.W_OK | os.X_OK):
            self.fail(f"cannot write {value}: the folder {parent} is not writable", param, ctx)
        return str(value)


class Count(click.ParamType):
    """A whole number written as digits or in scientific notation (``2e6``, as help texts show defaults)."""

    name = "integer"

    def convert(self, value, param, ctx):
        if isinstance(value, int):
            return value
        try:
            x = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not x.is_integer() or x < 1:
            self.fail(f"{value!r} is not a whole number >= 1", param, ctx)
        return int(x)


COUNT = Count()

INTERNAL_ERROR = 70
"""Exit code of an internal error (a bug: traceback printed); bad input exits 1, a bad command line 2."""

IN_FILE = click.Path(exists=True, dir_okay=False)
"""An input file: a missing one is refused when the command line is read (before torch is imported)."""
OUT_FILE = OutputPath()
OUT_DIR = OutputPath(folder=True)


_QUIET = [0]


def _setup_logging(verbose: int, quiet: int) -> None:
    """Warnings and errors by default; -v adds the stages' INFO lines (with times), -vv DEBUG; -q errors only."""
    level = logging.WARNING - 10 * verbose + 10 * quiet
    _QUIET[0] = quiet - verbose
    logging.basicConfig(
        level=max(logging.DEBUG, min(logging.CRITICAL, level)),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s" if verbose else "%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
        force=True,
    )


def say(message: str) -> None:
    """A command's one-line summary on stderr (silenced by -q)."""
    if _QUIET[0] <= 0:
        click.echo(message, err=True)


def check_per_identity(identities, **lists) -> None:
    """Each per-identity option (name -> values; '_' spelled '-') must be given once per --identity."""
    for key, vals in lists.items():
        if len(vals) != len(identities):
            raise click.BadParameter(f"given {len(vals)} times for {len(identities)} identities",
                                     param_hint="--" + key.replace("_", "-"))  # fmt: skip


def threads_option(default: int = 1):
    """``--threads``: torch CPU threads of a command that runs torch (the workflow passes its rule's ``threads``)."""
    return click.option("--threads", type=click.IntRange(min=1), default=default, show_default=True,
                        help="Torch CPU threads.")  # fmt: skip


def common_options(func=None, *, device: bool = True, seed: bool = True):
    """Add ``-v/-q``, ``--no-progress`` and, where the command uses them, ``--device`` and ``--seed``; commit the
    command's outputs together (:func:`physface.io.outputs_together`), turn :class:`InputError` into one sentence
    and exit 1, and any other exception into its traceback and exit :data:`INTERNAL_ERROR`.

    The wrapped command receives ``progress`` (bool) and, when enabled, ``device`` (str) and ``seed`` (int)
    keyword arguments. Use as ``@common_options`` or ``@common_options(device=False, seed=False)``.
    """
    if func is None:
        return functools.partial(common_options, device=device, seed=seed)

    @functools.wraps(func)
    def wrapper(*args, verbose, quiet, no_progress, **kwargs):
        _setup_logging(verbose, quiet)
        if device:
            check_device(kwargs["device"])
        progress = not no_progress and sys.stderr.isatty()
        try:
            with outputs_together():  # a stage's outputs appear together or not at all
                return func(*args, progress=progress, **kwargs)
        except InputError as exc:
            raise click.ClickException(str(exc)) from exc
        except (click.ClickException, click.Abort, click.exceptions.Exit):
            raise
        except Exception:  # a bug, not bad input: the traceback, and an exit code of its own
            import traceback

            traceback.print_exc()
            click.echo(f"physface: internal error (exit {INTERNAL_ERROR}); the traceback above says where", err=True)
            sys.exit(INTERNAL_ERROR)

    options = [click.option("-v", "--verbose", count=True, help="More log output: -v progress lines, -vv debugging."),
               click.option("-q", "--quiet", count=True, help="Errors only: no warnings, no summary line.")]
    if device:
        options.append(click.option("--device", default="cpu", show_default=True,
                                    help="Torch device: cpu or cuda[:i]."))  # fmt: skip
    if seed:
        options.append(click.option("--seed", default=0, show_default=True, type=int, help="Random seed."))
    options.append(click.option("--no-progress", is_flag=True,
                                help="Hide progress bars (they hide themselves off a terminal)."))  # fmt: skip
    for option in reversed(options):
        wrapper = option(wrapper)
    return wrapper


def check_device(device: str) -> None:
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError) as exc:
        raise click.BadParameter(f"unknown device {device!r}", param_hint="--device") from exc
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise click.BadParameter("CUDA requested but torch sees no GPU on this machine", param_hint="--device")


def config_option(text: str | None, param_hint: str = "--config") -> dict:
    """The JSON object given to a ``--config`` option ({} when absent); BadParameter unless it is an object."""
    import json

    if not text:
        return {}
    try:
        values = json.loads(text)
    except json.JSONDecodeError as exc:
        raise click.BadParameter(f"not valid JSON ({exc})", param_hint=param_hint) from exc
    if not isinstance(values, dict):
        raise click.BadParameter("expected a JSON object of the stage's settings", param_hint=param_hint)
    return values
