"""import_logs: one day's sensor logs (wheels, IMU, scan stops, head angles, tracking, markers),
read by their drivers, cross-checked against the day's scans, summarised and kept as canonical logs.

The raw logs are already in scanflow's own CSV formats (docs/formats.md); once they pass their
drivers, they are copied to ``import/logs/<day>/`` unchanged, so later stages read imported data only.
"""

import argparse
import logging
import shutil

import numpy as np

from drivers import head_angles, imu, scan_stops, tracking_log, wheels
from scanflow.errors import DriverError
from scanflow.files import atomic_path, sha256, write_json
from scanflow.stage import main

LOG_NAMES = ("wheels", "imu", "stops", "head_angles", "tracking", "markers")


def _span(t) -> dict:
    return {"rows": int(len(t)), "t_first_s": float(t[0]) if len(t) else None, "t_last_s": float(t[-1]) if len(t) else None}


def summarise_log(name: str, path: str, scan_ids: list[str], position_ids: list[str]) -> dict:
    """Read one log with its driver and return its figures; cross-checks name the file."""
    if name == "wheels":
        d = wheels.read(path)
        return _span(d["t_s"]) | {"left_ticks": int(d["left_ticks"][-1] - d["left_ticks"][0]), "right_ticks": int(d["right_ticks"][-1] - d["right_ticks"][0])}
    if name == "imu":
        d = imu.read(path)
        return _span(d["t_s"]) | {"mean_yaw_rate_rad_s": float(np.mean(d["yaw_rate_rad_s"]))}
    if name == "stops":
        stops = scan_stops.read(path)
        missing = [s for s in scan_ids if s not in stops]
        if missing:
            raise DriverError(path, None, f"no stop logged for scans {missing} of this day")
        return {"rows": len(stops), "scans": {s: list(map(float, stops[s])) for s in scan_ids}}
    if name == "head_angles":
        angles = head_angles.read(path)
        missing = [p for p in position_ids if p not in angles]
        if missing:
            raise DriverError(path, None, f"no head angles for positions {missing} of this day")
        return {"rows": int(sum(len(v) for v in angles.values())), "positions": sorted(angles)}
    if name == "tracking":
        d = tracking_log.read(path)
        return _span(d["t_s"])
    if name == "markers":
        markers = tracking_log.read_markers(path)
        return {"rows": len(markers), "ids": sorted(markers)}
    raise ValueError(name)


def import_logs(logs: dict[str, str], names: dict[str, str], day: str, scan_ids: list[str], position_ids: list[str], out_dir: str, out_summary: str) -> None:
    """``logs``: log name -> raw file; ``names``: log name -> file name relative to raw_dir."""
    log = logging.getLogger("scanflow.import_logs")
    summary = {"day": day, "logs": {}}
    for name in LOG_NAMES:
        if name not in logs:
            continue
        figures = summarise_log(name, logs[name], scan_ids, position_ids)
        summary["logs"][name] = figures | {"file": names[name], "sha256": sha256(logs[name])}
        log.info("%s: %s log, %d rows", day, name, figures["rows"])
    for name, path in logs.items():
        with atomic_path(f"{out_dir}/{name}.csv") as tmp:
            shutil.copyfile(path, tmp)
    write_json(out_summary, summary)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/import_logs.py", description=__doc__.splitlines()[0])
    for name in LOG_NAMES:
        p.add_argument(f"--{name.replace('_', '-')}", help=f"the day's {name} log")
    p.add_argument("--day", required=True)
    p.add_argument("--scan-ids", nargs="+", required=True, help="the day's scans (each needs a stop)")
    p.add_argument("--position-ids", nargs="*", default=[], help="scans and captures that have photos")
    p.add_argument("--out-dir", required=True, help="folder of the canonical logs")
    p.add_argument("--out-summary", required=True)
    return p


def _from_cli(kwargs: dict) -> dict:
    logs = {n: kwargs.pop(n) for n in LOG_NAMES if kwargs.get(n)}
    for n in LOG_NAMES:
        kwargs.pop(n, None)
    return dict(kwargs, logs=logs, names={n: p.split("/")[-1] for n, p in logs.items()})


def _from_snakemake(smk) -> dict:
    logs = {n: smk.input[n] for n in LOG_NAMES if n in smk.input.keys()}
    return dict(
        logs=logs,
        names=dict(smk.params.names),
        day=smk.params.day,
        scan_ids=list(smk.params.scan_ids),
        position_ids=list(smk.params.position_ids),
        out_dir=smk.output.logs,
        out_summary=smk.output.summary,
    )


if __name__ == "__main__":
    main("import_logs", import_logs, build_parser, _from_cli, _from_snakemake, ("out_dir", "out_summary"), globals().get("snakemake"))
