# Actuation training (paper 4.2-4.5): the physics-informed start per identity, then one cross-identity stage per
# model.
# Needs: per training identity its lattice, embedding, train capture, meta, blendweights and mapping.
# Makes: results/{identity}/fit_lattice/{lattice_fit.npz, report.json} (per training frame the lattice that meets
#        the capture and the bones); results/all/train_actuation/{model}/{model.pt, model.json, train_log.json,
#        train_curve.png, bases.npz}; a checkpoint.pt beside them that a rerun of the same run resumes from. {model} is a
#        variant (N, CS, CSL, CSW, CSWL, displacement) or, for the single-identity variants,
#        "<variant>-<identity>" (single-id0, yang2022-id0, ...), with "-seed<n>" when trained with another seed
#        than the top-level one (Table 1's experiments.table1_seeds: CSWL-seed1, single-id0-seed1).


rule fit_lattice:
    input:
        hexmesh=rules.voxelize.output.hexmesh,
        embedding=rules.voxelize.output.embedding,
        capture=rules.synth.output.train,
    output:
        fit="results/{identity}/fit_lattice/lattice_fit.npz",
        report="results/{identity}/fit_lattice/report.json",
    log:
        "logs/fit_lattice/{identity}.log",
    benchmark:
        "benchmarks/fit_lattice/{identity}.tsv"
    priority: IDENTITY_PRIORITY
    conda:
        "../envs/physface.yaml"
    threads: 1
    resources:
        mem_mb=3000,
        runtime=20,
    params:
        config=stage_json("fit_lattice"),
        mu=config["simulate"]["mu"],
    shell:
        "physface fit-lattice --hexmesh {input.hexmesh} --embedding {input.embedding} --capture {input.capture}"
        " --config '{params.config}' --mu {params.mu} --threads {threads} --out {output.fit}"
        " --out-report {output.report} -v --no-progress 2> {log}"


rule train_actuation:
    input:
        unpack(train_inputs),
    output:
        model="results/all/train_actuation/{model}/model.pt",
        meta="results/all/train_actuation/{model}/model.json",
        log_json="results/all/train_actuation/{model}/train_log.json",
        curve=report(
            "results/all/train_actuation/{model}/train_curve.png",
            caption="../report/curve.rst",
            category="Training curves",
            labels={"model": "{model}"},
        ),
        bases="results/all/train_actuation/{model}/bases.npz",
    log:
        "logs/train_actuation/{model}.log",
    benchmark:
        "benchmarks/train_actuation/{model}.tsv"
    # as its identities' stages: above the test frames and the held-out identities, which it leaves a core for
    priority: 3
    conda:
        "../envs/physface.yaml"
    # one torch thread: alone on 2 cores, a second made a training 9% faster (bench/RESULTS.md) and would keep the
    # held-out identities' jobs off the other core (--set-threads train_actuation=N where cores sit idle)
    threads: 1
    resources:
        mem_mb=8000,
        runtime=120,
        gpu=GPUS,
    params:
        device=DEVICE,
        config=lambda wildcards: train_json(wildcards.model),
        identities=lambda wildcards, input: per_identity_args(
            input, model_identities(wildcards.model), TRAIN_INPUTS
        ),
        checkpoint=lambda wildcards, output: os.path.join(
            os.path.dirname(output.model), "checkpoint.pt"
        ),
        seed=lambda wildcards: model_seed(wildcards.model)[1],
    shell:
        "physface train-actuation {params.identities} --config '{params.config}' --seed {params.seed}"
        " --threads {threads} --device {params.device} --out-model {output.model} --out-meta {output.meta} --out-log {output.log_json}"
        " --out-curve {output.curve} --out-bases {output.bases}"
        " --checkpoint {params.checkpoint} -v --no-progress 2> {log}"


# Fine-tuning with differentiable collision (paper Fig. 16): the inference model trained further with every
# frame solved contact-aware on the lips (IPC) and the gradient through the contact-augmented equilibrium.
# Makes: results/all/finetune_contact/{model}/{model.pt, model.json, train_log.json, train_curve.png, bases.npz}
# (+ checkpoint.pt).


rule finetune_contact:
    input:
        unpack(train_inputs),
        init_model=rules.train_actuation.output.model,
        init_meta=rules.train_actuation.output.meta,
        init_bases=rules.train_actuation.output.bases,  # read beside init_model (basis_components)
    output:
        model="results/all/finetune_contact/{model}/model.pt",
        meta="results/all/finetune_contact/{model}/model.json",
        log_json="results/all/finetune_contact/{model}/train_log.json",
        curve="results/all/finetune_contact/{model}/train_curve.png",
        bases="results/all/finetune_contact/{model}/bases.npz",
    log:
        "logs/finetune_contact/{model}.log",
    benchmark:
        "benchmarks/finetune_contact/{model}.tsv"
    conda:
        "../envs/physface.yaml"
    threads: 1
    resources:
        mem_mb=8000,
        runtime=120,
        gpu=GPUS,
    params:
        device=DEVICE,
        config=lambda wildcards: finetune_json(wildcards.model),
        identities=lambda wildcards, input: per_identity_args(
            input, model_identities(wildcards.model), TRAIN_INPUTS
        ),
        checkpoint=lambda wildcards, output: os.path.join(
            os.path.dirname(output.model), "checkpoint.pt"
        ),
        seed=lambda wildcards: model_seed(wildcards.model)[1],
    shell:
        "physface train-actuation {params.identities} --config '{params.config}' --seed {params.seed}"
        " --threads {threads} --device {params.device} --init-model {input.init_model} --init-meta {input.init_meta}"
        " --out-model {output.model} --out-meta {output.meta} --out-log {output.log_json}"
        " --out-curve {output.curve} --out-bases {output.bases}"
        " --checkpoint {params.checkpoint} -v --no-progress 2> {log}"
