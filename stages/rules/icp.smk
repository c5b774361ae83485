if REGISTER:

    rule icp:
        input:
            unpack(icp_inputs),
        output:
            poses=pose_file("icp"),
            pairs=f"{RESULTS}/registration/icp.json",
        log:
            f"{LOGS}/icp.log",
        benchmark:
            f"{BENCH}/icp.tsv"
        conda:
            ENV
        threads: 2
        resources:
            mem_mb=4000,
        params:
            scan_ids=SCAN_IDS,
            initial_source=INITIAL_SOURCE,
            fallback=STAGES["icp"]["fallback"],
            icp=STAGES["icp"],
        script:
            "../icp.py"
