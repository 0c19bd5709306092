"""Shared helpers of the benchmarks that several processes run on one folder."""

from __future__ import annotations

import json
import multiprocessing as mp
from pathlib import Path

from benchmarks.common import locked, write_atomic


def _write_and_read(path_text: str, rounds: int, queue: mp.Queue) -> None:
    path = Path(path_text)
    bad = 0
    for i in range(rounds):
        with locked(path.with_suffix(".lock")):
            if path.exists():
                try:
                    json.loads(path.read_text())
                except json.JSONDecodeError:
                    bad += 1
            write_atomic(path, json.dumps({"round": i, "pad": "x" * 20_000}))
    queue.put(bad)


def test_write_atomic_leaves_no_partial_file(tmp_path):
    path = tmp_path / "schedule.json"
    write_atomic(path, '{"a": 1}')
    write_atomic(path, '{"a": 2}')
    assert json.loads(path.read_text()) == {"a": 2}
    assert [p.name for p in tmp_path.iterdir()] == ["schedule.json"]  # the temporary file was renamed away


def test_processes_sharing_a_record_never_read_it_half_written(tmp_path):
    # two train processes of table1_compact start at once on one RUNS folder: each reads RUNS/schedule.json and
    # writes it; before write_atomic + locked one of them read an empty file (JSONDecodeError)
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    procs = [ctx.Process(target=_write_and_read, args=(str(tmp_path / "schedule.json"), 50, queue)) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert [p.exitcode for p in procs] == [0, 0]
    assert queue.get(timeout=5) + queue.get(timeout=5) == 0


def test_publish_writes_the_report_and_the_json_with_the_command_first_and_prints_it(tmp_path, monkeypatch, capsys):
    import benchmarks.common as common

    monkeypatch.setattr(common, "RESULTS_DIR", tmp_path)
    common.publish("demo", "demo_bench", ["--quick"], {"rows": {"a": 1}}, lambda r: f"# {r['command']}\n")
    assert (tmp_path / "demo.md").read_text() == "# python -m benchmarks.demo_bench --quick\n"
    stored = json.loads((tmp_path / "demo.json").read_text())
    assert stored["rows"] == {"a": 1} and stored["benchmark"] == "demo" and "python" in stored["environment"]
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == stored
