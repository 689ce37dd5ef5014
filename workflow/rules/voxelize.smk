# Voxelize: the identity's neutral face and bones -> hex lattice (with virtual copies) + embedding.
# Needs: results/{identity}/capture/{face,skull,mandible}.npz (rule synth, or any capture source).
# Makes: results/{identity}/voxelize/{hexmesh.npz, embedding.npz, lattice.vtu, report.json}.


rule voxelize:
    input:
        face=rules.synth.output.face,
        skull=rules.synth.output.skull,
        mandible=rules.synth.output.mandible,
    output:
        hexmesh="results/{identity}/voxelize/hexmesh.npz",
        embedding="results/{identity}/voxelize/embedding.npz",
        vtu="results/{identity}/voxelize/lattice.vtu",
        report="results/{identity}/voxelize/report.json",
    log:
        "logs/voxelize/{identity}.log",
    benchmark:
        "benchmarks/voxelize/{identity}.tsv"
    priority: IDENTITY_PRIORITY
    conda:
        "../envs/physface.yaml"
    threads: 1
    resources:
        mem_mb=4000,
        runtime=20,
    params:
        config=stage_json("voxelize"),
    shell:
        "physface voxelize --face {input.face} --skull {input.skull} --mandible {input.mandible}"
        " --config '{params.config}' --out-hexmesh {output.hexmesh} --out-embedding {output.embedding}"
        " --out-vtu {output.vtu} --out-report {output.report} -v --no-progress 2> {log}"
