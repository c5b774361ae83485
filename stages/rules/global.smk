if REGISTER:

    rule global_registration:
        input:
            reduced=REDUCED_FILES,
            initial=pose_file("icp"),
            graph=f"{RESULTS}/registration/graph.json",
        output:
            poses=pose_file("global"),
            report=f"{RESULTS}/registration/global.json",
            covariance=f"{RESULTS}/poses/global_covariance.json",
        log:
            f"{LOGS}/global.log",
        benchmark:
            f"{BENCH}/global.tsv"
        conda:
            ENV
        threads: 2
        resources:
            mem_mb=6000,
        params:
            scan_ids=SCAN_IDS,
            params=STAGES["global"],
        script:
            "../global_registration.py"
