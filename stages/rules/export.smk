rule export:
    input:
        scans=[export_scan_file(s) for s in SCAN_IDS],
        summaries=expand(f"{RESULTS}/import/{{scan}}.json", scan=SCAN_IDS),
        poses=pose_file(EXPORT_SOURCE),
        photos=expand(f"{RESULTS}/undistort/{{scan}}.json", scan=COLOUR_SCAN_IDS),
        photo_folders=expand(f"{RESULTS}/undistort/{{scan}}", scan=COLOUR_SCAN_IDS),
        extrinsics=expand(f"{RESULTS}/camera/extrinsics/{{day}}.json", day=EXPORT_DAYS),
    output:
        e57=f"{EXPORT}/{SITE}.e57",
        laz=f"{EXPORT}/{SITE}.laz",
        copc=f"{EXPORT}/{SITE}.copc.laz",
        ply=f"{EXPORT}/{SITE}.ply",
        scans=directory(f"{EXPORT}/scans"),
        matrices=directory(f"{EXPORT}/matrices"),
        frames=directory(f"{EXPORT}/frames"),
        summary=f"{EXPORT}/export.json",
    log:
        f"{LOGS}/export.log",
    benchmark:
        f"{BENCH}/export.tsv"
    conda:
        ENV
    threads: 1
    resources:
        mem_mb=4000,
    params:
        pose_source=EXPORT_SOURCE,
        scan_days={s: SCANS[s]["day"] for s in SCAN_IDS},
        photo_scans=COLOUR_SCAN_IDS,
        extrinsic_days=EXPORT_DAYS,
    script:
        "../export.py"
