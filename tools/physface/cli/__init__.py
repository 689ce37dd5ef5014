"""The ``physface`` console script: one subcommand per pipeline stage.

Shared options (``-v/-q``, ``--device``, ``--seed``, ``--no-progress``) are defined once in
:mod:`physface.cli.options`; every command body reads its inputs, calls one library function and writes its
outputs atomically.
"""

from __future__ import annotations

import importlib

import click

#: subcommand name -> module under physface.cli (imported only when the command runs)
COMMANDS = {
    "voxelize": "voxelize",
    "simulate": "simulate",
    "synth": "synth",
    "project-blendshapes": "project_blendshapes",
    "pretrain-mapping": "pretrain_mapping",
    "fit-lattice": "fit_lattice",
    "train-actuation": "train_actuation",
    "evaluate": "evaluate",
    "evaluate-model": "evaluate_model",
    "evaluate-codes": "evaluate_codes",
    "evaluate-cross": "evaluate_cross",
    "evaluate-report": "evaluate_report",
    "infer": "infer",
    "infer-summary": "infer_summary",
    "render-video": "render_video",
    "import-livelink": "import_livelink",
    "import-ict": "import_ict",
    "import-capture": "import_capture",
}


class LazyGroup(click.Group):
    def list_commands(self, ctx):
        return sorted(COMMANDS)

    def get_command(self, ctx, name):
        if name not in COMMANDS:
            return None
        module = importlib.import_module(f"physface.cli.{COMMANDS[name]}")
        return module.command


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"], "show_default": True})
@click.version_option(package_name="physface")
def main():
    """physface: physics-based face animation driven by expression and style.

    Each subcommand is one stage of the pipeline; it reads and writes files (see data_layout.md).

    Example: physface voxelize --help
    """
