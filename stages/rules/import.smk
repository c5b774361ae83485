rule import_scan:
    input:
        unpack(import_inputs),
    output:
        scan=f"{RESULTS}/import/{{scan}}.ply",
        summary=f"{RESULTS}/import/{{scan}}.json",
    log:
        f"{LOGS}/import/{{scan}}.log",
    benchmark:
        f"{BENCH}/import/{{scan}}.tsv"
    conda:
        ENV
    threads: 1
    resources:
        mem_mb=2000,
    params:
        source=import_source,
        stage=config["stages"]["import"],
    script:
        "../import.py"
