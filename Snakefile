# scanflow: raw campaign -> imported, checked and summarised scans (later: registered, coloured, archived).
# Run with exactly one site file: snakemake --configfile config/sites/<site>.yaml (make run SITE=<site>).
from snakemake.utils import min_version

min_version("9.0")


include: "stages/rules/common.smk"
include: "stages/rules/simulate.smk"
include: "stages/rules/import.smk"
include: "stages/rules/prior.smk"
include: "stages/rules/intrinsics.smk"
include: "stages/rules/undistort.smk"
include: "stages/rules/cocalibrate.smk"
include: "stages/rules/colour.smk"
include: "stages/rules/evaluate.smk"
include: "stages/rules/summary.smk"


rule all:
    default_target: True
    input:
        [f"{RESULTS}/poses/prior.json"] if SCAN_IDS else [],
        f"{RESULTS}/report/metrics.json",
