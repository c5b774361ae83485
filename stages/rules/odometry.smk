if HAS_ODOMETRY:

    rule odometry:
        input:
            logs=expand(f"{RESULTS}/import/logs/{{day}}", day=ODOMETRY_DAY_IDS),
            prior=pose_file("prior"),
        output:
            poses=pose_file("odometry"),
            report=f"{RESULTS}/registration/odometry.json",
        log:
            f"{LOGS}/odometry.log",
        benchmark:
            f"{BENCH}/odometry.tsv"
        conda:
            ENV
        threads: 1
        params:
            day_ids=ODOMETRY_DAY_IDS,
            days=odometry_days(),
            robot=config.get("robot"),
            use_imu=STAGES["odometry"]["use_imu"],
        script:
            "../odometry.py"
