# physface: the reproduction DAG, one chain of stages per identity (results/{identity}/...).
# Table of contents only: the helpers are in workflow/rules/common.smk, one .smk per phase.
from snakemake.utils import min_version

min_version("8.0")


configfile: "config.yaml"


include: "workflow/rules/common.smk"
include: "workflow/rules/synth.smk"
include: "workflow/rules/voxelize.smk"


rule all:
    default_target: True
    input:
        expand(rules.voxelize.output.hexmesh, identity=IDENTITIES),
        expand(rules.voxelize.output.embedding, identity=IDENTITIES),
