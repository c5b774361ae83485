# Validates the one site file given on the command line and holds the input functions;
# rules never parse the config themselves.
import re
import sys
from pathlib import Path

# The shared package, also when it is not pip-installed.
sys.path.insert(0, workflow.basedir)

from scanflow import se3
from scanflow.config import prior_matrix, raw_file, scans, validate_site
from scanflow.errors import ConfigError

# A bad config stops the run before any job with one line (SystemExit: no traceback around it).
if len(workflow.overwrite_configfiles) != 1:
    sys.exit(
        "scanflow: give exactly one site file: snakemake --configfile config/sites/<site>.yaml "
        "(or make run SITE=<site>); no default config is read"
    )
CONFIG_FILE = Path(workflow.overwrite_configfiles[0])
try:
    validate_site(config, CONFIG_FILE)
except ConfigError as e:
    sys.exit(f"scanflow: {e.one_line()}")

SITE = config["site"]["id"]
RESULTS = f"results/{SITE}"
LOGS = f"{RESULTS}/logs"
BENCH = f"{RESULTS}/benchmarks"
ENV = "../../envs/scanflow.yaml"
SCANS = {scan["id"]: scan for scan in scans(config)}
SCAN_IDS = list(SCANS)  # campaign order: the first is the reference scan


wildcard_constraints:
    scan="|".join(re.escape(s) for s in SCAN_IDS),


def import_inputs(wildcards):
    """The raw files of one scan: the scan file and, where the config names one, its pose file."""
    scan = SCANS[wildcards.scan]
    files = {
        "scan": str(
            raw_file(config, scan["scan"]["file"], path=CONFIG_FILE, where="scan.file")
        )
    }
    if "pose" in scan:
        files["pose"] = str(
            raw_file(config, scan["pose"]["file"], path=CONFIG_FILE, where="pose.file")
        )
    return files


def import_source(wildcards):
    """Driver, driver options and metadata of one scan, as plain (deterministic) values."""
    scan = SCANS[wildcards.scan]
    source = scan["scan"]
    instruments = config["site"]["instruments"]
    return {
        "driver": source["driver"],
        "options": {k: v for k, v in source.items() if k not in ("file", "driver")},
        "scan_id": scan["id"],
        "day": scan["day"],
        "raw_name": source["file"],
        "pose_driver": scan["pose"]["driver"] if "pose" in scan else None,
        "prior": se3.to_rows(prior_matrix(scan["prior"])) if "prior" in scan else None,
        "time_iso": scan.get("time"),
        "sensor": dict(instruments.get(scan["sensor"], {}), key=scan["sensor"]),
    }
