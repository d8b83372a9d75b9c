"""The sweep's table: a row per campaign and run, readable as Parquet."""

import pyarrow.parquet as pq

from idhil.runtime.sweep.table import rows, write_parquet


def outcome(index, values, status="ok", n=2, replays=0, error=""):
    summaries = [{"index": m, "aborted": False, "E": 1.0 / (m + 1), "E_ratio": 0.5 / (m + 1),
                  "E_ratio_internet": 0.4, "floor_ratio": None if m == 0 else 0.01,
                  "reference_rms": {"P_batt": 100.0 * (m + 1), "v_kph": 0.1},
                  "wall_s": 0.2} for m in range(n if status == "ok" else 0)]
    rep = ({"runs": [{"index": n + j, "reference_rms": {"P_batt": 50.0, "v_kph": 0.05},
                      "wall_s": 0.1} for j in range(replays)], "deviation_floor": {}}
           if replays else None)
    return {"index": index, "case": values, "folder": f"/x/case-{index:03d}",
            "status": status, "error": error, "summaries": summaries, "replays": rep,
            "worker": "tcp://127.0.0.1:1", "wall_s": 1.0}


def test_every_campaign_and_run_is_a_row_with_its_axis_values(tmp_path):
    cases = [outcome(1, {"ilc.kp": 0.6, "run.window_s": [0, 20]}),
             outcome(0, {"ilc.kp": 0.3, "run.window_s": [0, 20]}, replays=2),
             outcome(2, {"ilc.kp": 0.9}, status="failed", error="cycle x.csv: missing")]
    table = rows(cases, ("ilc.kp", "run.window_s"))
    assert [(r["case"], r["kind"], r["iteration"]) for r in table] == [
        (0, "iteration", 0), (0, "iteration", 1), (0, "replay", 2), (0, "replay", 3),
        (1, "iteration", 0), (1, "iteration", 1), (2, "iteration", None)]
    assert table[1]["ilc.kp"] == 0.3 and table[1]["run.window_s"] == "[0, 20]"
    assert table[1]["dev_P_batt"] == 200.0 and table[1]["floor_ratio"] == 0.01
    assert table[2]["E"] is None and table[2]["dev_P_batt"] == 50.0
    failed = table[-1]
    assert failed["status"] == "failed" and failed["error"] == "cycle x.csv: missing"
    assert failed["run.window_s"] is None and failed["E_ratio"] is None
    path = write_parquet(table, tmp_path / "t.parquet")
    back = pq.read_table(path).to_pylist()
    assert back == table


def test_an_axis_of_mixed_types_is_kept_as_text(tmp_path):
    table = rows([outcome(0, {"run.cycle": "builtin:stopgo"}), outcome(1, {"run.cycle": 3})],
                 ("run.cycle",))
    back = pq.read_table(write_parquet(table, tmp_path / "t.parquet")).to_pylist()
    assert [r["run.cycle"] for r in back] == ["builtin:stopgo"] * 2 + ["3"] * 2
