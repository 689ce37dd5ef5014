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


def _merged(*overlays):
    """config.yaml with overlays merged over it as Snakemake merges --configfile files (nested keys updated)."""
    from snakemake.utils import update_config

    cfg = yaml.safe_load((ROOT / "config.yaml").read_text())
    for name in overlays:
        update_config(cfg, yaml.safe_load((ROOT / "workflow/configs" / name).read_text()))
    return cfg


@pytest.mark.parametrize(
    "overlays", [("ict.yaml",), ("ict_synth.yaml",), ("ict_synth.yaml", "ict_synth_short.yaml"), ("long_capture.yaml",)]
)
def test_the_shipped_configs_are_valid_and_build_every_stage(overlays):
    cfg = _merged(*overlays)
    jsonschema.validate(cfg, SCHEMA)
    for stage, cls in STAGES.items():
        if stage != "synth" or cfg["synth"]["identities"]["train"]:  # ict.yaml has no synthetic identities
            cls.from_dict(cfg[stage])
    if "ict_synth_short.yaml" in overlays:  # the overlay changes only what it says and keeps ict_synth's head
        assert cfg["synth"]["template"]["source"] == "ict" and cfg["synth"]["n_train_frames"] == 300
        assert (cfg["synth"]["n_test_frames"], cfg["train_actuation"]["fit_steps"]) == (40, 400)
        assert cfg["experiments"]["table1_seeds"] == [0]
        assert cfg["train_actuation"]["lr"] == CONFIG["train_actuation"]["lr"]
    if "long_capture.yaml" in overlays:  # twice the default capture, whole sequences, and nothing else changed
        n, L = cfg["synth"]["n_train_frames"], cfg["synth"]["sequence_frames"]
        assert n == 2 * CONFIG["synth"]["n_train_frames"] and n % L == 0
        assert {**cfg["synth"], "n_train_frames": None} == {**CONFIG["synth"], "n_train_frames": None}
        assert all(cfg[k] == CONFIG[k] for k in CONFIG if k != "synth")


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
