if REGISTER:

    rule pairs:
        input:
            unpack(pairs_inputs),
        output:
            candidates=f"{RESULTS}/registration/candidates.json",
        log:
            f"{LOGS}/pairs.log",
        benchmark:
            f"{BENCH}/pairs.tsv"
        conda:
            ENV
        threads: 1
        params:
            scan_ids=SCAN_IDS,
            pairs=STAGES["pairs"],
        script:
            "../pairs.py"
