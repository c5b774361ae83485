rule prior:
    input:
        summaries=expand(f"{RESULTS}/import/{{scan}}.json", scan=SCAN_IDS),
    output:
        poses=f"{RESULTS}/poses/prior.json",
    log:
        f"{LOGS}/prior.log",
    benchmark:
        f"{BENCH}/prior.tsv"
    conda:
        ENV
    threads: 1
    script:
        "../prior.py"
