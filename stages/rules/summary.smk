rule summary:
    input:
        imports=expand(f"{RESULTS}/import/{{scan}}.json", scan=SCAN_IDS),
    output:
        metrics=f"{RESULTS}/report/metrics.json",
    log:
        f"{LOGS}/summary.log",
    conda:
        ENV
    threads: 1
    script:
        "../summary.py"
