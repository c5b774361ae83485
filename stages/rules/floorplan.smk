rule floorplan:
    input:
        unpack(floorplan_inputs),
        scans=[export_scan_file(s) for s in SCAN_IDS],
        summaries=expand(f"{RESULTS}/import/{{scan}}.json", scan=SCAN_IDS),
        poses=pose_file(EXPORT_SOURCE),
        other_poses=[pose_file(s) for s in reversed(POSE_SOURCES[:-1])],
    output:
        png=f"{RESULTS}/report/floorplan.png",
        svg=f"{RESULTS}/report/floorplan.svg",
        summary=f"{RESULTS}/report/floorplan.json",
    log:
        f"{LOGS}/floorplan.log",
    benchmark:
        f"{BENCH}/floorplan.tsv"
    conda:
        ENV
    threads: 1
    resources:
        mem_mb=3000,
    params:
        params=STAGES["floorplan"],
        title=lambda w: config["site"]["name"],  # a lambda: Snakemake would format braces in the name
        initial_source=INITIAL_SOURCE if REGISTER else None,
        overrides=[o["pair"] for o in STAGES["fbr"].get("pairs") or []],
    script:
        "../floorplan.py"
