rule undistort:
    input:
        photos=lambda w: [raw(f) for f in SCANS[w.scan]["photos"]["files"]],
        photo_summary=f"{RESULTS}/import/photos/{{scan}}.json",
        intrinsics=f"{RESULTS}/camera/intrinsics.json",
    output:
        photos=directory(f"{RESULTS}/undistort/{{scan}}"),
        summary=f"{RESULTS}/undistort/{{scan}}.json",
    log:
        f"{LOGS}/undistort/{{scan}}.log",
    benchmark:
        f"{BENCH}/undistort/{{scan}}.tsv"
    conda:
        ENV
    threads: 1
    params:
        names=lambda w: SCANS[w.scan]["photos"]["files"],
        position_id=lambda w: w.scan,
    script:
        "../undistort.py"
