if EARLIER:

    rule epoch:
        input:
            unpack(epoch_inputs),
        output:
            report=f"{RESULTS}/epoch/epoch.json",
            picture=f"{RESULTS}/epoch/stable.png",
        log:
            f"{LOGS}/epoch.log",
        benchmark:
            f"{BENCH}/epoch.tsv"
        conda:
            ENV
        threads: 2
        resources:
            mem_mb=6000,
        params:
            site=SITE,
            earlier=EARLIER,
            scan_ids=SCAN_IDS,
            earlier_scan_ids=EARLIER_SCAN_IDS,
            params=STAGES["epoch"],
            fbr=STAGES["fbr"],
        script:
            "../epoch.py"
