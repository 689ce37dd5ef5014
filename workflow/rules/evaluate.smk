# Evaluation (paper 5.1): Table 1, single vs multi-identity scatter, T-SNE and style scores.
# Needs: the trained models (and their bases.npz) and, per training identity, its test capture, test blendweights,
#        expressions and (synthetic identities, evaluate_cross) the generator's transfer/retarget truth; for the models of
#        experiments.cross_identity the same of each held-out synthetic identity in a scored pair (a retargeting
#        source onto a training identity, or a transfer target in a training identity's style).
# Makes: results/all/evaluate/models/{model}/evaluation.{npz,json} (one model's test errors; models evaluate side
#        by side), beside them codes.{npz,json} (a multi-identity model's modulation codes, their style scores and
#        T-SNE) and cross.json (the style-transfer and retargeting errors of a model of
#        experiments.cross_identity), each a job of its own that runs beside the test frames' evaluation, and
#        results/all/evaluate/{table}/{table1.csv, table1.md, errors.npz, scatter.png, tsne.png,
#        disentanglement.json, cross_identity.csv} ({table}: main - the models of experiments.variants; table1 -
#        every Table 1 model).


rule evaluate_model:
    input:
        unpack(lambda wildcards: evaluate_inputs(wildcards.model)),
    output:
        npz="results/all/evaluate/models/{model}/evaluation.npz",
        json="results/all/evaluate/models/{model}/evaluation.json",
    log:
        "logs/evaluate/models/{model}.log",
    benchmark:
        "benchmarks/evaluate_model/{model}.tsv"
    # the longest of a model's evaluation jobs: it starts first, its codes and cross-identity scores beside it
    priority: 2
    conda:
        "../envs/physface.yaml"
    threads: 1
    resources:
        mem_mb=6000,
        runtime=60,
        gpu=GPUS,
    params:
        device=DEVICE,
        args=lambda wildcards, input: evaluate_args(input, wildcards.model),
        out_dir=lambda wildcards, output: os.path.dirname(output.npz),
        seed=config["seed"],
    shell:
        "physface evaluate-model {params.args} --model {wildcards.model}={input.models[0]} --model-meta {input.model_metas[0]}"
        " --model-bases {input.model_bases[0]}"
        " --no-codes --no-cross --threads {threads} --device {params.device} --seed {params.seed} --out-dir {params.out_dir}"
        " -v --no-progress 2> {log}"


rule evaluate_cross:
    input:
        unpack(lambda wildcards: evaluate_inputs(wildcards.model, cross=True)),
    output:
        json="results/all/evaluate/models/{model}/cross.json",
    log:
        "logs/evaluate/cross/{model}.log",
    benchmark:
        "benchmarks/evaluate_cross/{model}.tsv"
    # the cross-identity scores, the codes and the tables: above the inference examples (common.smk)
    priority: 1
    conda:
        "../envs/physface.yaml"
    threads: 1
    resources:
        mem_mb=6000,
        runtime=30,
        gpu=GPUS,
    params:
        device=DEVICE,
        args=lambda wildcards, input: evaluate_args(input, wildcards.model, cross=True),
        out_dir=lambda wildcards, output: os.path.dirname(output.json),
        seed=config["seed"],
    shell:
        "physface evaluate-cross {params.args} --model {wildcards.model}={input.models[0]} --model-meta {input.model_metas[0]}"
        " --model-bases {input.model_bases[0]}"
        " --threads {threads} --device {params.device} --seed {params.seed} --out-dir {params.out_dir}"
        " -v --no-progress 2> {log}"


rule evaluate_codes:
    input:
        # the training's blendweights: train_weights.npz, as the model was trained on
        weights=lambda wildcards: [
            identity_inputs(i)["train_weights"]
            for i in model_identities(wildcards.model)
        ],
        model=rules.train_actuation.output.model,
        meta=rules.train_actuation.output.meta,
    output:
        npz="results/all/evaluate/models/{model}/codes.npz",
        json="results/all/evaluate/models/{model}/codes.json",
    log:
        "logs/evaluate/codes/{model}.log",
    benchmark:
        "benchmarks/evaluate_codes/{model}.tsv"
    priority: 1
    conda:
        "../envs/physface.yaml"
    threads: 1
    resources:
        mem_mb=3000,
        runtime=30,
        gpu=GPUS,
    params:
        device=DEVICE,
        args=lambda wildcards, input: per_identity_args(
            input, model_identities(wildcards.model), ("weights",)
        ),
        out_dir=lambda wildcards, output: os.path.dirname(output.npz),
        seed=config["seed"],
        tsne_points=config["experiments"]["tsne_points"],
    shell:
        "physface evaluate-codes {params.args} --model {wildcards.model}={input.model} --model-meta {input.meta}"
        " --tsne-points {params.tsne_points} --threads {threads} --device {params.device} --seed {params.seed}"
        " --out-dir {params.out_dir} -v --no-progress 2> {log}"


rule evaluate:
    input:
        results=lambda wildcards: expand(
            rules.evaluate_model.output.json, model=table_models(wildcards.table)
        ),
        codes=lambda wildcards: expand(
            rules.evaluate_codes.output.json, model=coded_models(wildcards.table)
        ),
        cross=lambda wildcards: expand(
            rules.evaluate_cross.output.json, model=crossed_models(wildcards.table)
        ),
        weights=[identity_inputs(i)["weights"] for i in TRAIN_IDENTITIES],
    output:
        table=report(
            "results/all/evaluate/{table}/table1.csv",
            caption="../report/table1.rst",
            category="Table 1",
            subcategory="{table}",
        ),
        markdown="results/all/evaluate/{table}/table1.md",
        errors="results/all/evaluate/{table}/errors.npz",
        scatter=report(
            "results/all/evaluate/{table}/scatter.png",
            caption="../report/scatter.rst",
            category="Table 1",
            subcategory="{table}",
        ),
        tsne=report(
            "results/all/evaluate/{table}/tsne.png",
            caption="../report/tsne.rst",
            category="Table 1",
            subcategory="{table}",
        ),
        scores="results/all/evaluate/{table}/disentanglement.json",
        cross=report(
            "results/all/evaluate/{table}/cross_identity.csv",
            caption="../report/cross.rst",
            category="Table 1",
            subcategory="{table}",
        ),
    log:
        "logs/evaluate/{table}.log",
    benchmark:
        "benchmarks/evaluate/{table}.tsv"
    priority: 1
    conda:
        "../envs/physface.yaml"
    threads: 1
    resources:
        mem_mb=4000,
        runtime=30,
    params:
        args=lambda wildcards, input: per_identity_args(
            input, TRAIN_IDENTITIES, ("weights",)
        )
        + "".join(f" --model-results {os.path.dirname(r)}" for r in input.results),
        out_dir=lambda wildcards, output: os.path.dirname(output.table),
        seed=config["seed"],
        tsne_points=config["experiments"]["tsne_points"],
    shell:
        "physface evaluate-report {params.args} --tsne-points {params.tsne_points} --seed {params.seed}"
        " --out-dir {params.out_dir} -v --no-progress 2> {log}"
