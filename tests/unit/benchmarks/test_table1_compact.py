"""benchmarks/table1_compact.py: what a training job leaves behind when it is interrupted."""

from __future__ import annotations

import json
import time

import pytest


def test_an_interrupted_job_keeps_its_time_for_the_resumed_run(tmp_path, monkeypatch):
    import model.trajectory.train as train_module
    from benchmarks import table1_compact
    from benchmarks.table1_compact import job_dir, parse_args, train_job

    def interrupted(*args, **kwargs):
        time.sleep(0.05)
        raise KeyboardInterrupt  # what SIGINT, and SIGTERM through main's handler (SystemExit), do mid-round

    monkeypatch.setattr(table1_compact, "open_data", lambda cache, sample_cfg: (None, None))
    monkeypatch.setattr(train_module, "train", interrupted)
    args = parse_args(["--runs", str(tmp_path)])
    out = job_dir(tmp_path, "cuae_k6", 0)
    out.mkdir(parents=True)
    (out / "spent.json").write_text(json.dumps({"train_s": 100.0}))  # an earlier, interrupted run
    with pytest.raises(KeyboardInterrupt):
        train_job("cuae_k6", 0, args)
    spent = json.loads((out / "spent.json").read_text())["train_s"]
    assert 100.05 <= spent < 110.0
    assert not (out / "done.json").exists()


def test_sigterm_ends_training_through_the_same_path_as_ctrl_c():
    import signal

    from benchmarks.table1_compact import _exit_on_sigterm

    with pytest.raises(SystemExit) as info:
        _exit_on_sigterm(signal.SIGTERM, None)
    assert info.value.code == 128 + signal.SIGTERM
