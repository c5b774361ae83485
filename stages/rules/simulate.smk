if SIMULATED:

    rule simulate:
        output:
            raw=[f"{RESULTS}/raw/{f}" for f in SIM_RAW_FILES],
            truth=[f"{RESULTS}/truth/{f}" for f in SIM_TRUTH_FILES],
        log:
            f"{LOGS}/simulate.log",
        benchmark:
            f"{BENCH}/simulate.tsv"
        conda:
            ENV
        threads: 2
        resources:
            mem_mb=6000,
        params:
            simulation=config.get("simulation"),
            raw_dir=f"{RESULTS}/raw",
            truth_dir=f"{RESULTS}/truth",
        script:
            "../simulate.py"
