"""Options shared by every stage, defined once, and the glue that turns library errors into CLI errors."""

from __future__ import annotations

import functools
import logging
import sys

import click

from ..io import InputError

log = logging.getLogger("physface")


def _setup_logging(verbose: int, quiet: int) -> None:
    level = logging.INFO - 10 * verbose + 10 * quiet
    logging.basicConfig(
        level=max(logging.DEBUG, min(logging.CRITICAL, level)),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
        force=True,
    )


def check_per_identity(identities, **lists) -> None:
    """Each per-identity option (name -> values; '_' spelled '-') must be given once per --identity."""
    for key, vals in lists.items():
        if len(vals) != len(identities):
            raise click.BadParameter(f"given {len(vals)} times for {len(identities)} identities",
                                     param_hint="--" + key.replace("_", "-"))  # fmt: skip


def common_options(func):
    """Add ``-v/-q``, ``--device``, ``--seed``, ``--no-progress`` and turn :class:`InputError` into exit 1.

    The wrapped command receives ``device`` (str), ``seed`` (int) and ``progress`` (bool) keyword arguments.
    """

    @click.option("-v", "--verbose", count=True, help="More log output (repeatable).")
    @click.option("-q", "--quiet", count=True, help="Less log output (repeatable).")
    @click.option("--device", default="cpu", show_default=True, help="Torch device: cpu or cuda[:i].")
    @click.option("--seed", default=0, show_default=True, type=int, help="Random seed.")
    @click.option("--no-progress", is_flag=True, help="Hide progress bars (they hide themselves off a terminal).")
    @functools.wraps(func)
    def wrapper(*args, verbose, quiet, device, seed, no_progress, **kwargs):
        _setup_logging(verbose, quiet)
        check_device(device)
        progress = not no_progress and sys.stderr.isatty()
        try:
            return func(*args, device=device, seed=seed, progress=progress, **kwargs)
        except InputError as exc:
            raise click.ClickException(str(exc)) from exc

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
