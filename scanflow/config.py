"""The site config: validated against config/schema/site.schema.yaml before any job runs.

Every problem is reported as one line: ``<config file>: <key path>: <what was expected>``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import yaml

from scanflow.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
SCHEMA = REPO / "config" / "schema" / "site.schema.yaml"
SIMULATION_SCHEMA = REPO / "config" / "schema" / "simulation.schema.yaml"
DATA_PREFIX = "$SCANFLOW_DATA"
ASCII_ONLY = ("columns", "delimiter", "skip_lines", "scale")
MULTI_SCAN_DRIVERS = ("e57", "ptx")
# The schema's id pattern over the whole string (jsonschema's "$" lets a trailing newline through).
ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*")
# Snakemake puts a local image's path into the job's shell command unquoted: shell-safe characters only.
IMAGE = re.compile(r"docker://[A-Za-z0-9._/:@+-]+|[A-Za-z0-9._/+-]+\.sif")
MAX_VALUES = 200_000  # values in a site file once YAML aliases are expanded (the largest real site: ~1000)


def data_root() -> Path:
    """Where the shared real data sets are: ``$SCANFLOW_DATA``, default ../shared/data beside the checkout."""
    return Path(os.environ.get("SCANFLOW_DATA") or REPO.parent / "shared" / "data").resolve()


def load_site(path: str | Path) -> dict:
    """Read and validate a site file (YAML, loaded safely); return the config with defaults filled in."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ConfigError(path, None, "site config not found") from None
    except UnicodeDecodeError as e:
        raise ConfigError(path, f"byte {e.start}", "not a YAML text file (invalid UTF-8)") from None
    except OSError as e:  # a folder, no permission
        raise ConfigError(path, None, f"cannot read the site config: {e.strerror or e}") from None
    try:
        config = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1} column {mark.column + 1}" if mark else None
        if where is None and isinstance(getattr(e, "position", None), int):  # yaml.reader.ReaderError
            where = f"character {e.position}"
        raise ConfigError(path, where, f"not valid YAML: {getattr(e, 'problem', e)}") from None
    except RecursionError:
        raise ConfigError(path, None, "not valid YAML: nested too deeply") from None
    return validate_site(config, path)


def _check_structure(data, path: Path) -> None:
    """Refuse what the schema validator cannot walk safely: non-string keys (key paths would lie), an
    alias that contains itself (recursion) and alias bombs (a few lines that expand to billions of values)."""
    count, stack = 0, [(data, [], ())]
    while stack:
        value, where, ancestors = stack.pop()
        count += 1
        if count > MAX_VALUES:
            raise ConfigError(path, key_path(where), f"more than {MAX_VALUES} values once YAML aliases are expanded "
                              "(an alias bomb?)")
        if not isinstance(value, (dict, list)):
            continue
        if id(value) in ancestors:
            raise ConfigError(path, key_path(where), "a YAML alias refers to a value that contains it (recursive)")
        ancestors = ancestors + (id(value),)
        if isinstance(value, dict):
            for key, item in value.items():
                if not isinstance(key, str):
                    raise ConfigError(path, key_path(where + [str(key)]), f"key {key!r} is not a string (quote it)")
                stack.append((item, where + [key], ancestors))
        else:
            stack.extend((item, where + [k], ancestors) for k, item in enumerate(value))


def validate_site(config, path: str | Path) -> dict:
    """Validate ``config`` (read from ``path``) in place: schema with defaults, then cross-field checks."""
    path = Path(path)
    if not isinstance(config, dict) or not config:
        raise ConfigError(path, None, "expected a mapping of site settings (site, raw_dir, days, stages)")
    _check_structure(config, path)
    if "simulation" in config:
        _derive_simulated_days(config, path)
    _schema_check(config, SCHEMA, path, prefix=[])
    _fill_stage_defaults(config, path)
    _check_site_id(config, path)
    _check_ids(config, path)
    _check_day_ids(config, path)
    _check_sources(config, path)
    _check_container_image(config, path)
    _check_stop_after(config, path)
    _resolve_earlier(config, path)
    return config


def _resolve_earlier(config: dict, path: Path) -> None:
    """``earlier`` names the earlier campaign by its site id or by its site file (relative to this one's
    folder); a site file is read for its id, which names results/<id>/ (read, never recomputed)."""
    value = config.get("earlier")
    if value is None:
        return
    if value.endswith((".yaml", ".yml")):
        file = Path(value) if Path(value).is_absolute() else path.parent / value
        try:
            other = yaml.safe_load(file.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(path, "earlier", f"the earlier campaign's site file {file} was not found") from None
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
            raise ConfigError(path, "earlier", f"cannot read the earlier campaign's site file {file}: {e}") from None
        site_id = other.get("site", {}).get("id") if isinstance(other, dict) and isinstance(other.get("site"), dict) else None
        if not isinstance(site_id, str):
            raise ConfigError(path, "earlier", f"the earlier campaign's site file {file} has no site.id")
        _check_id(site_id, file, "site.id")
        config["earlier"] = site_id
    if config["earlier"] == config["site"]["id"]:
        raise ConfigError(path, "earlier", f"names this campaign itself ({config['site']['id']!r}): give an earlier one")


# Which calibration drivers read what (drivers/camera_calib.py, drivers/pjlab_calib.py; docs/formats.md).
INTRINSIC_CALIBRATION_DRIVERS = ("pjlab-intrinsic", "opencv-yaml", "ros-camera-info", "colmap-cameras", "kitti-calib")
EXTRINSIC_CALIBRATION_DRIVERS = ("pjlab-extrinsic", "kitti-calib", "matrix-T_camera_scan", "matrix-T_scan_camera")


def _check_stop_after(config: dict, path: Path) -> None:
    """A site whose run cannot reach the deposit must say where it ends (schema: ``stop_after``)."""
    stop = config.get("stop_after")
    if not scans(config) and stop != "intrinsics":
        raise ConfigError(path, "days", "the site has no scans: a camera-only site ends with `stop_after: intrinsics`"
                          if stop is None else f"the site has no scans, so it cannot stop after {stop}")  # fmt: skip
    if stop == "intrinsics" and "intrinsic_photos" not in (config.get("camera") or {}):
        raise ConfigError(path, "stop_after", "`intrinsics` needs camera.intrinsic_photos (the chessboard photos)")


def _check_container_image(config: dict, path: Path) -> None:
    """A local stage image must exist (a registry image is checked when apptainer pulls it)."""
    image = config["container_image"]
    if not IMAGE.fullmatch(image):
        raise ConfigError(path, "container_image", "expected docker://<image> or a .sif file named with letters, "
                          f"digits and . _ / : @ + - only (it reaches a shell command); got {_short(image)}")
    if not image.startswith("docker://") and not (REPO / image).is_file():
        raise ConfigError(path, "container_image", f"image file {image} not found (build it: docs/containers.md)")


def _schema_check(data, schema: Path, path: Path, prefix: list) -> None:
    """snakemake.utils.validate with defaults; its error becomes one ConfigError line."""
    from snakemake.exceptions import WorkflowError
    from snakemake.utils import validate

    try:
        validate(data, str(schema), set_default=True)
    except WorkflowError as e:
        error = e.__context__  # snakemake raises inside its handler of the jsonschema ValidationError
        if not hasattr(error, "absolute_path"):
            raise ConfigError(path, None, str(e)) from None
        where, what = describe(error)
        if prefix:  # describe() named the path inside the block: put the block's key in front
            where = key_path(prefix) + ("" if where == "(top level)" else ("" if where.startswith("[") else ".") + where)
        raise ConfigError(path, where, what) from None


def _fill_stage_defaults(config: dict, path: Path) -> None:
    """Stage sections kept in their own schema files ($ref) get their defaults filled from those files
    (the validator does not set defaults through a $ref)."""
    properties = yaml.safe_load(SCHEMA.read_text())["properties"]["stages"]["properties"]
    for name, spec in properties.items():
        if "$ref" in spec:
            _schema_check(config["stages"].setdefault(name, {}), SCHEMA.parent / spec["$ref"], path, prefix=["stages", name])


def stage_section(name: str, values: dict | None, source: str | Path = "params") -> dict:
    """One stage section (its own schema file) validated and with its defaults: a stage script run from
    the command line gets the values a site file would give it."""
    data = dict(values or {})
    _schema_check(data, SCHEMA.parent / f"{name}.schema.yaml", Path(source), prefix=["stages", name])
    return data


def _derive_simulated_days(config: dict, path: Path) -> None:
    """A simulated site's days come from its simulation block (scanflow/simulated_layout.py)."""
    from scanflow.simulated_layout import derive_camera, derive_days, derive_robot

    for key in ("days", "camera", "robot"):
        if key in config:
            raise ConfigError(path, key, f"a simulated site derives its {key} from `simulation`; remove `{key}`")
    if not isinstance(config["simulation"], dict):
        raise ConfigError(path, "simulation", f"expected an object, got {_json_type(config['simulation'])}")
    _schema_check(config["simulation"], SIMULATION_SCHEMA, path, prefix=["simulation"])
    config["days"] = derive_days(config["simulation"])
    config["camera"] = derive_camera(config["simulation"])
    config["robot"] = derive_robot(config["simulation"])


def is_simulated(config: dict) -> bool:
    return "simulation" in config


def key_path(parts) -> str:
    """``days[0].scans[1].scan`` from a jsonschema path."""
    out = ""
    parts = list(parts)
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


def describe(error) -> tuple[str, str]:
    """Key path and an expectation in words for a jsonschema ValidationError."""
    parts = list(error.absolute_path)
    kind, schema, value = error.validator, error.schema, error.instance
    if kind == "additionalProperties":
        allowed = sorted(schema.get("properties", {}))
        extra = sorted(set(value) - set(allowed), key=str)
        return key_path(parts + [extra[0]]), f"unknown key {extra[0]!r}; expected one of: {', '.join(allowed)}"
    if kind == "required":
        missing = [k for k in error.validator_value if k not in value][0]
        return key_path(parts + [missing]), "missing required key"
    if kind == "type":
        want = error.validator_value
        want = " or ".join(want) if isinstance(want, list) else want
        return key_path(parts), f"expected {_article(want)}, got {_json_type(value)} {_short(value)}"
    if kind == "enum":
        return key_path(parts), f"expected one of {', '.join(map(str, error.validator_value))}; got {_short(value)}"
    if kind == "oneOf":
        options = [" with ".join(o["required"]) for o in error.validator_value if "required" in o]
        return key_path(parts), f"expected exactly one of: {'; '.join(options) or error.message}"
    return key_path(parts), error.message


def _article(word: str) -> str:
    return ("an " if word[:1] in "aeiou" else "a ") + word


def _json_type(value) -> str:
    return {bool: "boolean", int: "integer", float: "number", str: "string", list: "array", dict: "object"}.get(
        type(value), "null" if value is None else type(value).__name__
    )


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _check_site_id(config: dict, path: Path) -> None:
    site_id = config["site"]["id"]
    _check_id(site_id, path, "site.id")
    if path.name.endswith(".yaml") and path.stem != site_id:
        raise ConfigError(path, "site.id", f"must equal the file name {path.stem!r} (results/<site>/ is named by it); got {site_id!r}")


def _check_ids(config: dict, path: Path) -> None:
    seen_days, seen_scans = set(), {}
    for d, day in enumerate(config["days"]):
        _check_id(day["id"], path, f"days[{d}].id")
        if day["id"] in seen_days:
            raise ConfigError(path, f"days[{d}].id", f"duplicate day id {day['id']!r}")
        seen_days.add(day["id"])
        for s, scan in enumerate(day["scans"]):
            where = f"days[{d}].scans[{s}].id"
            _check_id(scan["id"], path, where)
            if scan["id"] in seen_scans:
                raise ConfigError(path, where, f"duplicate scan id {scan['id']!r} (also at {seen_scans[scan['id']]})")
            seen_scans[scan["id"]] = where
            sensor = scan["sensor"]
            instruments = config["site"]["instruments"]
            if instruments and sensor not in instruments:
                raise ConfigError(
                    path, f"days[{d}].scans[{s}].sensor", f"expected a key of site.instruments ({', '.join(instruments)}); got {sensor!r}"
                )


def _check_id(value: str, path: Path, where: str) -> None:
    """Ids name files and folders: letters, digits, '_' and '-' only (the schema's pattern, whole string)."""
    if not ID.fullmatch(value):
        raise ConfigError(path, where, f"expected letters, digits, '_' and '-' (first a letter or digit); "
                          f"got {_short(value)}")


def _check_day_ids(config: dict, path: Path) -> None:
    """Calibration capture ids share the namespace of scan ids (both name per-scan files)."""
    scan_ids = {scan["id"] for day in config["days"] for scan in day["scans"]}
    seen = set()
    for d, day in enumerate(config["days"]):
        for c, capture in enumerate(day["calibration"]):
            _check_id(capture["id"], path, f"days[{d}].calibration[{c}].id")
            if capture["id"] in scan_ids or capture["id"] in seen:
                raise ConfigError(path, f"days[{d}].calibration[{c}].id", f"duplicate id {capture['id']!r} (scan and capture ids must differ)")
            seen.add(capture["id"])


def captures(config: dict) -> list[dict]:
    """Every calibration capture, each with its day id under ``day``."""
    return [dict(c, day=day["id"]) for day in config["days"] for c in day["calibration"]]


def raw_dir(config: dict) -> Path:
    """The site's raw folder, with ``$SCANFLOW_DATA`` expanded and relative paths taken from the repository."""
    text = config["raw_dir"]
    if text == DATA_PREFIX or text.startswith(DATA_PREFIX + "/"):
        return (data_root() / text[len(DATA_PREFIX) :].lstrip("/")).resolve()
    folder = Path(text)
    return (folder if folder.is_absolute() else REPO / folder).resolve()


def raw_file(config: dict, relative: str, *, path: Path, where: str, must_exist: bool = True) -> Path:
    """A raw file below raw_dir; refuses names that leave it (absolute, ``..``, links out)."""
    root = raw_dir(config)
    if Path(relative).is_absolute() or ".." in Path(relative).parts:
        raise ConfigError(path, where, f"expected a path relative to raw_dir without '..'; got {relative!r}")
    if "\x00" in relative:
        raise ConfigError(path, where, f"a file name cannot hold a NUL byte; got {relative!r}")
    try:
        full = (root / relative).resolve()
        if not full.is_relative_to(root):
            raise ConfigError(path, where, f"{relative!r} resolves outside raw_dir ({root})")
        if must_exist and not full.is_file():
            raise ConfigError(path, where, f"raw file not found: {root / relative}")
    except (OSError, RuntimeError) as e:  # a name too long, a loop of symbolic links
        why = getattr(e, "strerror", None) or e
        raise ConfigError(path, where, f"cannot resolve {_short(relative)} below raw_dir: {why}") from None
    return full


def _check_sources(config: dict, path: Path) -> None:
    simulated = is_simulated(config)
    if "\x00" in config["raw_dir"]:
        raise ConfigError(path, "raw_dir", f"a folder name cannot hold a NUL byte; got {_short(config['raw_dir'])}")
    try:
        root = raw_dir(config)
        found = root.is_dir()
    except (OSError, RuntimeError) as e:  # a name too long, a loop of symbolic links
        why = getattr(e, "strerror", None) or e
        raise ConfigError(path, "raw_dir", f"cannot resolve {_short(config['raw_dir'])}: {why}") from None
    if simulated:
        want = f"results/{config['site']['id']}/raw"
        if config["raw_dir"].rstrip("/") != want:
            raise ConfigError(path, "raw_dir", f"a simulated site writes its raw files to {want}; got {config['raw_dir']!r}")
    elif not found:
        hint = f" (SCANFLOW_DATA is {data_root()})" if config["raw_dir"].startswith(DATA_PREFIX) else ""
        raise ConfigError(path, "raw_dir", f"raw folder not found: {root}{hint}")

    def check(relative: str, where: str) -> None:
        # A simulated site's files appear when its `simulate` rule runs; their names are still checked.
        raw_file(config, relative, path=path, where=where, must_exist=not simulated)

    if "poses" in config.get("truth", {}):
        check(config["truth"]["poses"]["file"], "truth.poses.file")
    camera = config["camera"]
    for k, photo in enumerate(camera.get("intrinsic_photos", {}).get("files", [])):
        check(photo, f"camera.intrinsic_photos.files[{k}]")
    for key, drivers in (("intrinsics", INTRINSIC_CALIBRATION_DRIVERS), ("extrinsic", EXTRINSIC_CALIBRATION_DRIVERS)):
        if key in camera:
            check(camera[key]["file"], f"camera.{key}.file")
            if camera[key]["driver"] not in drivers:
                raise ConfigError(path, f"camera.{key}.driver", f"{camera[key]['driver']!r} reads no {key}: "
                                  f"expected one of {', '.join(drivers)}")  # fmt: skip
    if "intrinsic_photos" in camera and "board" not in camera:
        raise ConfigError(path, "camera.board", "intrinsic photos need the board (cols, rows, square_m)")
    if not config["days"] and "intrinsic_photos" not in camera:
        raise ConfigError(path, "days", "expected at least one day (only a camera-calibration site may have none)")
    for d, day in enumerate(config["days"]):
        for s, scan in enumerate(day["scans"]):
            base = f"days[{d}].scans[{s}]"
            _check_scan_source(scan["scan"], path, f"{base}.scan", check)
            for k, photo in enumerate(scan.get("photos", {}).get("files", [])):
                check(photo, f"{base}.photos.files[{k}]")
            if "pose" in scan:
                check(scan["pose"]["file"], f"{base}.pose.file")
            if "prior" in scan:
                _check_prior(scan["prior"], path, f"{base}.prior")
        for name, log in day["logs"].items():
            check(log["file"], f"days[{d}].logs.{name}.file")
            if LOG_DRIVERS[name] != log["driver"]:
                raise ConfigError(path, f"days[{d}].logs.{name}.driver", f"expected {LOG_DRIVERS[name]!r} for the {name} log; got {log['driver']!r}")
        for c, capture in enumerate(day["calibration"]):
            base = f"days[{d}].calibration[{c}]"
            _check_scan_source(capture["scan"], path, f"{base}.scan", check)
            for k, photo in enumerate(capture.get("photos", {}).get("files", [])):
                check(photo, f"{base}.photos.files[{k}]")


LOG_DRIVERS = {"wheels": "wheels", "imu": "imu", "stops": "scan-stops", "head_angles": "head-angles", "tracking": "tracking", "markers": "markers"}


def _check_scan_source(source: dict, path: Path, base: str, check) -> None:
    check(source["file"], f"{base}.file")
    for key in ASCII_ONLY:
        if key in source and source["driver"] != "ascii":
            raise ConfigError(path, f"{base}.{key}", f"applies to the ascii driver only, not {source['driver']!r}")
    if "index" in source and source["driver"] not in MULTI_SCAN_DRIVERS:
        raise ConfigError(path, f"{base}.index", f"applies to multi-scan files (e57, ptx) only, not {source['driver']!r}")


def _check_prior(prior: dict, path: Path, where: str) -> None:
    from scanflow import se3

    if "matrix" in prior and not se3.is_rigid(prior["matrix"], tol=1e-5):
        raise ConfigError(path, f"{where}.matrix", "expected a rigid 4x4 transform (proper rotation, last row 0 0 0 1)")
    if "axis" in prior and not any(prior["axis"]):
        raise ConfigError(path, f"{where}.axis", "expected a non-zero rotation axis")


def prior_matrix(prior: dict):
    """The 4x4 T_site_scan of a config-given prior."""
    import numpy as np

    from scanflow import se3

    if "matrix" in prior:
        return np.asarray(prior["matrix"], dtype=float)
    return se3.from_axis_angle(prior["axis"], np.radians(prior["angle_deg"]), prior.get("translation_m", (0, 0, 0)))


def scans(config: dict) -> list[dict]:
    """Every survey scan in acquisition order, each with its day id under ``day``."""
    return [dict(scan, day=day["id"]) for day in config["days"] for scan in day["scans"]]


def main(argv: list[str] | None = None) -> int:
    """``python -m scanflow.config SITE.yaml...``: check site files with scanflow's loader (safe YAML,
    schema, ids, paths) before Snakemake reads them. ``make run`` does this first: Snakemake renders a
    config file holding ``__use_yte__: true`` as a YTE template, whose Python expressions would run
    before the workflow's own check (docs/reliability.md, Safety)."""
    import sys

    paths = sys.argv[1:] if argv is None else argv
    if not paths:
        print("usage: python -m scanflow.config SITE.yaml...", file=sys.stderr)
        return 2
    failed = 0
    for path in paths:
        try:
            load_site(path)
        except ConfigError as e:
            print(f"scanflow: {e.one_line()}", file=sys.stderr)
            failed += 1
    return 2 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
