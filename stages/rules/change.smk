if EARLIER:

    rule change:
        input:
            epoch=f"{RESULTS}/epoch/epoch.json",
            scans=SCAN_FILES,
            poses=pose_file("global"),
            covariance=f"{RESULTS}/poses/global_covariance.json",
            earlier_scans=EARLIER_FILES["earlier_scans"],
            earlier_poses=EARLIER_FILES["earlier_poses"],
            earlier_covariance=EARLIER_COVARIANCE,
        output:
            report=f"{RESULTS}/change/change.json",
            laz=f"{RESULTS}/change/change.laz",
            map=f"{RESULTS}/change/change_map.png",
        log:
            f"{LOGS}/change.log",
        benchmark:
            f"{BENCH}/change.tsv"
        conda:
            ENV
        threads: 2
        resources:
            mem_mb=8000,
        params:
            site=SITE,
            earlier=EARLIER,
            scan_ids=SCAN_IDS,
            earlier_scan_ids=EARLIER_SCAN_IDS,
            params=STAGES["change"],
        script:
            "../change.py"
