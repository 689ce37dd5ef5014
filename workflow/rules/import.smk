# Import: identities from real data in the capture format (data_layout.md); no ground truth.
# Needs: config["imported"] (per identity its source) and, for ICT-FaceKit identities, config["import_ict"].
# Makes: results/{identity}/capture/*.npz + contact_sheet.png + import_report.json.


rule import_ict:
    input:
        recordings=ict_recordings,
    output:
        **CAPTURE_FILES,
        contact_sheet=report(
            "results/{identity}/capture/contact_sheet.png",
            caption="../report/contact_sheet.rst",
            category="Identities",
            labels={"identity": "{identity}"},
        ),
        report="results/{identity}/capture/import_report.json",
    log:
        "logs/import_ict/{identity}.log",
    benchmark:
        "benchmarks/import_ict/{identity}.tsv"
    wildcard_constraints:
        identity=names_regex(ICT_IDENTITIES),
    priority: IDENTITY_PRIORITY
    conda:
        "../envs/physface.yaml"
    threads: 1
    resources:
        mem_mb=6000,
        runtime=20,
    params:
        config=ict_json(),
        facekit=config.get("import_ict", {}).get("facekit", ""),
        bones=config.get("import_ict", {}).get("bones", ""),
        coefficients=ict_coefficients,
        recordings=lambda wildcards, input: " ".join(
            f"--recording {r}" for r in input.recordings
        ),
        capture=lambda wildcards, output: os.path.dirname(output.face),
    shell:
        "physface import-ict --facekit {params.facekit} --bones {params.bones} {params.coefficients}"
        " {params.recordings} --name {wildcards.identity} --config '{params.config}'"
        " --out-capture {params.capture} -v --no-progress 2> {log}"


rule import_capture:
    input:
        spec=lambda wildcards: os.path.join(
            IMPORTED[wildcards.identity]["folder"], "capture.yaml"
        ),
    output:
        **CAPTURE_FILES,
        contact_sheet=report(
            "results/{identity}/capture/contact_sheet.png",
            caption="../report/contact_sheet.rst",
            category="Identities",
            labels={"identity": "{identity}"},
        ),
        report="results/{identity}/capture/import_report.json",
    log:
        "logs/import_capture/{identity}.log",
    benchmark:
        "benchmarks/import_capture/{identity}.tsv"
    wildcard_constraints:
        identity=names_regex(CAPTURE_IDENTITIES),
    priority: IDENTITY_PRIORITY
    conda:
        "../envs/physface.yaml"
    threads: 1
    resources:
        mem_mb=6000,
        runtime=20,
    params:
        folder=lambda wildcards, input: os.path.dirname(input.spec),
        capture=lambda wildcards, output: os.path.dirname(output.face),
    shell:
        "physface import-capture --folder {params.folder} --name {wildcards.identity}"
        " --out-capture {params.capture} -v --no-progress 2> {log}"
