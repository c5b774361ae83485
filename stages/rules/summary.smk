rule summary:
    input:
        unpack(summary_inputs),
        imports=expand(f"{RESULTS}/import/{{scan}}.json", scan=SCAN_IDS),
        photos=expand(f"{RESULTS}/import/photos/{{position}}.json", position=PHOTO_IDS),
        captures=expand(
            f"{RESULTS}/import/calibration/{{capture}}.json", capture=CAPTURE_IDS
        ),
        logs=expand(f"{RESULTS}/import/logs/{{day}}.json", day=LOG_DAY_IDS),
    output:
        metrics=f"{RESULTS}/report/metrics.json",
    log:
        f"{LOGS}/summary.log",
    benchmark:
        f"{BENCH}/summary.tsv"
    conda:
        ENV
    threads: 1
    params:
        extrinsic_days=EXTRINSIC_DAYS if INTRINSICS_FROM else [],
    script:
        "../summary.py"
