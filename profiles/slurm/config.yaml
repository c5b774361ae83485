# The scanflow workflow on a SLURM cluster (docs/cluster.md). Select it INSTEAD of profiles/default:
#   snakemake --workflow-profile profiles/slurm --configfile config/sites/<site>.yaml
# A workflow profile replaces profiles/default as a whole (Snakemake reads only one workflow profile), so
# the run-time keys of profiles/default that matter on a cluster are repeated here. Do not use it as
# `--profile profiles/slurm`: profiles/default would then be read as well and its `cores: 2` would cap
# the whole cluster run at two cores.
# Each job is submitted with sbatch and runs its own Snakemake inside the allocation, so the working
# directory (results/, .snakemake/) must be on a file system that every node sees.

executor: slurm
# At most this many SLURM jobs queued or running at once (a tiny site has about 30 jobs, the demo 60).
jobs: 50
printshellcmds: true
show-failed-logs: true
# As in profiles/default (it says why): a touched raw scan with unchanged content reruns nothing.
max-checksum-file-size: 4000000000
# Outputs are written atomically before the job ends; on a networked file system they may show up on the
# submitting node a little later: wait this long (seconds) for a missing output before calling it failed.
latency-wait: 60

# --- how Snakemake tracks the jobs -------------------------------------------------------------------
# squeue, not the default sacct: sacct needs SLURM accounting (slurmdbd). Without it sacct fails, jobs
# silently drop out of tracking and Snakemake waits forever. squeue sees a finished job only for
# MinJobAge seconds (slurm.conf, default 300): keep MinJobAge at least three times
# slurm-init-seconds-before-status-checks, or the plugin falls back to sacct. On a cluster with
# accounting, sacct is the better choice (it also reports finished jobs' states reliably).
slurm-status-command: squeue
# Seconds before the first status check of a new job, and between two rounds of checks. The plugin's
# defaults (40 s, 10 s) add minutes to a workflow of short jobs; a busy production cluster may ask for
# longer intervals (be kind to slurmctld: one squeue call per round covers all jobs).
slurm-init-seconds-before-status-checks: 5
seconds-between-status-checks: 5

# --- SLURM account and partition: adjust to your cluster ----------------------------------------------
# Without them the plugin guesses an account (it warns) and sbatch uses the default partition.
# slurm-no-account: true        # clusters without accounts
# default-resources adds:  slurm_account: "<account>"   slurm_partition: "<partition>"

# --- resources -----------------------------------------------------------------------------------------
# threads -> sbatch --cpus-per-task, mem_mb -> --mem (MB per job), runtime -> -t (MINUTES; "2h" works too).
# Every rule a site can run is listed below (`snakemake --configfile config/sites/<site>.yaml --list-rules`
# over all sites; `all` is a target without a job). The values repeat the rules' own `threads:` and
# `resources: mem_mb` (stages/rules/*.smk) and add a wall-time limit sized for the demo and the real
# sites with room to spare (the longest measured job: simulate of the demo, 2.5 min, 1 GB peak; see the
# benchmarks/ folder of a run). A bigger campaign needs more: raise the runtime of the rules that grow
# with the scan count (pairs, fbr, icp, global_registration, graph, export, deposit) and the memory of
# those that grow with the largest scan (import_scan, panorama, colour, export).
default-resources:
  mem_mb: 1000
  runtime: 30
  tmpdir: system_tmpdir

set-threads:
  simulate: 2
  import_scan: 1
  import_calibration: 1
  import_photos: 1
  import_logs: 1
  prior: 1
  odometry: 1
  tracking: 1
  markers: 1
  panorama: 1
  pairs: 1
  fbr: 2
  icp: 2
  reduce: 1
  graph: 1
  global_registration: 2
  intrinsics: 1
  intrinsics_convert: 1
  intrinsics_given: 1
  undistort: 1
  cocalibrate: 1
  cocalibrate_single: 1
  extrinsic_given: 1
  colour: 2
  evaluate: 1
  summary: 1
  export: 1
  floorplan: 1
  report: 1
  deposit: 1

set-resources:
  simulate: {mem_mb: 6000, runtime: 60}
  import_scan: {mem_mb: 2000, runtime: 20}
  import_calibration: {mem_mb: 2000, runtime: 20}
  import_photos: {mem_mb: 1000, runtime: 20}
  import_logs: {mem_mb: 1000, runtime: 20}
  prior: {mem_mb: 1000, runtime: 10}
  odometry: {mem_mb: 1000, runtime: 20}
  tracking: {mem_mb: 1000, runtime: 30}
  markers: {mem_mb: 1000, runtime: 20}
  panorama: {mem_mb: 3000, runtime: 20}
  pairs: {mem_mb: 1000, runtime: 30}
  fbr: {mem_mb: 6000, runtime: 60}
  icp: {mem_mb: 4000, runtime: 120}
  reduce: {mem_mb: 2000, runtime: 20}
  graph: {mem_mb: 1000, runtime: 20}
  global_registration: {mem_mb: 6000, runtime: 60}
  intrinsics: {mem_mb: 1000, runtime: 30}
  intrinsics_convert: {mem_mb: 1000, runtime: 10}
  intrinsics_given: {mem_mb: 1000, runtime: 10}
  undistort: {mem_mb: 1000, runtime: 30}
  cocalibrate: {mem_mb: 1000, runtime: 60}
  cocalibrate_single: {mem_mb: 1000, runtime: 60}
  extrinsic_given: {mem_mb: 1000, runtime: 10}
  colour: {mem_mb: 4000, runtime: 30}
  evaluate: {mem_mb: 1000, runtime: 20}
  summary: {mem_mb: 1000, runtime: 10}
  export: {mem_mb: 4000, runtime: 60}
  floorplan: {mem_mb: 3000, runtime: 30}
  report: {mem_mb: 1000, runtime: 20}
  deposit: {mem_mb: 3000, runtime: 60}
# As in profiles/default: a killed run's cut-off jobs run again on the next run (after --unlock).
rerun-incomplete: true
