# Helpers for every rule: the config is validated here first; no rules are defined in this file.
import json
import os
import re
import sys

import difflib

import yaml
import snakemake.rules
from snakemake.exceptions import WorkflowError
from snakemake.utils import validate

from physface.config import split_seed


def check_config_keys(values, schema, where=""):
    """A mistyped key in one line with the nearest known one (the schema's own error prints all of it)."""
    props = schema.get("properties", {})
    for key, value in values.items():
        if key not in props:
            if schema.get("additionalProperties", True) is False:
                near = difflib.get_close_matches(str(key), list(props), n=1)
                hint = (
                    f"did you mean {where}{near[0]}?"
                    if near
                    else "known: " + ", ".join(props)
                )
                raise WorkflowError(f"unknown config key {where}{key}; {hint}")
        elif isinstance(value, dict) and isinstance(props[key], dict):
            check_config_keys(value, props[key], f"{where}{key}.")


with open(workflow.source_path("../schemas/config.schema.yaml")) as fh:
    check_config_keys(config, yaml.safe_load(fh))
validate(config, workflow.source_path("../schemas/config.schema.yaml"))


envvars:
    "PATH",


# numpy/scipy single-threaded inside each job (multithreaded BLAS is erratic on small VMs);
# Snakemake runs jobs side by side instead. pyvista renders off-screen through EGL.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault(
    "OMP_NUM_THREADS", "1"
)  # torch: one thread per job unless a rule asks for more
# the stage commands live beside the Python running Snakemake (e.g. .venv/bin), activated or not
os.environ["PATH"] = (
    os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", "")
)
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

# the learned stages' torch device; on cuda their jobs ask for a GPU (resources: gpu)
DEVICE = config.get("device", "cpu")
GPUS = 1 if DEVICE.startswith("cuda") else 0

# identities: synthetic ones (rule synth, with ground truth) and imported ones (rules import_ict, import_capture)
SYNTH_IDENTITIES = list(config["synth"]["identities"]["train"]) + list(
    config["synth"]["identities"]["heldout"]
)
IMPORTED_TRAIN = config.get("imported", {}).get("train", {})
IMPORTED_HELDOUT = config.get("imported", {}).get("heldout", {})
IMPORTED = {**IMPORTED_TRAIN, **IMPORTED_HELDOUT}
TRAIN_IDENTITIES = list(config["synth"]["identities"]["train"]) + list(IMPORTED_TRAIN)
HELDOUT_IDENTITIES = list(config["synth"]["identities"]["heldout"]) + list(
    IMPORTED_HELDOUT
)
IDENTITIES = TRAIN_IDENTITIES + HELDOUT_IDENTITIES
if len(set(IDENTITIES)) != len(IDENTITIES):
    raise WorkflowError(
        f"identity names must be unique across synth.identities and imported: {IDENTITIES}"
    )
if not TRAIN_IDENTITIES:
    raise WorkflowError(
        "no training identity: synth.identities.train and imported.train are both empty"
    )
# held-out synthetic identities in a truth pair a model can score: a retargeting source onto a training identity,
# or a transfer target in a training identity's style (driven through its own lattice and mapping)
SCORED_HELDOUT = [
    i
    for i in HELDOUT_IDENTITIES
    if i in SYNTH_IDENTITIES
    and (
        any(
            s == i and t in TRAIN_IDENTITIES
            for t, s in config["synth"]["retarget_pairs"]
        )
        or any(
            t == i and s in TRAIN_IDENTITIES
            for t, s in config["synth"]["transfer_pairs"]
        )
    )
]


def ranked(wildcards, train_rank):
    """A per-identity job's priority: ``train_rank`` for a training identity; 1 for a held-out identity that the
    cross-identity scores need (SCORED_HELDOUT); 0, with the inference examples, for any other. So the training's
    inputs come first, the held-out identities are made on the cores the training leaves free, and a whole run
    has its tables before its examples and videos."""
    if wildcards.identity in TRAIN_IDENTITIES:
        return train_rank
    return 1 if wildcards.identity in SCORED_HELDOUT else 0


def training_first(wildcards):
    """Job priority of a per-identity stage: the training identities' stages (3) before the held-out ones'
    (:func:`ranked`), so that the training starts as early as it can."""
    return ranked(wildcards, 3)


def synth_first(wildcards):
    """Job priority of a synthetic identity's generator (the synth rule's job). A training identity's (4) ranks
    above its other stages, so that every training identity's capture starts before any mapping or lattice
    fit; those shorter jobs then fill both cores up to the training, where the order among equal priorities
    could leave one identity's whole chain, capture to lattice fit, to run last on one core.
    """
    return ranked(wildcards, 4)


def test_frames_first(wildcards):
    """Job priority of a synthetic identity's test frames (the synth_test rule's job): below every stage the
    training waits for, so they are made beside it; a training identity's (2) above the held-out identities'
    stages, because its model's test-frame evaluation waits for them as the training ends, while the held-out
    identities are needed only by the cross-identity scores, which run after the codes.
    """
    return ranked(wildcards, 2)


# a function as a rule's priority needs a Snakemake that takes one (9.x); an older one runs them in any order
PRIORITY_FUNCTIONS = hasattr(snakemake.rules.Rule, "expand_priority")
IDENTITY_PRIORITY = training_first if PRIORITY_FUNCTIONS else 0
SYNTH_PRIORITY = synth_first if PRIORITY_FUNCTIONS else 0
TEST_PRIORITY = test_frames_first if PRIORITY_FUNCTIONS else 0


def names_regex(names):
    """A wildcard constraint matching exactly these names (none: matching nothing)."""
    return "|".join(re.escape(n) for n in names) if names else "(?!x)x"


wildcard_constraints:
    identity="|".join(IDENTITIES) if IDENTITIES else "[^/]+",


def stage_json(stage):
    """A stage's config section as one JSON string: changing it reruns exactly that stage and what follows."""
    return json.dumps(config.get(stage, {}), sort_keys=True, separators=(",", ":"))


# ---------------------------------------------------------------- models (train.smk, evaluate.smk)
SINGLE_VARIANTS = ("single", "yang2022")
# identities that get their own single-identity models (the paper's three test identities)
SINGLE_IDENTITIES = (
    config["experiments"].get("single_identities") or TRAIN_IDENTITIES[:3]
)
PER_IDENTITY_INPUTS = (
    "hexmesh",
    "embedding",
    "capture",
    "meta",
    "weights",
    "mapping",
    "mapping_meta",
)


def model_names(variants):
    """Trained model names: multi-identity variants as they are, single-identity ones once per identity."""
    names = []
    for v in variants:
        names += (
            [f"{v}-{i}" for i in SINGLE_IDENTITIES] if v in SINGLE_VARIANTS else [v]
        )
    return names


# Table 1's seeds: a model trained with the top-level seed keeps its name, one with another seed n is named
# "<model>-seed<n>" (CSWL-seed1, single-id0-seed1)
TABLE1_SEEDS = list(config["experiments"].get("table1_seeds") or [config["seed"]])


def seeded(names, seeds):
    """Model names once per seed (all seeds of a model together)."""
    return [n if s == config["seed"] else f"{n}-seed{s}" for n in names for s in seeds]


def model_seed(model):
    """(the model's name without its seed suffix, its training seed)."""
    base, seed = split_seed(model)
    return base, config["seed"] if seed is None else seed


def model_variant(model):
    return model_seed(model)[0].partition("-")[0]


def model_identities(model):
    variant, _, identity = model_seed(model)[0].partition("-")
    return [identity] if variant in SINGLE_VARIANTS else TRAIN_IDENTITIES


def identity_inputs(identity):
    """The stage outputs one identity brings to training and evaluation, by CLI option name."""
    return {
        "hexmesh": expand(rules.voxelize.output.hexmesh, identity=identity)[0],
        "embedding": expand(rules.voxelize.output.embedding, identity=identity)[0],
        "capture": expand(rules.synth.output.train, identity=identity)[0],
        "test": expand(rules.synth_test.output.test, identity=identity)[0],
        "meta": expand(rules.synth.output.meta, identity=identity)[0],
        "weights": expand(rules.project_blendshapes.output.weights, identity=identity)[
            0
        ],
        "train_weights": expand(rules.project_train.output.weights, identity=identity)[
            0
        ],
        "mapping": expand(rules.pretrain_mapping.output.model, identity=identity)[0],
        "mapping_meta": expand(rules.pretrain_mapping.output.meta, identity=identity)[
            0
        ],
        "lattice_fit": expand(rules.fit_lattice.output.fit, identity=identity)[0],
        "expressions": expand(rules.synth.output.expressions, identity=identity)[0],
    }


# training also takes the fitted lattices (the physics-informed start) and the static expressions (the actuation
# basis); evaluation takes the expressions too (evaluate_inputs), not the fitted lattices
TRAIN_INPUTS = PER_IDENTITY_INPUTS + ("lattice_fit", "expressions")


def train_inputs(wildcards):
    ids = model_identities(wildcards.model)
    files = {k: [identity_inputs(i)[k] for i in ids] for k in TRAIN_INPUTS}
    # the train split's blendweights alone: the training waits for no test frames (rule synth_test)
    files["weights"] = [identity_inputs(i)["train_weights"] for i in ids]
    return files


def variant_settings(variant):
    """train_actuation settings of one Table 1 variant: the section with experiments.variant_settings over it."""
    own = config["experiments"].get("variant_settings", {}).get(variant, {})
    return {**config["train_actuation"], **own, "variant": variant}


def train_json(model):
    cfg = variant_settings(model_variant(model))
    if cfg.get("contact") is None:  # contact is the fine-tuning's (finetune_json)
        cfg.pop("contact", None)
    return json.dumps(cfg, sort_keys=True, separators=(",", ":"))


def finetune_json(model):
    """train_actuation settings of a model with the finetune_contact section over them (contact: infer's)."""
    tune = dict(config.get("finetune_contact", {}))
    if tune.get("val_frames") is None:  # train_actuation's
        tune.pop("val_frames", None)
    if tune.get("contact") is None:
        tune["contact"] = config["infer"].get("contact") or {}
    # it starts from the trained model: no physics-informed regression
    cfg = {**variant_settings(model_variant(model)), **tune, "fit_steps": 0}
    return json.dumps(cfg, sort_keys=True, separators=(",", ":"))


def per_identity_args(inputs, identities, keys=PER_IDENTITY_INPUTS):
    """'--identity a --hexmesh ... --identity b ...' from the named input lists of a rule."""
    args = []
    for n, ident in enumerate(identities):
        args += ["--identity", ident]
        args += [f"--{k.replace('_', '-')} {inputs[k][n]}" for k in keys]
    return " ".join(args)


def table_models(table):
    if table == "main":
        return model_names(config["experiments"]["variants"])
    return seeded(model_names(config["experiments"]["table1"]), TABLE1_SEEDS)


def crossed_models(table):
    """The table's models scored on style transfer and retargeting (evaluate_cross): those of
    experiments.cross_identity (every seed) trained on several identities."""
    return [
        m
        for m in coded_models(table)
        if model_seed(m)[0] in config["experiments"]["cross_identity"]
    ]


def coded_models(table):
    """The table's models whose modulation codes are scored (evaluate_codes): those trained on several
    identities."""
    return [m for m in table_models(table) if len(model_identities(m)) > 1]


def evaluation_identities(cross=False):
    """The identities evaluating a model reads: the training identities, and for its cross-identity scores
    (``cross``: evaluate_cross) the scored held-out ones."""
    return TRAIN_IDENTITIES + (SCORED_HELDOUT if cross else [])


def truth_identities():
    """The cross-identity evaluation's identities with the generator's truth (synthetic ones)."""
    return [i for i in evaluation_identities(cross=True) if i in SYNTH_IDENTITIES]


def evaluate_inputs(model, cross=False):
    """What evaluating a model needs: per evaluation identity its stage outputs (for ``cross``, evaluate_cross,
    the synthetic identities' truth too), the model and its styles' bases."""
    ids = evaluation_identities(cross)
    files = {
        k: [identity_inputs(i)[k] for i in ids]
        for k in PER_IDENTITY_INPUTS + ("test", "expressions")
    }
    if cross:
        truth = truth_identities()
        files["transfer_truth"] = expand(
            rules.synth_test.output.transfer, identity=truth
        )
        files["retarget_truth"] = expand(
            rules.synth_test.output.retarget, identity=truth
        )
    files["models"] = expand(rules.train_actuation.output.model, model=model)
    files["model_metas"] = expand(rules.train_actuation.output.meta, model=model)
    files["model_bases"] = expand(rules.train_actuation.output.bases, model=model)
    return files


def evaluate_args(inputs, model, cross=False):
    """The per-identity options of physface evaluate-model (``cross``: of evaluate-cross, with the truth)."""
    args = per_identity_args(
        inputs,
        evaluation_identities(cross),
        PER_IDENTITY_INPUTS + ("test", "expressions"),
    )
    if not cross:
        return args
    # synthetic identities carry cross-identity truth (style transfer, retargeting)
    for ident, transfer, retarget in zip(
        truth_identities(), inputs["transfer_truth"], inputs["retarget_truth"]
    ):
        args += (
            f" --transfer-truth {ident}={transfer} --retarget-truth {ident}={retarget}"
        )
    return args


# ---------------------------------------------------------------- inference (infer.smk)
INFER = config["experiments"]["infer"]
INFER_TASKS = (
    "reconstruct",
    "transfer",
    "retarget",
    "friction",
    "paralysis",
    "osteotomy",
    "press",  # the jaw closed beyond the model's: lips pressed together (what IPC must resolve)
    "finetuned",  # reconstruct with the model fine-tuned with contact (Fig. 16 c)
)
# training identities (they have style codes); each borrows the next one's style or blendweights
INFER_IDENTITIES = TRAIN_IDENTITIES if INFER["model"] not in SINGLE_VARIANTS else []


def infer_partner(identity):
    return TRAIN_IDENTITIES[
        (TRAIN_IDENTITIES.index(identity) + 1) % len(TRAIN_IDENTITIES)
    ]


def weights_source(identity, task):
    """Whose projected blendweights drive an infer task: the partner's for retargeting, else the identity's."""
    return infer_partner(identity) if task == "retarget" else identity


def infer_inputs(wildcards):
    ident, task = wildcards.identity, wildcards.task
    files = {
        k: identity_inputs(ident)[k]
        for k in (
            "hexmesh",
            "embedding",
            "meta",
            "mapping",
            "mapping_meta",
            "expressions",
        )
    }
    trained = rules.finetune_contact if task == "finetuned" else rules.train_actuation
    files["model"] = expand(trained.output.model, model=INFER["model"])[0]
    files["model_meta"] = expand(trained.output.meta, model=INFER["model"])[0]
    files["weights"] = identity_inputs(weights_source(ident, task))["weights"]
    files["test"] = identity_inputs(ident)["test"]
    files["mandible"] = expand(rules.synth.output.mandible, identity=ident)[0]
    return files


def video_inputs(wildcards):
    """An infer run and what its video shows beside it: the capture, the linear rig's expressions and weights."""
    ident, task = wildcards.identity, wildcards.task
    own = identity_inputs(ident)
    return {
        "anim": expand(rules.infer.output.anim, identity=ident, task=task)[0],
        "noipc": expand(rules.infer.output.noipc, identity=ident, task=task)[0],
        "test": own["test"],
        "expressions": own["expressions"],
        "weights": identity_inputs(weights_source(ident, task))["weights"],
        "meta": own["meta"],
    }


def infer_args(wildcards, input):
    ident, task = wildcards.identity, wildcards.task
    style = infer_partner(ident) if task == "transfer" else ident
    whole = task in (
        "reconstruct",
        "finetuned",
    )  # the effects compare with the reconstruction's first frames
    frames = (
        max(INFER["reconstruct_frames"], INFER["frames"]) if whole else INFER["frames"]
    )
    args = (
        f"--model {input.model} --model-meta {input.model_meta} --identity {ident} --hexmesh {input.hexmesh}"
        f" --embedding {input.embedding} --meta {input.meta} --mapping {input.mapping}"
        f" --mapping-meta {input.mapping_meta} --expressions {input.expressions}"
        f" --style {style} --weights {input.weights}"
        f" --weights-key test_weights --frames {frames} --ipc --mandible {input.mandible}"
    )
    if (
        task != "retarget"
    ):  # the identity's own test curves: its capture is the reference
        args += f" --reference {input.test}"
    if (
        task == "friction"
    ):  # on pressed lips (the press example with friction): friction acts in contact only
        args += (
            f" --friction {INFER['friction']} --jaw-close-deg {INFER['jaw_close_deg']}"
        )
    if task == "paralysis":
        args += f" --paralysis {INFER['paralysis']}"
    if task == "osteotomy":
        args += f" --osteotomy-scale {INFER['osteotomy_scale']}"
    if task == "press":
        args += f" --jaw-close-deg {INFER['jaw_close_deg']}"
    return args


# ---------------------------------------------------------------- imported identities (import.smk)
CAPTURE_FILES = {
    k: f"results/{{identity}}/capture/{k}.npz"
    for k in (
        "face",
        "skull",
        "mandible",
        "template",
        "meta",
        "expressions",
        "train",
        "test",
    )
}
ICT_IDENTITIES = [n for n, s in IMPORTED.items() if s["source"] == "ict"]
CAPTURE_IDENTITIES = [n for n, s in IMPORTED.items() if s["source"] == "capture"]


def ict_coefficients(wildcards):
    """--coefficients FILE or --coefficient-list for an ICT identity."""
    c = IMPORTED[wildcards.identity].get("coefficients", [])
    if isinstance(c, str):
        return f"--coefficients {c}"
    return "--coefficient-list '" + ",".join(str(float(x)) for x in c) + "'"


def ict_recordings(wildcards):
    return IMPORTED[wildcards.identity].get("recordings", [])


def ict_json():
    cfg = {
        k: v
        for k, v in config.get("import_ict", {}).items()
        if k not in ("facekit", "bones")
    }
    return json.dumps(cfg, sort_keys=True, separators=(",", ":"))
