rule import_scan:
    input:
        unpack(import_inputs),
    output:
        scan=f"{RESULTS}/import/{{scan}}.ply",
        summary=f"{RESULTS}/import/{{scan}}.json",
    log:
        f"{LOGS}/import/{{scan}}.log",
    benchmark:
        f"{BENCH}/import/{{scan}}.tsv"
    conda:
        ENV
    threads: 1
    resources:
        mem_mb=2000,
    params:
        source=import_source,
        stage=config["stages"]["import"],
    script:
        "../import.py"


rule import_calibration:
    input:
        unpack(capture_inputs),
    output:
        scan=f"{RESULTS}/import/calibration/{{capture}}.ply",
        summary=f"{RESULTS}/import/calibration/{{capture}}.json",
    log:
        f"{LOGS}/import/calibration/{{capture}}.log",
    benchmark:
        f"{BENCH}/import/calibration/{{capture}}.tsv"
    conda:
        ENV
    threads: 1
    resources:
        mem_mb=2000,
    params:
        source=import_source,
        stage=config["stages"]["import"],
    script:
        "../import.py"


rule import_photos:
    input:
        unpack(photo_inputs),
    output:
        summary=f"{RESULTS}/import/photos/{{position}}.json",
    log:
        f"{LOGS}/import/photos/{{position}}.log",
    benchmark:
        f"{BENCH}/import/photos/{{position}}.tsv"
    conda:
        ENV
    threads: 1
    params:
        names=lambda w: POSITIONS[w.position]["photos"]["files"],
        position_id=lambda w: w.position,
        require_exif=lambda w: POSITIONS[w.position]["photos"]["driver"] == "jpeg-exif",
        day=lambda w: POSITIONS[w.position]["day"],
    script:
        "../import_photos.py"


rule import_logs:
    input:
        unpack(log_inputs),
    output:
        summary=f"{RESULTS}/import/logs/{{day}}.json",
        logs=directory(f"{RESULTS}/import/logs/{{day}}"),
    log:
        f"{LOGS}/import/logs/{{day}}.log",
    benchmark:
        f"{BENCH}/import/logs/{{day}}.tsv"
    conda:
        ENV
    threads: 1
    params:
        names=lambda w: {n: log["file"] for n, log in DAYS[w.day]["logs"].items()},
        day=lambda w: w.day,
        scan_ids=lambda w: [s["id"] for s in DAYS[w.day]["scans"]],
        position_ids=lambda w: day_positions(w.day),
    script:
        "../import_logs.py"
