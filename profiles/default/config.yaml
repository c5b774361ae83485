# Snakemake reads this workflow profile by itself (profiles/default). Runtime choices live here, not in
# the site config.
cores: 2
printshellcmds: true
show-failed-logs: true
