"""Pair graph: candidate pairs, overlap, and poses chained over registered pairs."""

import numpy as np

from scanflow import se3
from scanflow.pairgraph import chain_poses, close_pairs, overlap_fraction, reduced, sequential_pairs


def test_sequential_pairs_follow_campaign_order():
    assert sequential_pairs(["a", "b", "c"]) == [("a", "b"), ("b", "c")]
    assert sequential_pairs(["a"]) == []


def test_chain_prefers_sequential_pairs_and_leaves_unreached_scans_out():
    ids = ["s0", "s1", "s2", "s3", "s4"]
    truth = {s: se3.from_axis_angle([0, 0, 1], 0.1 * k, [k, 0.5 * k, 0]) for k, s in enumerate(ids)}
    rel = lambda a, b: se3.inverse(truth[a]) @ truth[b]  # noqa: E731
    wrong = rel("s0", "s2") @ se3.from_axis_angle([0, 0, 1], 0.0, [1.0, 0, 0])  # a bad loop edge listed first
    registered = [
        {"pair": ["s0", "s2"], "T_a_b": wrong, "kind": "loop"},
        {"pair": ["s0", "s1"], "T_a_b": rel("s0", "s1"), "kind": "sequential"},
        {"pair": ["s1", "s2"], "T_a_b": rel("s1", "s2"), "kind": "sequential"},
        {"pair": ["s1", "s3"], "T_a_b": rel("s1", "s3"), "kind": "reconnect"},
    ]
    poses = chain_poses(ids, registered, truth["s0"])
    assert sorted(poses) == ["s0", "s1", "s2", "s3"]  # s4: no registered pair reaches it
    for s in poses:
        assert np.allclose(poses[s], truth[s], atol=1e-12), s  # s2 through the sequential chain, not the loop


def test_close_pairs_and_overlap():
    poses = {"a": np.eye(4), "b": se3.make(np.eye(3), [3, 0, 0]), "c": se3.make(np.eye(3), [30, 0, 0])}
    assert close_pairs(poses, ["a", "b", "c"], 5.0) == [("a", "b")]
    rng = np.random.default_rng(1)
    wall = np.c_[rng.uniform(0, 10, 20000), rng.uniform(0, 3, 20000), np.zeros(20000)]
    a, b = reduced(wall, 0.05), reduced(wall - [3, 0, 0], 0.05)  # b sees the same wall from 3 m further on
    assert overlap_fraction(a, b, se3.make(np.eye(3), [3, 0, 0]), 0.05) > 0.95
    assert overlap_fraction(a, b, se3.make(np.eye(3), [3, 0, 1.0]), 0.05) == 0.0
    assert len(reduced(wall, 1.0)) <= 10 * 3 + 13  # one point per 1 m voxel


def test_reduced_keeps_each_voxels_first_point_as_the_row_wise_unique_does():
    rng = np.random.default_rng(5)
    xyz = rng.uniform(-3.0, 7.0, (20000, 3))
    xyz[7::7] = xyz[3:-4:7]  # repeated points: a voxel's first one stays
    _, first = np.unique(np.floor(xyz / 0.25).astype(np.int64), axis=0, return_index=True)
    assert np.array_equal(reduced(xyz, 0.25), xyz[np.sort(first)])
    far = np.vstack([xyz, [[4e18 * 0.25, 0.0, 0.0]]])  # too large a grid for one int64 key: the row-wise path
    _, first = np.unique(np.floor(far / 0.25).astype(np.int64), axis=0, return_index=True)
    assert np.array_equal(reduced(far, 0.25), far[np.sort(first)])
    assert reduced(xyz[:0], 0.25).shape == (0, 3)
