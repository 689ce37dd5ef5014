# Inference (paper 4.4, 5.2-5.4): the trained model drives each training identity with and without IPC contact.
# Needs: the model of experiments.infer.model and, per identity, its lattice, embedding, meta, mapping,
#        blendweights and test capture (and a partner identity's blendweights or style).
# Makes: results/{identity}/infer/{task}/{anim.npz, anim_noipc.npz, anim.exr, anim.exr.json, anim.usdc,
#        strip.png, frames/, report.json, video.mp4} for the tasks reconstruct, transfer, retarget, friction, paralysis, osteotomy, and
#        results/all/infer/{summary.json, summary.md} (intersections, time per frame, IPC error change, effects).


wildcard_constraints:
    task="|".join(INFER_TASKS),


# the examples keep the default priority (0): every job the tables need ranks above them (common.smk, ranked)
rule infer:
    input:
        unpack(infer_inputs),
    output:
        anim="results/{identity}/infer/{task}/anim.npz",
        noipc="results/{identity}/infer/{task}/anim_noipc.npz",
        report="results/{identity}/infer/{task}/report.json",
    log:
        "logs/infer/{identity}/{task}.log",
    benchmark:
        "benchmarks/infer/{identity}/{task}.tsv"
    conda:
        "../envs/physface.yaml"
    threads: 1
    resources:
        mem_mb=4000,
        runtime=60,
        gpu=GPUS,
    params:
        device=DEVICE,
        args=lambda wildcards, input: infer_args(wildcards, input),
        config=stage_json("infer"),
        out_dir=lambda wildcards, output: os.path.dirname(output.anim),
    shell:
        "physface infer {params.args} --config '{params.config}'"
        " --threads {threads} --device {params.device} --out-dir {params.out_dir} -v --no-progress 2> {log}"


rule video:
    input:
        unpack(video_inputs),
    output:
        video=report(
            "results/{identity}/infer/{task}/video.mp4",
            caption="../report/video.rst",
            category="Videos",
            subcategory="{identity}",
            labels={"identity": "{identity}", "task": "{task}"},
        ),
        info="results/{identity}/infer/{task}/video.mp4.json",
    log:
        "logs/video/{identity}/{task}.log",
    benchmark:
        "benchmarks/video/{identity}/{task}.tsv"
    conda:
        "../envs/physface.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=30,
    params:
        reference=lambda wildcards, input: (
            "" if wildcards.task == "retarget" else f"--reference {input.test}"
        ),
        fps=config["synth"]["fps"],
    shell:
        "physface render-video --anim {input.anim} --anim-noipc {input.noipc} {params.reference}"
        " --expressions {input.expressions} --weights {input.weights} --weights-key test_weights"
        " --meta {input.meta} --fps {params.fps} --out {output.video} -v --no-progress 2> {log}"


rule infer_summary:
    input:
        reports=expand(
            "results/{identity}/infer/{task}/report.json",
            identity=INFER_IDENTITIES,
            task=INFER_TASKS,
        ),
        meta=expand(rules.synth.output.meta, identity=INFER_IDENTITIES),
        mandible=expand(rules.synth.output.mandible, identity=INFER_IDENTITIES),
        test=expand(rules.synth_test.output.test, identity=INFER_IDENTITIES),
    output:
        json="results/all/infer/summary.json",
        md="results/all/infer/summary.md",
        csv=report(
            "results/all/infer/summary.csv",
            caption="../report/summary.rst",
            category="Inference",
        ),
    log:
        "logs/infer/summary.log",
    benchmark:
        "benchmarks/infer/summary.tsv"
    conda:
        "../envs/physface.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    params:
        args=lambda wildcards, input: " ".join(
            f"--identity {i} --infer-dir results/{i}/infer --meta {m} --mandible {b} --test {t}"
            for i, m, b, t in zip(
                INFER_IDENTITIES, input.meta, input.mandible, input.test
            )
        ),
    shell:
        "physface infer-summary {params.args} --out-json {output.json} --out-md {output.md} --out-csv {output.csv}"
        " -v --no-progress 2> {log}"
