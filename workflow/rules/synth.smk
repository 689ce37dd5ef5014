# Synth: a synthetic identity in the capture format (data_layout.md), with its ground truth kept apart.
# Needs: nothing but config["synth"] (identities are deterministic functions of the seed and their name).
# Makes: results/{identity}/capture/*.npz + contact_sheet.png, and results/{identity}/truth/ (evaluation only).


rule synth:
    output:
        face="results/{identity}/capture/face.npz",
        skull="results/{identity}/capture/skull.npz",
        mandible="results/{identity}/capture/mandible.npz",
        template="results/{identity}/capture/template.npz",
        meta="results/{identity}/capture/meta.npz",
        expressions="results/{identity}/capture/expressions.npz",
        train="results/{identity}/capture/train.npz",
        test="results/{identity}/capture/test.npz",
        contact_sheet=report(
            "results/{identity}/capture/contact_sheet.png",
            caption="../report/contact_sheet.rst",
            category="Identities",
            labels={"identity": "{identity}"},
        ),
        truth=directory("results/{identity}/truth"),
    log:
        "logs/synth/{identity}.log",
    benchmark:
        "benchmarks/synth/{identity}.tsv"
    wildcard_constraints:
        identity=names_regex(SYNTH_IDENTITIES),
    priority: IDENTITY_PRIORITY
    conda:
        "../envs/physface.yaml"
    threads: 1
    resources:
        mem_mb=4000,
        runtime=30,
    params:
        config=stage_json("synth"),
        capture=lambda wildcards, output: os.path.dirname(output.face),
    shell:
        "physface synth --identity {wildcards.identity} --config '{params.config}'"
        " --out-capture {params.capture} --out-truth {output.truth} --threads {threads} -v --no-progress 2> {log}"
