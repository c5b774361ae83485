if EVALUATE:

    rule evaluate:
        input:
            unpack(evaluate_inputs),
        output:
            evaluation=f"{RESULTS}/evaluate/evaluation.json",
            topview=f"{RESULTS}/evaluate/topview.png",
        log:
            f"{LOGS}/evaluate.log",
        benchmark:
            f"{BENCH}/evaluate.tsv"
        conda:
            ENV
        threads: 1
        params:
            extrinsic_days=EXTRINSIC_DAYS,
            truth_driver=TRUTH_DRIVER,
            truth_stems=truth_stems(),
            scan_ids=SCAN_IDS,
            pose_sources=POSE_SOURCES,
            pair_sources=PAIR_SOURCES,
            site=SITE,
        script:
            "../evaluate.py"
