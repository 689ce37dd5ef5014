# physface: the reproduction DAG, one chain of stages per identity (results/{identity}/...).
# Table of contents only: the helpers are in workflow/rules/common.smk, one .smk per phase.
import os

from snakemake.utils import min_version

min_version("8.0")


configfile: os.path.join(workflow.basedir, "config.yaml")


report: "workflow/report/workflow.rst"


include: "workflow/rules/common.smk"
include: "workflow/rules/synth.smk"
include: "workflow/rules/import.smk"
include: "workflow/rules/voxelize.smk"
include: "workflow/rules/project.smk"
include: "workflow/rules/train.smk"
include: "workflow/rules/evaluate.smk"
include: "workflow/rules/infer.smk"


rule all:
    default_target: True
    input:
        expand(rules.voxelize.output.hexmesh, identity=IDENTITIES),
        expand(rules.project_blendshapes.output.weights, identity=IDENTITIES),
        expand(rules.pretrain_mapping.output.report, identity=IDENTITIES),
        expand(rules.evaluate.output.table, table="main"),
        rules.infer_summary.output.json,
        expand(rules.video.output.video, identity=INFER_IDENTITIES, task=INFER_TASKS),


rule table1:
    input:
        expand(rules.evaluate.output.table, table="table1"),
