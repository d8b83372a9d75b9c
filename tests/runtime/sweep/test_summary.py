"""summary.html: every case in its table, and the plots against each axis."""

from idhil.runtime.sweep.summary import write_summary


def outcome(i, delay, red, status="ok"):
    return {"index": i, "case": {"network.internet.delay": delay, "ilc.kp": 0.3 * (i + 1)},
            "folder": f"/x/case-00{i}", "status": status,
            "error": "" if status == "ok" else "cycle <x>.csv does not exist",
            "summaries": [{"index": m, "E_ratio": 1.0 - red * m, "reference_rms": {"P_batt":
                           2000.0}} for m in range(2)] if status == "ok" else [],
            "result": {"reduction": red, "floor_ratio": 0.01} if status == "ok" else None,
            "worker": "tcp://127.0.0.1:5", "wall_s": 2.0}


def test_the_summary_has_every_case_and_a_plot_per_axis(tmp_path):
    cases = [outcome(1, "const:90", 0.8), outcome(0, "const:50", 0.9),
             outcome(2, "const:90", 0.0, "failed")]
    page = write_summary(tmp_path, "demo", ("network.internet.delay", "ilc.kp"),
                         cases).read_text()
    assert page.index("case-000") < page.index("case-001") < page.index("case-002")
    assert "90.00%" in page and "failed: cycle &lt;x&gt;.csv does not exist" in page
    assert "case-000/report.html" in page and "case-002/report.html" not in page
    for png in ("reduction-0.png", "reduction-1.png", "convergence.png"):
        assert (tmp_path / png).stat().st_size > 1000 and png in page
