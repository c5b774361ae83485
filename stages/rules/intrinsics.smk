if INTRINSICS_FROM == "chessboard":

    rule intrinsics:
        input:
            photos=[raw(f) for f in CAMERA["intrinsic_photos"]["files"]],
        output:
            intrinsics=f"{RESULTS}/camera/intrinsics.json",
            plot=f"{RESULTS}/camera/intrinsics.png",
        log:
            f"{LOGS}/intrinsics.log",
        benchmark:
            f"{BENCH}/intrinsics.tsv"
        conda:
            ENV
        threads: 1
        params:
            names=CAMERA["intrinsic_photos"]["files"],
            board=CAMERA["board"],
        script:
            "../intrinsics.py"

elif INTRINSICS_FROM == "given":

    rule intrinsics_convert:
        input:
            calibration=raw(CAMERA["intrinsics"]["file"]),
            # The image size comes from a photo (a calibration file may disagree with it).
            photo=raw(POSITIONS[PHOTO_IDS[0]]["photos"]["files"][0]),
        output:
            camera=f"{RESULTS}/camera/given-camera.json",
        log:
            f"{LOGS}/intrinsics-convert.log",
        benchmark:
            f"{BENCH}/intrinsics-convert.tsv"
        conda:
            ENV
        threads: 1
        params:
            kind="intrinsics",
            driver=CAMERA["intrinsics"]["driver"],
        script:
            "../calibration_given.py"

    rule intrinsics_given:
        input:
            camera=f"{RESULTS}/camera/given-camera.json",
        output:
            intrinsics=f"{RESULTS}/camera/intrinsics.json",
        log:
            f"{LOGS}/intrinsics.log",
        benchmark:
            f"{BENCH}/intrinsics.tsv"
        conda:
            ENV
        threads: 1
        script:
            "../intrinsics.py"
