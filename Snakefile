# scanflow: raw campaign -> imported scans -> registered poses and coloured scans -> metrics, export -> floor plan, report -> archive deposit.
# Run with exactly one site file: snakemake --configfile config/sites/<site>.yaml (make run SITE=<site>).
from snakemake.utils import min_version

min_version("9.0")


include: "stages/rules/common.smk"


# Every rule runs in the stage image under --sdm apptainer (docs/containers.md); in the pinned conda
# environment envs/scanflow.yaml under --sdm conda; in the current environment otherwise.
container: config["container_image"]


include: "stages/rules/simulate.smk"
include: "stages/rules/import.smk"
include: "stages/rules/prior.smk"
include: "stages/rules/odometry.smk"
include: "stages/rules/tracking.smk"
include: "stages/rules/panorama.smk"
include: "stages/rules/pairs.smk"
include: "stages/rules/fbr.smk"
include: "stages/rules/icp.smk"
include: "stages/rules/reduce.smk"
include: "stages/rules/graph.smk"
include: "stages/rules/global.smk"
include: "stages/rules/epoch.smk"
include: "stages/rules/change.smk"
include: "stages/rules/intrinsics.smk"
include: "stages/rules/undistort.smk"
include: "stages/rules/cocalibrate.smk"
include: "stages/rules/colour.smk"
include: "stages/rules/evaluate.smk"
include: "stages/rules/summary.smk"
include: "stages/rules/export.smk"
include: "stages/rules/floorplan.smk"
include: "stages/rules/report.smk"
include: "stages/rules/deposit.smk"


rule all:
    default_target: True
    input:
        final_targets(),
