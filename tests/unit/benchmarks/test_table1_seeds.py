"""benchmarks/table1_seeds.py: rows and findings over seeds scored in separate tables, on hand-made tables."""

from __future__ import annotations

import json

import pytest


def _table(seed: int | None, ade: dict[str, float], diff_ci: tuple[float, float, float], rounds: int = 12) -> dict:
    rows = {row: {"label": row.upper(), "epochs": rounds, "round_samples": 20000, "schedule": "cosine", "count": 100,
                  "train_samples_seen": rounds * 20000, "metrics": {"minADE": v, "minFDE": 3 * v}}
            for row, v in ade.items()}
    d, lo, hi = diff_ci
    finding = {"claim": "A beats B", "a": "a", "b": "b", "minADE": {"diff": d, "ci95": [lo, hi]},
               "minFDE": {"diff": 3 * d, "ci95": [3 * lo, 3 * hi]}}
    table = {"rows": rows, "findings": [finding], "budget": {"schedule": "cosine 2e-4"}, "eval_samples": 100}
    if seed is not None:
        table["table_seed"] = seed
    return table


def _write(tmp_path, name: str, table: dict) -> str:
    (tmp_path / f"{name}.json").write_text(json.dumps(table))
    return name


def test_rows_and_findings_over_seeds_with_the_between_seed_interval(tmp_path):
    from benchmarks.table1_seeds import combine, load_tables, markdown

    names = [_write(tmp_path, "t0", _table(None, {"a": 0.30, "b": 0.32}, (0.02, 0.01, 0.03))),  # seed 0: no key
             _write(tmp_path, "t1", _table(1, {"a": 0.34, "b": 0.33}, (-0.01, -0.02, -0.005)))]
    result = combine(load_tables(names, tmp_path))
    assert result["seeds"] == [0, 1]
    assert result["rows"]["a"]["minADE"]["per_seed"] == [0.30, 0.34]
    assert result["rows"]["a"]["minADE"]["mean"] == pytest.approx(0.32)
    assert result["rows"]["a"]["minADE"]["sd"] == pytest.approx(0.02 * 2 ** 0.5)
    ade = result["findings"][0]["minADE"]
    assert [p["verdict"] for p in ade["per_seed"]] == ["does not hold (the opposite holds)", "holds"]
    assert ade["verdict"] == "not resolved across seeds" and ade["mean"] == pytest.approx(0.005)
    # t(0.975, 1) = 12.706: the interval over two seeds is wide
    assert ade["ci95"][1] - ade["mean"] == pytest.approx(12.706 * ade["sd"] / 2 ** 0.5, rel=1e-3)
    md = markdown(result, "t")
    assert "| A beats B | minADE | +0.020 [+0.010, +0.030] | -0.010 [-0.020, -0.005]" in md


def test_tables_of_another_recipe_or_the_same_seed_are_refused(tmp_path):
    from benchmarks.table1_seeds import combine, load_tables

    t0 = _write(tmp_path, "t0", _table(0, {"a": 0.3, "b": 0.3}, (0.0, -0.1, 0.1)))
    short = _write(tmp_path, "short", _table(1, {"a": 0.3, "b": 0.3}, (0.0, -0.1, 0.1), rounds=4))
    with pytest.raises(ValueError, match=r"short: rows.a.epochs is 4, but t0 \(seed 0\) has 12"):
        combine(load_tables([t0, short], tmp_path))
    again = _write(tmp_path, "again", _table(0, {"a": 0.3, "b": 0.3}, (0.0, -0.1, 0.1)))
    with pytest.raises(ValueError, match="seed 0 is already given by t0"):
        load_tables([t0, again], tmp_path)


def test_a_missing_table_exits_2_with_its_path(tmp_path, monkeypatch, capsys):
    from benchmarks import table1_seeds

    monkeypatch.setattr(table1_seeds, "RESULTS_DIR", tmp_path)
    assert table1_seeds.main(["--tables", "nowhere"]) == 2
    assert "nowhere.json: no such table" in capsys.readouterr().err
