rule deposit:
    input:
        raw=[raw(name) for name in DEPOSIT_RAW_NAMES],
        model=[
            f"{EXPORT}/{SITE}.laz",
            f"{EXPORT}/{SITE}.copc.laz",
            f"{EXPORT}/{SITE}.e57",
        ],
        matrices=f"{EXPORT}/matrices",
        frames=f"{EXPORT}/frames",
        report=[
            f"{RESULTS}/report/index.html",
            f"{RESULTS}/report/floorplan.png",
            f"{RESULTS}/report/floorplan.svg",
            f"{RESULTS}/report/metrics.json",
            f"{EXPORT}/export.json",
        ],
        summaries=expand(f"{RESULTS}/import/{{scan}}.json", scan=SCAN_IDS),
        poses=pose_file(EXPORT_SOURCE),
        change=CHANGE_DEPOSIT,
    output:
        bag=directory(f"{RESULTS}/deposit"),
    log:
        f"{LOGS}/deposit.log",
    benchmark:
        f"{BENCH}/deposit.tsv"
    conda:
        ENV
    threads: 1
    resources:
        mem_mb=3000,
    params:
        raw_names=DEPOSIT_RAW_NAMES,
        # folders the bag may read from (a link out of them is refused)
        raw_root=lambda w, input: os.path.commonpath(
            [os.path.abspath(f) for f in input.raw]
        ),
        config_file=str(CONFIG_FILE),
        workflow_dir=workflow.basedir,
        params=STAGES["deposit"],
        results=lambda w, input: os.path.dirname(os.path.dirname(input.poses)),
    script:
        "../deposit.py"
