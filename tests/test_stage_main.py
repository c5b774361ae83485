"""scanflow.stage.main: the one entry point of every stage script (threads, compute time, failure)."""

import argparse
import time
import os
import re
import sys
import types

import cv2
import pytest

from scanflow import stage
from scanflow.errors import ScanflowError


def fake_job(tmp_path, threads):
    """What Snakemake hands a ``script:``: log, threads, output (only the fields stage.main reads)."""
    return types.SimpleNamespace(log=[str(tmp_path / "job.log")], threads=threads, output=[str(tmp_path / "out.json")])


def run(tmp_path, func, threads, monkeypatch):
    for key in stage.THREAD_VARIABLES:
        monkeypatch.setenv(key, "7")  # whatever the caller had: the job must not inherit it
    smk = fake_job(tmp_path, threads)
    stage.main("probe", func, argparse.ArgumentParser, None, lambda s: {"out": s.output[0]}, ("out",), smk)
    return (tmp_path / "job.log").read_text()


@pytest.mark.parametrize("threads", [1, 2])
def test_a_job_runs_on_the_rules_thread_count(tmp_path, monkeypatch, threads):
    seen = {}

    def work(out):
        seen.update(opencv=cv2.getNumThreads(), **{k: os.environ[k] for k in stage.THREAD_VARIABLES})
        open(out, "w").write("{}")

    before = cv2.getNumThreads()
    try:
        log = run(tmp_path, work, threads, monkeypatch)
    finally:
        cv2.setNumThreads(before)
    assert seen == {"opencv": threads, **{k: str(threads) for k in stage.THREAD_VARIABLES}}
    match = re.search(stage.COMPUTE_PATTERN, log)
    assert match and int(match["threads"]) == threads
    assert 0 <= float(match["wall"]) < 60 and float(match["cpu"]) >= 0


def test_compute_time_is_the_work_not_the_start(tmp_path, monkeypatch):
    def work(out):
        # 0.3 s of this process's CPU, however busy the host (CI builds the stage image beside the tests:
        # a 0.3 s wall-clock loop got 0.19 s of CPU there)
        start = time.process_time()
        while time.process_time() - start < 0.3:
            pass
        open(out, "w").write("{}")

    match = re.search(stage.COMPUTE_PATTERN, run(tmp_path, work, 1, monkeypatch))
    assert float(match["cpu"]) >= 0.29  # the work's CPU time, printed to its digits
    assert float(match["cpu"]) - 0.01 <= float(match["wall"]) < 30.0  # wall time holds at least the CPU time


def test_a_failing_stage_exits_2_names_the_field_and_leaves_no_output(tmp_path, monkeypatch):
    def work(out):
        open(out, "w").write("half")
        raise ScanflowError("scan.ply", "vertex count", "declares 10 points, holds 3")

    with pytest.raises(SystemExit) as exit_info:
        run(tmp_path, work, 1, monkeypatch)
    assert exit_info.value.code == 2
    log = (tmp_path / "job.log").read_text()
    assert "scan.ply" in log and "vertex count" in log and "compute" not in log
    assert not (tmp_path / "out.json").exists()


def test_from_the_command_line_the_threads_option_is_honoured(tmp_path, monkeypatch):
    def parser():
        p = argparse.ArgumentParser()
        p.add_argument("--threads", type=int, default=2)
        p.add_argument("--out")
        return p

    monkeypatch.setattr(sys, "argv", ["probe", "--threads", "1", "--out", str(tmp_path / "o"), "--log", str(tmp_path / "l")])
    before = cv2.getNumThreads()
    try:
        stage.main("probe", lambda threads, out: None, parser, None, None, ("out",), None)
    finally:
        cv2.setNumThreads(before)
    assert re.search(stage.COMPUTE_PATTERN, (tmp_path / "l").read_text())["threads"] == "1"
