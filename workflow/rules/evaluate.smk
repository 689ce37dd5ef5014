# Evaluation (paper 5.1): Table 1, single vs multi-identity scatter, T-SNE and style scores.
# Needs: the trained models and, per training identity, its test capture and test blendweights.
# Makes: results/all/evaluate/{table1.csv, table1.md, errors.npz, scatter.png, tsne.png, disentanglement.json,
#        cross_identity.csv} (style transfer and retargeting against the synthetic truth)
#        (rule evaluate: the models of experiments.variants; rule evaluate_table1: every Table 1 model).


rule evaluate:
    input:
        unpack(lambda wildcards: evaluate_inputs(wildcards.table)),
    output:
        table="results/all/evaluate/{table}/table1.csv",
        markdown="results/all/evaluate/{table}/table1.md",
        errors="results/all/evaluate/{table}/errors.npz",
        scatter="results/all/evaluate/{table}/scatter.png",
        tsne="results/all/evaluate/{table}/tsne.png",
        scores="results/all/evaluate/{table}/disentanglement.json",
        cross="results/all/evaluate/{table}/cross_identity.csv",
    log:
        "logs/evaluate/{table}.log",
    benchmark:
        "benchmarks/evaluate/{table}.tsv"
    conda:
        "../envs/physface.yaml"
    threads: 2
    resources:
        mem_mb=8000,
        runtime=60,
    params:
        args=lambda wildcards, input: evaluate_args(input, wildcards.table),
        out_dir=lambda wildcards, output: os.path.dirname(output.table),
        seed=config["seed"],
    shell:
        "physface evaluate {params.args} --seed {params.seed} --out-dir {params.out_dir} --no-progress 2> {log}"
