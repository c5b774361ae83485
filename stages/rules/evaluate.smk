if SIMULATED:

    rule evaluate:
        input:
            truth_cameras=f"{TRUTH}/cameras.json",
            extrinsics=expand(
                f"{RESULTS}/camera/extrinsics/{{day}}.json", day=EXTRINSIC_DAYS
            ),
            single_extrinsic=(
                [f"{RESULTS}/camera/extrinsics-single.json"]
                if SINGLE_CALIBRATION
                else []
            ),
            intrinsics=f"{RESULTS}/camera/intrinsics.json",
            truth_colour=expand(f"{TRUTH}/colour/{{scan}}.npz", scan=COLOUR_SCAN_IDS),
            colour_choices=expand(
                f"{RESULTS}/colour/{{scan}}.npz", scan=COLOUR_SCAN_IDS
            ),
        output:
            evaluation=f"{RESULTS}/evaluate/evaluation.json",
        log:
            f"{LOGS}/evaluate.log",
        conda:
            ENV
        threads: 1
        params:
            extrinsic_days=EXTRINSIC_DAYS,
        script:
            "../evaluate.py"
