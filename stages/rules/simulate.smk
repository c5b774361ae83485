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
            simulation=SIM_PARAMS,
            # The folders, from the outputs (lint: no hard-coded prefixes of outputs).
            raw_dir=lambda w, output: output.raw[0][: -len(SIM_RAW_FILES[0]) - 1],
            truth_dir=lambda w, output: output.truth[0][: -len(SIM_TRUTH_FILES[0]) - 1],
        script:
            "../simulate.py"
