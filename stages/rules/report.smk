rule report:
    input:
        unpack(summary_inputs),
        metrics=f"{RESULTS}/report/metrics.json",
        floorplan=f"{RESULTS}/report/floorplan.png",
        change_figures=CHANGE_FIGURES,
    output:
        html=f"{RESULTS}/report/index.html",
    log:
        f"{LOGS}/report.log",
    benchmark:
        f"{BENCH}/report.tsv"
    conda:
        ENV
    threads: 1
    params:
        # the results folder, from the input (where the optional JSONs are)
        results=lambda w, input: os.path.dirname(os.path.dirname(input.metrics)),
    script:
        "../report.py"
