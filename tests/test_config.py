"""Site config validation: every site in config/sites is valid; every mistake is one clear line."""

import shutil
from pathlib import Path

import pytest
import yaml

from scanflow import config as site_config
from scanflow.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
SITES = sorted((REPO / "config" / "sites").glob("*.yaml"))


def needs_data(cfg: dict):
    if cfg["raw_dir"].startswith("$SCANFLOW_DATA") and not site_config.raw_dir(cfg).is_dir():
        pytest.skip(f"real data for {cfg['site']['id']} not found at {site_config.raw_dir(cfg)} (set SCANFLOW_DATA)")


@pytest.mark.parametrize("path", SITES, ids=[p.stem for p in SITES])
def test_every_site_validates_and_gets_defaults(path):
    needs_data(yaml.safe_load(path.read_text()))
    cfg = site_config.load_site(path)
    assert cfg["site"]["id"] == path.stem
    assert cfg["stages"]["import"]["range_histogram_bins"] == 32
    assert all(scan["sensor"] for scan in site_config.scans(cfg))


def write_variant(tmp_path, mutate, name="3dtk-dat"):
    cfg = yaml.safe_load((REPO / "config" / "sites" / f"{name}.yaml").read_text())
    needs_data(cfg)
    mutate(cfg)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def error_of(path) -> str:
    with pytest.raises(ConfigError) as err:
        site_config.load_site(path)
    message = str(err.value)
    assert "\n" not in message and message.startswith(str(path))
    return message


def test_unknown_key_is_named_with_its_path(tmp_path):
    def mutate(cfg):
        cfg["days"][0]["scans"][1]["scna"] = {"file": "scan001.3d"}

    msg = error_of(write_variant(tmp_path, mutate))
    assert "days[0].scans[1].scna: unknown key 'scna'; expected one of:" in msg and "scan" in msg


def test_unknown_top_level_and_stage_keys(tmp_path):
    msg = error_of(write_variant(tmp_path, lambda c: c.update(stage={})))
    assert ": stage: unknown key" in msg
    msg = error_of(write_variant(tmp_path, lambda c: c.update(stages={"import": {"bins": 3}})))
    assert "stages.import.bins: unknown key" in msg


def test_number_where_a_list_is_expected(tmp_path):
    msg = error_of(write_variant(tmp_path, lambda c: c.update(days=3)))
    assert msg.endswith("days: expected an array, got integer 3")


def test_wrong_type_and_enum(tmp_path):
    msg = error_of(write_variant(tmp_path, lambda c: c.update(stages={"import": {"range_histogram_bins": "many"}})))
    assert "stages.import.range_histogram_bins: expected an integer, got string 'many'" in msg

    def bad_driver(cfg):
        cfg["days"][0]["scans"][0]["scan"]["driver"] = "3dtk-uoss"

    assert "days[0].scans[0].scan.driver: expected one of 3dtk-uos" in error_of(write_variant(tmp_path, bad_driver))


def test_missing_required_key(tmp_path):
    msg = error_of(write_variant(tmp_path, lambda c: c["days"][0]["scans"][2].pop("scan")))
    assert msg.endswith("days[0].scans[2].scan: missing required key")


def test_missing_raw_file(tmp_path):
    def mutate(cfg):
        cfg["days"][0]["scans"][2]["pose"]["file"] = "scan009.pose"

    msg = error_of(write_variant(tmp_path, mutate))
    assert "days[0].scans[2].pose.file: raw file not found:" in msg and "scan009.pose" in msg


def test_paths_cannot_leave_raw_dir(tmp_path):
    def mutate(cfg):
        cfg["days"][0]["scans"][0]["scan"]["file"] = "../3dtk_dat/scan000.3d"

    assert "without '..'" in error_of(write_variant(tmp_path, mutate))

    def absolute(cfg):
        cfg["days"][0]["scans"][0]["scan"]["file"] = "/etc/passwd"

    assert "days[0].scans[0].scan.file" in error_of(write_variant(tmp_path, absolute))


def test_link_out_of_raw_dir_is_refused(tmp_path, shared_data):
    raw = tmp_path / "raw"
    raw.mkdir()
    shutil.copy(shared_data("3dtk_dat") / "scan000.3d", raw / "scan000.3d")
    (raw / "outside.3d").symlink_to(shared_data("3dtk_dat") / "scan001.3d")

    def mutate(cfg):
        cfg["raw_dir"] = str(raw)
        cfg["days"][0]["scans"] = [
            {"id": "a", "scan": {"file": "scan000.3d", "driver": "3dtk-uos"}},
            {"id": "b", "scan": {"file": "outside.3d", "driver": "3dtk-uos"}},
        ]

    assert "resolves outside raw_dir" in error_of(write_variant(tmp_path, mutate))


def test_site_id_must_match_file_name(tmp_path):
    msg = error_of(write_variant(tmp_path, lambda c: c["site"].update(id="other")))
    assert "site.id: must equal the file name '3dtk-dat'" in msg


def test_duplicate_scan_ids(tmp_path):
    def mutate(cfg):
        cfg["days"].append({"id": "day2", "scans": [dict(cfg["days"][0]["scans"][0])]})

    assert "days[1].scans[0].id: duplicate scan id 'scan000' (also at days[0].scans[0].id)" in error_of(
        write_variant(tmp_path, mutate)
    )


def test_driver_specific_options(tmp_path):
    def mutate(cfg):
        cfg["days"][0]["scans"][0]["scan"]["skip_lines"] = 2

    assert "days[0].scans[0].scan.skip_lines: applies to the ascii driver only" in error_of(write_variant(tmp_path, mutate))

    def index(cfg):
        cfg["days"][0]["scans"][0]["scan"]["index"] = 1

    assert "scan.index: applies to multi-scan files" in error_of(write_variant(tmp_path, index))


def test_prior_forms(tmp_path):
    def both(cfg):
        cfg["days"][0]["scans"][0]["prior"] = {"axis": [0, 0, 1], "angle_deg": 3, "matrix": [[1, 0, 0, 0]] * 4}

    assert "days[0].scans[0].prior: expected exactly one of: matrix; axis with angle_deg" in error_of(
        write_variant(tmp_path, both)
    )

    def reflection(cfg):
        cfg["days"][0]["scans"][0]["prior"] = {"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]]}

    assert "prior.matrix: expected a rigid 4x4 transform" in error_of(write_variant(tmp_path, reflection))


def test_yaml_syntax_error_names_line(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("site:\n  id: broken\n  name: [unclosed\nraw_dir: x\n")
    msg = error_of(path)
    assert "line " in msg and "not valid YAML" in msg


def test_yaml_is_loaded_safely(tmp_path):
    path = tmp_path / "evil.yaml"
    path.write_text("site: !!python/object/apply:os.system ['echo pwned']\n")
    assert "not valid YAML" in error_of(path)


def test_a_site_without_scans_must_say_where_it_stops(tmp_path):
    """opencv-chessboard has no scans: without `stop_after: intrinsics` the run could only fail later."""
    msg = error_of(write_variant(tmp_path, lambda c: c.pop("stop_after"), name="opencv-chessboard"))
    assert msg.endswith("days: the site has no scans: a camera-only site ends with `stop_after: intrinsics`")
    msg = error_of(write_variant(tmp_path, lambda c: c.update(stop_after="registration"), name="opencv-chessboard"))
    assert msg.endswith("days: the site has no scans, so it cannot stop after registration")
    msg = error_of(write_variant(tmp_path, lambda c: c.update(stop_after="intrinsic"), name="opencv-chessboard"))
    assert "stop_after: expected one of import" in msg
    # intrinsics need the chessboard photos
    msg = error_of(write_variant(tmp_path, lambda c: c.update(stop_after="intrinsics")))
    assert msg.endswith("stop_after: `intrinsics` needs camera.intrinsic_photos (the chessboard photos)")
    assert site_config.load_site(write_variant(tmp_path, lambda c: c.update(stop_after="import")))["stop_after"] == "import"


def _later(tmp_path: Path, earlier) -> Path:
    cfg = yaml.safe_load((REPO / "config" / "sites" / "demo-later.yaml").read_text())
    cfg["earlier"] = earlier
    path = tmp_path / "demo-later.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def test_earlier_campaign_by_id_or_by_site_file(tmp_path):
    assert site_config.load_site(_later(tmp_path, "demo"))["earlier"] == "demo"
    other = tmp_path / "sites" / "villa-2026.yaml"
    other.parent.mkdir()
    other.write_text("site: {id: villa-2026, name: Villa}\n")
    assert site_config.load_site(_later(tmp_path, "sites/villa-2026.yaml"))["earlier"] == "villa-2026"
    assert site_config.load_site(_later(tmp_path, str(other)))["earlier"] == "villa-2026"


@pytest.mark.parametrize("earlier, text", [
    ("gone/old.yaml", "the earlier campaign's site file .*gone/old.yaml was not found"),
    ("demo-later", "names this campaign itself"),
    ("no such id!", "earlier"),
])  # fmt: skip
def test_bad_earlier_campaign_is_named(tmp_path, earlier, text):
    with pytest.raises(ConfigError, match=text):
        site_config.load_site(_later(tmp_path, earlier))
    (tmp_path / "bad.yaml").write_text("site: [1, 2]\n")
    with pytest.raises(ConfigError, match="has no site.id"):
        site_config.load_site(_later(tmp_path, "bad.yaml"))
