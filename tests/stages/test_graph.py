"""The graph stage: which pairs the global optimisation runs on (stages/graph.py)."""

import importlib.util
import json
from pathlib import Path

import numpy as np

from scanflow import se3

REPO = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("graph_stage", REPO / "stages" / "graph.py")
graph_stage = importlib.util.module_from_spec(spec)
spec.loader.exec_module(graph_stage)


def test_a_registered_pair_between_scans_icp_could_not_place_is_kept_out_with_why(tmp_path):
    """white-hall's case: s2-s3 registered, but s1-s2 failed, so no chain from the reference reaches s2
    and s3 and ICP gave them no pose. Their edge would ask the global optimisation for poses it has not."""
    ids = ["s0", "s1", "s2", "s3"]
    (tmp_path / "icp_poses.json").write_text(json.dumps({s: se3.to_rows(se3.make(np.eye(3), [k, 0, 0]))
                                                         for k, s in enumerate(ids[:2])}))  # fmt: skip
    pairs = [{"pair": ["s0", "s1"], "kind": "sequential", "status": "registered", "overlap": 0.9},
             {"pair": ["s1", "s2"], "kind": "sequential", "status": "failed", "overlap": 0.4, "reason": "rms too high"},
             {"pair": ["s2", "s3"], "kind": "sequential", "status": "registered", "overlap": 0.8}]  # fmt: skip
    (tmp_path / "icp.json").write_text(json.dumps({"pairs": pairs}))
    out = tmp_path / "graph.json"
    graph_stage.graph([str(tmp_path / f"{s}.npz") for s in ids], ids, str(tmp_path / "icp_poses.json"),
                      str(tmp_path / "icp.json"), {"loops": False}, [], str(out))  # fmt: skip
    result = json.loads(out.read_text())
    assert [e["pair"] for e in result["edges"]] == [["s0", "s1"]] and result["scans"] == ["s0", "s1"]
    assert result["failed"][0] == ["s1", "s2", "rms too high"]
    assert result["failed"][1][:2] == ["s2", "s3"] and "ICP placed no pose for s2 and s3" in result["failed"][1][2]
