# Snakemake reads this workflow profile by itself (profiles/default). Runtime choices live here, not in
# the site config.
cores: 2
printshellcmds: true
show-failed-logs: true
# Raw scans are megabytes to gigabytes: Snakemake records an input's checksum only up to this size, and
# a touched raw file with unchanged content reruns nothing only when its checksum was recorded
# (tests/workflow/test_reruns.py). 4 GB covers a campaign's largest raw scan; hashing costs ~0.3 s/100 MB.
max-checksum-file-size: 4000000000
# A run that was killed (out of memory, a reboot) leaves the outputs of its running jobs marked
# incomplete: the next run redoes those jobs instead of stopping. Its lock stays too; remove it with
# `make run SITE=<site> ARGS=--unlock` (tests/reliability/test_kill_resume.py).
rerun-incomplete: true
