"""config.yaml validates against its schema, and the schema matches the stages' config dataclasses."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jsonschema
import pytest
import yaml
from physface.blendshapes import ProjectConfig
from physface.infer import InferConfig
from physface.inversion import InversionConfig
from physface.mapping import MappingConfig
from physface.sim import SimConfig
from physface.synth import SynthConfig
from physface.train import TrainConfig
from physface.voxelize import VoxelizeConfig

ROOT = Path(__file__).resolve().parents[1]
SCHEMA = yaml.safe_load((ROOT / "workflow/schemas/config.schema.yaml").read_text())
CONFIG = yaml.safe_load((ROOT / "config.yaml").read_text())
STAGES = {"voxelize": VoxelizeConfig, "simulate": SimConfig, "project_blendshapes": ProjectConfig,
          "pretrain_mapping": MappingConfig, "synth": SynthConfig, "train_actuation": TrainConfig,
          "infer": InferConfig, "fit_lattice": InversionConfig}  # fmt: skip


def test_default_config_is_valid():
    jsonschema.validate(CONFIG, SCHEMA)


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_schema_lists_exactly_the_dataclass_fields_with_their_defaults(stage):
    props = SCHEMA["properties"][stage]["properties"]
    fields = {f.name: f for f in dataclasses.fields(STAGES[stage])}
    assert set(props) == set(fields)
    for name, f in fields.items():
        assert props[name]["description"]
        if f.default is not dataclasses.MISSING:
            assert props[name]["default"] == f.default, name
    # the default config builds the stage's config object
    STAGES[stage].from_dict(CONFIG[stage])


@pytest.mark.parametrize(
    "patch",
    [{"voxelize": {"spacing_mm": 0}}, {"voxelize": {"spacing_mm": 2, "bogus": 1}}, {"simulate": {"anderson": -1}},
     {"simulate": {"backend": "lu"}}, {"unknown_stage": {}}, {"simulate": {"max_iter": 2.5}},
     {"train_actuation": {"network": {"lipschitz": True}}}, {"experiments": {"variants": ["CSX"]}},
     {"train_actuation": {"simulate": {"rtol": -1}}}, {"infer": {"contact": {"dhat_mm": 0}}}],
)  # fmt: skip
def test_bad_values_are_refused(patch):
    cfg = {k: dict(v) if isinstance(v, dict) else v for k, v in CONFIG.items()}
    for k, v in patch.items():
        cfg.setdefault(k, {}).update(v)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(cfg, SCHEMA)


def test_a_mistyped_config_key_is_one_line_with_the_nearest_key(tmp_path):
    import os
    import shutil
    import subprocess
    import sys

    snakemake = shutil.which("snakemake", path=os.path.dirname(sys.executable)) or shutil.which("snakemake")
    if snakemake is None:
        pytest.skip("snakemake is not installed")
    (tmp_path / "bad.yaml").write_text("voxelize:\n  spacing_mmm: 5\n")
    cmd = [snakemake, "-n", "--snakefile", str(ROOT / "Snakefile"), "--configfile", str(ROOT / "config.yaml"),
           str(tmp_path / "bad.yaml"), "--directory", str(tmp_path)]  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    text = out.stdout + out.stderr
    assert out.returncode != 0
    assert "unknown config key voxelize.spacing_mmm; did you mean voxelize.spacing_mm?" in text, text
    assert len(text.splitlines()) < 12 and "additionalProperties" not in text, text
