if HAS_FBR:

    rule panorama:
        input:
            scan=f"{RESULTS}/import/{{scan}}.ply",
        output:
            panoramas=directory(f"{RESULTS}/panoramas/{{scan}}"),
            summary=f"{RESULTS}/panoramas/{{scan}}.json",
        log:
            f"{LOGS}/panorama/{{scan}}.log",
        benchmark:
            f"{BENCH}/panorama/{{scan}}.tsv"
        conda:
            ENV
        threads: 1
        resources:
            mem_mb=3000,
        params:
            scan_id=lambda w: w.scan,
            panorama=STAGES["panorama"],
        script:
            "../panorama.py"
