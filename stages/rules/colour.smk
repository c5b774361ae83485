rule colour:
    input:
        scan=f"{RESULTS}/import/{{scan}}.ply",
        photos=f"{RESULTS}/undistort/{{scan}}",
        camera=f"{RESULTS}/undistort/{{scan}}.json",
        extrinsic=lambda w: f"{RESULTS}/camera/extrinsics/{SCANS[w.scan]['day']}.json",
    output:
        scan=f"{RESULTS}/colour/{{scan}}.ply",
        choice=f"{RESULTS}/colour/{{scan}}.npz",
        summary=f"{RESULTS}/colour/{{scan}}.json",
    log:
        f"{LOGS}/colour/{{scan}}.log",
    benchmark:
        f"{BENCH}/colour/{{scan}}.tsv"
    conda:
        ENV
    threads: 2
    resources:
        mem_mb=4000,
    params:
        method=config["stages"]["colour"]["method"],
        use_test=config["stages"]["colour"]["use_test"],
        day=lambda w: SCANS[w.scan]["day"],
    script:
        "../colour.py"
