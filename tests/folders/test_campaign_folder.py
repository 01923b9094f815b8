"""Tests for gpatlas.folders.campaign: results.csv, campaign.json and the run ids."""

from __future__ import annotations

import numpy as np
import pytest

from gpatlas.folders.campaign import (
    RESULT_COLUMNS,
    parse_cell,
    read_campaign,
    read_results_csv,
    result_row,
    run_dir,
    run_folder_name,
    run_id,
    write_campaign,
    write_results_csv,
)


def _row(obj, strategy, seed, touches, err_m, status="ok"):
    return {"run_id": run_id(obj, strategy, "default", seed), "status": status, "error": None,
            "object": obj, "strategy": strategy, "seed": seed, "touches": touches,
            "paper_rmse_m": err_m, "converged": True, "time_plan_s": 0.25}


def test_results_csv_round_trips_floats_exactly(tmp_path):
    rng = np.random.default_rng(3)
    rows = [{**_row("x", "s", i, i, float(v)), "extra_b": 1, "extra_a": None}
            for i, v in enumerate(rng.random(5) / 3)]
    write_results_csv(tmp_path / "r.csv", rows)
    back = read_results_csv(tmp_path / "r.csv")
    assert [r["paper_rmse_m"] for r in back] == [r["paper_rmse_m"] for r in rows]
    assert back[0]["converged"] is True and back[0]["extra_a"] is None
    header = (tmp_path / "r.csv").read_text().splitlines()[0].split(",")
    assert header[-2:] == ["extra_a", "extra_b"]


def test_results_csv_round_trip_restores_every_value(tmp_path):
    result = {"object": "mug", "strategy": "random", "seed": 2, "touches": 7,
              "converged": False, "stop_reason": "max_touches", "max_variance": 0.1 + 0.2,
              "paper_rmse_m": 1e-3 / 3, "params": {"gp": {}}, "history": [{"touch": 1}]}
    rows = [result_row("mug__random__default__s2", result),
            {"run_id": "bowl__random__default__s2", "status": "error",
             "error": "ValueError: boom", "object": "bowl", "seed": 2}]
    write_results_csv(tmp_path / "results.csv", rows)
    header = (tmp_path / "results.csv").read_text().splitlines()[0].split(",")
    assert header == list(RESULT_COLUMNS)  # no extra scalar field: only the known columns
    back = read_results_csv(tmp_path / "results.csv")
    assert back == [{c: r.get(c) for c in header} for r in rows]
    assert "params" not in rows[0] and "history" not in rows[0]  # not scalars


def test_parse_cell_restores_types():
    assert parse_cell("") is None and parse_cell(None) is None
    assert parse_cell("True") is True and parse_cell("False") is False
    assert parse_cell("3") == 3 and isinstance(parse_cell("3"), int)
    assert parse_cell(repr(0.1 + 0.2)) == 0.1 + 0.2
    assert parse_cell("atlas-poke") == "atlas-poke"


def test_read_results_csv_names_missing_columns_and_bad_files(tmp_path):
    path = tmp_path / "results.csv"
    path.write_text("object,seed\nmug,0\n")
    assert read_results_csv(path) == [{"object": "mug", "seed": 0}]
    with pytest.raises(ValueError, match=r"results\.csv: missing column\(s\) touches"):
        read_results_csv(path, required=("object", "touches"))
    path.write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(ValueError, match=r"results\.csv: cannot read CSV"):
        read_results_csv(path)
    with pytest.raises(ValueError, match="cannot read CSV"):
        read_results_csv(tmp_path / "missing.csv")


def test_run_ids_and_folders(tmp_path):
    assert run_id("mug", "atlas-poke", "paper", 3) == "mug__atlas-poke__paper__s3"
    row = {"object": "mug", "strategy": "atlas-poke", "preset": "paper", "seed": 3}
    assert run_folder_name(row) == "mug__atlas-poke__paper__s3"
    assert run_folder_name({**row, "run_id": "custom"}) == "custom"
    assert run_dir(tmp_path, "custom") == tmp_path / "runs" / "custom"


def test_campaign_json_round_trip(tmp_path):
    assert read_campaign(tmp_path) is None
    write_campaign(tmp_path, {"strategies": ("random",), "max_variance": float("nan")})
    assert read_campaign(tmp_path) == {"strategies": ["random"], "max_variance": None}
    (tmp_path / "campaign.json").write_text("[1]")
    with pytest.raises(ValueError, match="expected a JSON object"):
        read_campaign(tmp_path)
