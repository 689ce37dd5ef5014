# Synth: a synthetic identity in the capture format (data_layout.md), with its ground truth kept apart.
# Needs: nothing but config["synth"] (identities are deterministic functions of the seed and their name).
# Makes: results/{identity}/capture/*.npz + contact_sheet.png, and results/{identity}/truth/ (evaluation only), in
#        two jobs: rule synth everything the training reads, rule synth_test the test frames and the cross-identity
#        truth on them, which only evaluation reads, so that they are made beside the training.


rule synth:
    output:
        face="results/{identity}/capture/face.npz",
        skull="results/{identity}/capture/skull.npz",
        mandible="results/{identity}/capture/mandible.npz",
        template="results/{identity}/capture/template.npz",
        meta="results/{identity}/capture/meta.npz",
        expressions="results/{identity}/capture/expressions.npz",
        train="results/{identity}/capture/train.npz",
        contact_sheet=report(
            "results/{identity}/capture/contact_sheet.png",
            caption="../report/contact_sheet.rst",
            category="Identities",
            labels={"identity": "{identity}"},
        ),
        truth=expand(
            "results/{{identity}}/truth/{name}.npz",
            name=("identity", "style", "muscles", "hexmesh", "expressions", "train"),
        ),
    log:
        "logs/synth/{identity}.log",
    benchmark:
        "benchmarks/synth/{identity}.tsv"
    wildcard_constraints:
        identity=names_regex(SYNTH_IDENTITIES),
    # a training identity's capture before any identity's mapping or lattice fit (common.smk, synth_first)
    priority: SYNTH_PRIORITY
    conda:
        "../envs/physface.yaml"
    threads: 1
    resources:
        mem_mb=4000,
        runtime=30,
    params:
        config=stage_json("synth"),
        capture=lambda wildcards, output: os.path.dirname(output.face),
        truth=lambda wildcards, output: os.path.dirname(output.truth[0]),
    shell:
        "physface synth --identity {wildcards.identity} --config '{params.config}' --part train"
        " --out-capture {params.capture} --out-truth {params.truth} --threads {threads} -v --no-progress 2> {log}"


# below every stage the training waits for: the core the training leaves free makes these (common.smk,
# test_frames_first)
rule synth_test:
    output:
        test="results/{identity}/capture/test.npz",
        truth_test="results/{identity}/truth/test.npz",
        transfer="results/{identity}/truth/transfer.npz",
        retarget="results/{identity}/truth/retarget.npz",
    log:
        "logs/synth_test/{identity}.log",
    benchmark:
        "benchmarks/synth_test/{identity}.tsv"
    wildcard_constraints:
        identity=names_regex(SYNTH_IDENTITIES),
    priority: TEST_PRIORITY
    conda:
        "../envs/physface.yaml"
    threads: 1
    resources:
        mem_mb=4000,
        runtime=30,
    params:
        config=stage_json("synth"),
        capture=lambda wildcards, output: os.path.dirname(output.test),
        truth=lambda wildcards, output: os.path.dirname(output.truth_test),
    shell:
        "physface synth --identity {wildcards.identity} --config '{params.config}' --part test"
        " --out-capture {params.capture} --out-truth {params.truth} --threads {threads} -v --no-progress 2> {log}"
