# Validates the one site file given on the command line and holds the input functions;
# rules never parse the config themselves.
import os
import re
import sys
from pathlib import Path

# The shared package, also when it is not pip-installed: here, and in every job (a job in the stage
# image or a conda env has the host's environment but not this process's sys.path).
sys.path.insert(0, workflow.basedir)
os.environ.update(
    PYTHONPATH=os.pathsep.join(
        p for p in (workflow.basedir, os.environ.get("PYTHONPATH")) if p
    )
)

from scanflow import se3
from scanflow.config import (
    captures,
    prior_matrix,
    raw_dir,
    raw_file,
    scans,
    validate_site,
)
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
CAPTURES = {capture["id"]: capture for capture in captures(config)}
CAPTURE_IDS = list(CAPTURES)
DAYS = {day["id"]: day for day in config["days"]}
DAY_IDS = list(DAYS)
# Positions with photos: survey scans and calibration captures.
POSITIONS = {p["id"]: p for p in list(SCANS.values()) + list(CAPTURES.values())}
PHOTO_IDS = [p for p in POSITIONS if "photos" in POSITIONS[p]]
LOG_DAY_IDS = [d for d in DAY_IDS if DAYS[d]["logs"]]


def _alternatives(ids):
    return "|".join(re.escape(i) for i in ids) or "(?!)"


wildcard_constraints:
    scan=_alternatives(SCAN_IDS),
    capture=_alternatives(CAPTURE_IDS),
    position=_alternatives(POSITIONS),
    day=_alternatives(DAY_IDS),


SIMULATED = "simulation" in config
if SIMULATED:
    from scanflow.simulated_layout import raw_files, truth_files

    SIM_RAW_FILES = raw_files(config["days"], config["camera"])
    SIM_TRUTH_FILES = truth_files(
        config["days"],
        config["simulation"]["tracking"]["enabled"],
        "changes" in config["simulation"],
    )
    # The simulate rule's parameters: a later epoch's also name the earlier campaign (only then, so that
    # no other site's parameters change and nothing reruns).
    SIM_PARAMS = (
        dict(config["simulation"], earlier=config["earlier"])
        if "earlier" in config
        else config.get("simulation")
    )


def raw(relative):
    """A raw file's path (names were checked when the config was validated). A simulated site's raw
    files are outputs of its simulate rule, so they stay relative to the working directory.
    """
    if SIMULATED:
        return f"{RESULTS}/raw/{relative}"
    return str(
        raw_file(config, relative, path=CONFIG_FILE, where=relative, must_exist=False)
    )


def import_inputs(wildcards):
    """The raw files of one scan: the scan file and, where the config names one, its pose file."""
    scan = SCANS[wildcards.scan]
    files = {"scan": raw(scan["scan"]["file"])}
    if "pose" in scan:
        files["pose"] = raw(scan["pose"]["file"])
    return files


def import_source(wildcards):
    """Driver, driver options and metadata of one scan or capture, as plain (deterministic) values."""
    scan = (
        SCANS[wildcards.scan]
        if "scan" in wildcards.keys()
        else CAPTURES[wildcards.capture]
    )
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
        "sensor": dict(
            instruments.get(scan.get("sensor", "scanner"), {}),
            key=scan.get("sensor", "scanner"),
        ),
    }


def capture_inputs(wildcards):
    return {"scan": raw(CAPTURES[wildcards.capture]["scan"]["file"])}


def photo_inputs(wildcards):
    """The photos of one position and the day's head-angle log."""
    position = POSITIONS[wildcards.position]
    files = {"photos": [raw(f) for f in position["photos"]["files"]]}
    logs = DAYS[position["day"]]["logs"]
    if "head_angles" in logs:
        files["head_angles"] = raw(logs["head_angles"]["file"])
    return files


def log_inputs(wildcards):
    """The raw logs of one day, by log name."""
    return {name: raw(log["file"]) for name, log in DAYS[wildcards.day]["logs"].items()}


def day_positions(day_id):
    day = DAYS[day_id]
    return [s["id"] for s in day["scans"] + day["calibration"] if "photos" in s]


# The camera chain: which stages this site has.
CAMERA = config["camera"]
INTRINSICS_FROM = (
    "chessboard"
    if "intrinsic_photos" in CAMERA
    else "given" if "intrinsics" in CAMERA else None
)
EXTRINSIC_GIVEN = "extrinsic" in CAMERA
CALIBRATION_DAYS = [d for d in DAY_IDS if DAYS[d]["calibration"]]
EXTRINSIC_DAYS = DAY_IDS if EXTRINSIC_GIVEN else CALIBRATION_DAYS
COLOUR_SCAN_IDS = [
    s
    for s in SCAN_IDS
    if INTRINSICS_FROM and "photos" in SCANS[s] and SCANS[s]["day"] in EXTRINSIC_DAYS
]
SINGLE_CALIBRATION = len(CALIBRATION_DAYS) > 1 and not EXTRINSIC_GIVEN
TRUTH = f"{RESULTS}/truth"


def summary_inputs(wildcards):
    """Each stage's own figures, where the stage exists for this site."""
    files = {}
    if INTRINSICS_FROM:
        files["intrinsics"] = f"{RESULTS}/camera/intrinsics.json"
        files["extrinsics"] = expand(
            f"{RESULTS}/camera/extrinsics/{{day}}.json", day=EXTRINSIC_DAYS
        )
    if COLOUR_SCAN_IDS:
        files["colour"] = expand(
            f"{RESULTS}/colour/{{scan}}.json", scan=COLOUR_SCAN_IDS
        )
    if EVALUATE:
        files["evaluation"] = f"{RESULTS}/evaluate/evaluation.json"
    if REGISTER:
        files["icp"] = f"{RESULTS}/registration/icp.json"
        files["graph"] = f"{RESULTS}/registration/graph.json"
        files["global_report"] = f"{RESULTS}/registration/global.json"
        files["global_covariance"] = f"{RESULTS}/poses/global_covariance.json"
    if HAS_FBR:
        files["fbr"] = f"{RESULTS}/registration/fbr.json"
    if HAS_TRACKING:
        files["tracking"] = f"{RESULTS}/tracking/calibration.json"
    files["export"] = f"{RESULTS}/export/export.json"
    if EARLIER:
        files["change"] = f"{RESULTS}/change/change.json"
    return files


def capture_files(days, kind):
    """Imported scans, raw photos or photo summaries of the calibration captures of ``days``."""
    ids = [c for d in days for c in (x["id"] for x in DAYS[d]["calibration"])]
    if kind == "scan":
        return [f"{RESULTS}/import/calibration/{c}.ply" for c in ids]
    if kind == "summary":
        return [f"{RESULTS}/import/photos/{c}.json" for c in ids]
    return [raw(CAPTURES[c]["photos"]["files"][0]) for c in ids]


# The registration chain: which pose sources this site has.
STAGES = config["stages"]
ODOMETRY_DAY_IDS = [d for d in DAY_IDS if "wheels" in DAYS[d]["logs"]]
TRACKING_DAY_IDS = [d for d in DAY_IDS if "tracking" in DAYS[d]["logs"]]
HAS_ODOMETRY = bool(ODOMETRY_DAY_IDS) and "robot" in config
HAS_TRACKING = bool(TRACKING_DAY_IDS)
REGISTER = len(SCAN_IDS) > 1 and STAGES["icp"]["enabled"]
INITIAL_SOURCE = STAGES["icp"]["initial"]
# FBR runs where ICP starts from it and on simulated sites (where it is measured against the truth).
HAS_FBR = REGISTER and (INITIAL_SOURCE == "fbr" or SIMULATED)
POSE_SOURCES = (
    ["prior"]
    + (["odometry"] if HAS_ODOMETRY else [])
    + (["tracking"] if HAS_TRACKING else [])
    + (["fbr"] if HAS_FBR else [])
    + (["icp", "global"] if REGISTER else [])
)
SCAN_FILES = [f"{RESULTS}/import/{s}.ply" for s in SCAN_IDS]
REDUCED_FILES = [f"{RESULTS}/reduced/{s}.npz" for s in SCAN_IDS]


def pose_file(source):
    return f"{RESULTS}/poses/{source}.json"


def odometry_days():
    """The days with wheel logs, as the odometry stage wants them (plain values: exact reruns)."""
    return [
        {
            "id": d,
            "start": DAYS[d].get("start"),
            "scans": [s["id"] for s in DAYS[d]["scans"]],
        }
        for d in ODOMETRY_DAY_IDS
    ]


def icp_inputs(wildcards):
    files = {"scans": SCAN_FILES, "initial": pose_file(INITIAL_SOURCE)}
    files["fallback"] = [pose_file(s) for s in STAGES["icp"]["fallback"]]
    if INITIAL_SOURCE == "fbr":
        files["initial_pairs"] = f"{RESULTS}/registration/fbr.json"
    return files


def pairs_inputs(wildcards):
    auto = STAGES["pairs"]["auto_from"]
    if not auto:
        return {}
    return {"auto_poses": pose_file(auto), "scans": SCAN_FILES}


TRUTH_POSES = (
    f"{TRUTH}/poses.json"
    if SIMULATED
    else (
        raw(config["truth"]["poses"]["file"])
        if "poses" in config.get("truth", {})
        else None
    )
)
TRUTH_DRIVER = (
    "pose-json" if SIMULATED else config.get("truth", {}).get("poses", {}).get("driver")
)
EVALUATE = SIMULATED or TRUTH_POSES is not None
PAIR_SOURCES = (["fbr"] if HAS_FBR else []) + (["icp"] if REGISTER else [])


def evaluate_inputs(wildcards):
    """What the evaluate stage compares with the truth, where this site has it."""
    files = {"truth_poses": TRUTH_POSES} if TRUTH_POSES else {}
    if TRUTH_POSES and REGISTER:
        files |= {
            "poses": [pose_file(s) for s in POSE_SOURCES],
            "pairs": [f"{RESULTS}/registration/{s}.json" for s in PAIR_SOURCES],
            "graph": f"{RESULTS}/registration/graph.json",
            "scans": SCAN_FILES,
        }
        if HAS_ODOMETRY:
            files["odometry_report"] = f"{RESULTS}/registration/odometry.json"
    if SIMULATED:
        files["scenario"] = f"{TRUTH}/scenario.json"
        if HAS_TRACKING:
            files["tracking_calibration"] = f"{RESULTS}/tracking/calibration.json"
            files["truth_tracking"] = f"{TRUTH}/tracking.json"
        if INTRINSICS_FROM:
            files["truth_cameras"] = f"{TRUTH}/cameras.json"
            files["extrinsics"] = expand(
                f"{RESULTS}/camera/extrinsics/{{day}}.json", day=EXTRINSIC_DAYS
            )
            files["intrinsics"] = f"{RESULTS}/camera/intrinsics.json"
            if SINGLE_CALIBRATION:
                files["single_extrinsic"] = [f"{RESULTS}/camera/extrinsics-single.json"]
        if EARLIER and "changes" in config["simulation"]:
            files |= {
                "change_change": f"{RESULTS}/change/change.laz",
                "change_epoch": f"{RESULTS}/epoch/epoch.json",
                "change_truth_epoch": f"{TRUTH}/epoch.json",
                "change_truth_changes": f"{TRUTH}/changes.json",
                "change_earlier_poses": EARLIER_FILES["earlier_poses"],
                "change_earlier_truth_poses": f"{EARLIER_RESULTS}/truth/poses.json",
                "change_poses": pose_file("global"),
            }
        if COLOUR_SCAN_IDS:
            files["truth_colour"] = expand(
                f"{TRUTH}/colour/{{scan}}.npz", scan=COLOUR_SCAN_IDS
            )
            files["colour_choices"] = expand(
                f"{RESULTS}/colour/{{scan}}.npz", scan=COLOUR_SCAN_IDS
            )
    return files


def truth_stems():
    """Scan id -> its raw file's stem (the names a Stanford .conf uses)."""
    return {s: Path(SCANS[s]["scan"]["file"]).stem for s in SCAN_IDS}


# Export: the registered model from the best pose source this site has.
EXPORT = f"{RESULTS}/export"
# The best pose source: global where registered, else the prior (one scan, or given poses).
EXPORT_SOURCE = POSE_SOURCES[-1]
EXPORT_DAYS = sorted({SCANS[s]["day"] for s in COLOUR_SCAN_IDS}, key=DAY_IDS.index)


def export_scan_file(scan_id):
    """The coloured scan where the camera chain coloured it, else the imported one."""
    if scan_id in COLOUR_SCAN_IDS:
        return f"{RESULTS}/colour/{scan_id}.ply"
    return f"{RESULTS}/import/{scan_id}.ply"


def floorplan_inputs(wildcards):
    """The registration graph and the ICP pairs, where the site was registered."""
    if not REGISTER:
        return {}
    return {
        "graph": f"{RESULTS}/registration/graph.json",
        "icp": f"{RESULTS}/registration/icp.json",
    }


def _deposit_raw_names():
    """Every raw file the site config names, relative to its raw folder: what the robot brought home."""
    from scanflow.simulated_layout import raw_files as named_raw_files

    names = set(named_raw_files(config["days"], CAMERA))
    names |= {s["pose"]["file"] for s in SCANS.values() if "pose" in s}
    names |= {CAMERA[k]["file"] for k in ("intrinsics", "extrinsic") if k in CAMERA}
    return sorted(names)


DEPOSIT_RAW_NAMES = _deposit_raw_names()


# Where a run ends: the site's `stop_after` stage (a site that makes sense only that far), else the
# whole workflow through the archive deposit.
STOP_AFTER = config.get("stop_after")


def final_targets():
    if STOP_AFTER == "intrinsics":
        return [f"{RESULTS}/camera/intrinsics.json"]
    imported = (
        SCAN_FILES
        + [f"{RESULTS}/import/calibration/{c}.ply" for c in CAPTURE_IDS]
        + [f"{RESULTS}/import/photos/{p}.json" for p in PHOTO_IDS]
        + [f"{RESULTS}/import/logs/{d}.json" for d in LOG_DAY_IDS]
    )
    if STOP_AFTER == "import":
        return imported
    poses = [pose_file(s) for s in POSE_SOURCES]
    if STOP_AFTER == "registration":
        return poses
    return (
        poses
        + ([f"{RESULTS}/change/change.json"] if EARLIER else [])
        + [
            f"{RESULTS}/report/metrics.json",
            f"{EXPORT}/export.json",
            f"{RESULTS}/report/index.html",
            f"{RESULTS}/deposit",
        ]
    )


# Monitoring: a later campaign names an earlier one (`earlier`), whose results are read, never
# recomputed (its files are inputs that nothing in this run makes; the epoch and change stages rerun
# when their content changes). A campaign that does not exist or has no global poses stops the run here.
EARLIER = config.get("earlier") if REGISTER else None
if EARLIER:
    from scanflow.epoch import earlier_scan_ids
    from scanflow.errors import ScanflowError

    try:
        EARLIER_SCAN_IDS = earlier_scan_ids(
            "results", EARLIER, f"{workflow.basedir}/config/sites"
        )
    except ScanflowError as e:
        sys.exit(f"scanflow: {CONFIG_FILE}: {e.one_line()}")
    EARLIER_RESULTS = f"results/{EARLIER}"
    EARLIER_COVARIANCE = f"{EARLIER_RESULTS}/poses/global_covariance.json"
    # The epoch stage's inputs from the earlier campaign.
    EARLIER_FILES = {
        "earlier_poses": f"{EARLIER_RESULTS}/poses/global.json",
        "earlier_scans": [
            f"{EARLIER_RESULTS}/import/{s}.ply" for s in EARLIER_SCAN_IDS
        ],
    }
    # FBR panoramas, for the coarse step: both campaigns must have them.
    EPOCH_PANORAMAS = STAGES["epoch"]["coarse"] == "fbr"
    if EPOCH_PANORAMAS and not HAS_FBR:
        sys.exit(
            f"scanflow: {CONFIG_FILE}: stages.epoch.coarse: fbr needs this campaign's panoramas, which it "
            "makes only where FBR runs (stages.icp.initial: fbr); set coarse: identity where both campaigns "
            "share a site frame"
        )
    if EPOCH_PANORAMAS and not os.path.isdir(
        f"{EARLIER_RESULTS}/panoramas/{EARLIER_SCAN_IDS[0]}"
    ):
        sys.exit(
            f"scanflow: {CONFIG_FILE}: stages.epoch.coarse: fbr needs the earlier campaign's panoramas, and "
            f"{EARLIER_RESULTS}/panoramas/{EARLIER_SCAN_IDS[0]} is missing (its FBR did not run); set "
            "coarse: identity where both campaigns share a site frame"
        )
    if EPOCH_PANORAMAS:
        EARLIER_FILES["earlier_panoramas"] = [
            f"{EARLIER_RESULTS}/panoramas/{s}" for s in EARLIER_SCAN_IDS
        ]


# The report's pictures of a later campaign (none for other sites).
CHANGE_FIGURES = (
    [f"{RESULTS}/epoch/stable.png", f"{RESULTS}/change/change_map.png"]
    if EARLIER
    else []
)


# What the deposit holds of a later campaign's comparison (deposit's data/change/).
CHANGE_DEPOSIT = (
    [
        f"{RESULTS}/change/{name}"
        for name in ("change.json", "change.laz", "change_map.png")
    ]
    + [f"{RESULTS}/epoch/{name}" for name in ("epoch.json", "stable.png")]
    if EARLIER
    else []
)


def epoch_inputs(wildcards):
    files = EARLIER_FILES | {"scans": SCAN_FILES, "poses": pose_file("global")}
    if EPOCH_PANORAMAS:
        files["panoramas"] = expand(f"{RESULTS}/panoramas/{{scan}}", scan=SCAN_IDS)
    return files
