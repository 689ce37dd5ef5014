# Per-identity preprocessing of the capture (paper 4.1, 4.2):
# Needs: results/{identity}/capture/*.npz (rule synth, or any capture source).
# Makes: results/{identity}/project_blendshapes/weights.npz (blendweights per frame, linear-rig error),
#        results/{identity}/project_blendshapes/train_weights.npz (the train split alone, the training's, made
#        before the test frames exist) and results/{identity}/pretrain_mapping/mapping.{pt,json}
#        (phi: material -> canonical) + its report.


rule project_train:
    input:
        face=rules.synth.output.face,
        expressions=rules.synth.output.expressions,
        train=rules.synth.output.train,
        meta=rules.synth.output.meta,
    output:
        weights="results/{identity}/project_blendshapes/train_weights.npz",
    log:
        "logs/project_train/{identity}.log",
    benchmark:
        "benchmarks/project_train/{identity}.tsv"
    priority: IDENTITY_PRIORITY
    conda:
        "../envs/physface.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    params:
        config=stage_json("project_blendshapes"),
    shell:
        "physface project-blendshapes --face {input.face} --expressions {input.expressions}"
        " --train {input.train} --meta {input.meta} --config '{params.config}'"
        " --out-weights {output.weights} -v --no-progress 2> {log}"


rule project_blendshapes:
    input:
        face=rules.synth.output.face,
        expressions=rules.synth.output.expressions,
        train=rules.synth.output.train,
        test=rules.synth_test.output.test,
        meta=rules.synth.output.meta,
    output:
        weights="results/{identity}/project_blendshapes/weights.npz",
        report="results/{identity}/project_blendshapes/report.json",
    log:
        "logs/project_blendshapes/{identity}.log",
    benchmark:
        "benchmarks/project_blendshapes/{identity}.tsv"
    priority: IDENTITY_PRIORITY
    conda:
        "../envs/physface.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    params:
        config=stage_json("project_blendshapes"),
    shell:
        "physface project-blendshapes --face {input.face} --expressions {input.expressions}"
        " --train {input.train} --test {input.test} --meta {input.meta} --config '{params.config}'"
        " --out-weights {output.weights} --out-report {output.report} -v --no-progress 2> {log}"


rule pretrain_mapping:
    input:
        face=rules.synth.output.face,
        skull=rules.synth.output.skull,
        mandible=rules.synth.output.mandible,
        template=rules.synth.output.template,
    output:
        model="results/{identity}/pretrain_mapping/mapping.pt",
        meta="results/{identity}/pretrain_mapping/mapping.json",
        report="results/{identity}/pretrain_mapping/mapping_report.json",
    log:
        "logs/pretrain_mapping/{identity}.log",
    benchmark:
        "benchmarks/pretrain_mapping/{identity}.tsv"
    priority: IDENTITY_PRIORITY
    conda:
        "../envs/physface.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=20,
        gpu=GPUS,
    params:
        device=DEVICE,
        config=stage_json("pretrain_mapping"),
        seed=config["seed"],
    shell:
        "physface pretrain-mapping --face {input.face} --skull {input.skull} --mandible {input.mandible}"
        " --template {input.template} --config '{params.config}' --seed {params.seed} --device {params.device}"
        " --threads {threads}"
        " --out-model {output.model} --out-meta {output.meta} --out-report {output.report} -v --no-progress 2> {log}"
