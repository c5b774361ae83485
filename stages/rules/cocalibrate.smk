if EXTRINSIC_GIVEN:

    rule extrinsic_given:
        input:
            calibration=raw(CAMERA["extrinsic"]["file"]),
        output:
            extrinsic=f"{RESULTS}/camera/extrinsics/{{day}}.json",
        log:
            f"{LOGS}/cocalibrate/{{day}}.log",
        benchmark:
            f"{BENCH}/cocalibrate/{{day}}.tsv"
        conda:
            ENV
        threads: 1
        params:
            kind="extrinsic",
            driver=CAMERA["extrinsic"]["driver"],
            day=lambda w: w.day,
        script:
            "../calibration_given.py"

else:

    rule cocalibrate:
        input:
            captures=lambda w: capture_files([w.day], "scan"),
            photos=lambda w: capture_files([w.day], "photo"),
            photo_summaries=lambda w: capture_files([w.day], "summary"),
            intrinsics=f"{RESULTS}/camera/intrinsics.json",
        output:
            extrinsic=f"{RESULTS}/camera/extrinsics/{{day}}.json",
        log:
            f"{LOGS}/cocalibrate/{{day}}.log",
        benchmark:
            f"{BENCH}/cocalibrate/{{day}}.tsv"
        conda:
            ENV
        threads: 1
        params:
            capture_ids=lambda w: [c["id"] for c in DAYS[w.day]["calibration"]],
            board=CAMERA.get("board"),
            day=lambda w: w.day,
        script:
            "../cocalibrate.py"

    # One calibration for all days: only to show that the per-day one is needed (evaluate).
    rule cocalibrate_single:
        input:
            captures=capture_files(CALIBRATION_DAYS, "scan"),
            photos=capture_files(CALIBRATION_DAYS, "photo"),
            photo_summaries=capture_files(CALIBRATION_DAYS, "summary"),
            intrinsics=f"{RESULTS}/camera/intrinsics.json",
        output:
            extrinsic=f"{RESULTS}/camera/extrinsics-single.json",
        log:
            f"{LOGS}/cocalibrate/single.log",
        benchmark:
            f"{BENCH}/cocalibrate/single.tsv"
        conda:
            ENV
        threads: 1
        params:
            capture_ids=[
                c["id"] for d in CALIBRATION_DAYS for c in DAYS[d]["calibration"]
            ],
            board=CAMERA.get("board"),
            day="all",
        script:
            "../cocalibrate.py"
