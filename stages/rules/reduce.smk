if REGISTER:

    rule reduce:
        input:
            scan=f"{RESULTS}/import/{{scan}}.ply",
        output:
            reduced=f"{RESULTS}/reduced/{{scan}}.npz",
        log:
            f"{LOGS}/reduce/{{scan}}.log",
        benchmark:
            f"{BENCH}/reduce/{{scan}}.tsv"
        conda:
            ENV
        threads: 1
        resources:
            mem_mb=2000,
        params:
            global_voxel_m=STAGES["global"]["voxel_m"],
            global_max_range_m=STAGES["global"]["max_range_m"],
            graph_voxel_m=STAGES["graph"]["voxel_m"],
        script:
            "../reduce.py"
