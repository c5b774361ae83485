if HAS_TRACKING:

    rule markers:
        input:
            scan=f"{RESULTS}/import/{{scan}}.ply",
        output:
            markers=f"{RESULTS}/tracking/markers/{{scan}}.json",
        log:
            f"{LOGS}/markers/{{scan}}.log",
        benchmark:
            f"{BENCH}/markers/{{scan}}.tsv"
        conda:
            ENV
        threads: 1
        params:
            scan_id=lambda w: w.scan,
            stage=STAGES["markers"],
        script:
            "../markers.py"

    rule tracking:
        input:
            markers=expand(f"{RESULTS}/tracking/markers/{{scan}}.json", scan=SCAN_IDS),
            logs=expand(f"{RESULTS}/import/logs/{{day}}", day=TRACKING_DAY_IDS),
            prior=pose_file("prior"),
        output:
            poses=pose_file("tracking"),
            calibration=f"{RESULTS}/tracking/calibration.json",
        log:
            f"{LOGS}/tracking.log",
        benchmark:
            f"{BENCH}/tracking.tsv"
        conda:
            ENV
        threads: 1
        params:
            scan_ids=SCAN_IDS,
            day_ids=TRACKING_DAY_IDS,
            stage=STAGES["tracking"],
        script:
            "../tracking.py"
