if REGISTER:

    rule graph:
        input:
            reduced=REDUCED_FILES,
            poses=pose_file("icp"),
            pairs=f"{RESULTS}/registration/icp.json",
        output:
            graph=f"{RESULTS}/registration/graph.json",
        log:
            f"{LOGS}/graph.log",
        benchmark:
            f"{BENCH}/graph.tsv"
        conda:
            ENV
        threads: 1
        params:
            scan_ids=SCAN_IDS,
            graph=STAGES["graph"],
            explicit=STAGES["pairs"]["explicit"],
        script:
            "../graph.py"
