if HAS_FBR:

    rule fbr:
        input:
            scans=SCAN_FILES,
            panoramas=expand(f"{RESULTS}/panoramas/{{scan}}", scan=SCAN_IDS),
            candidates=f"{RESULTS}/registration/candidates.json",
            prior=pose_file("prior"),
        output:
            poses=pose_file("fbr"),
            pairs=f"{RESULTS}/registration/fbr.json",
        log:
            f"{LOGS}/fbr.log",
        benchmark:
            f"{BENCH}/fbr.tsv"
        conda:
            ENV
        threads: 2
        resources:
            mem_mb=6000,
        params:
            scan_ids=SCAN_IDS,
            fbr=STAGES["fbr"],
        script:
            "../fbr.py"
