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
