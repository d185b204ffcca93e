"""The demo's benchmark stage: declared when the peers extra is installed, its figures in
metrics.json and a check row per test sequence, and its report section (table, CED plot)."""

from __future__ import annotations

from facemanifold.demo import DemoConfig
from facemanifold.demo.metrics import benchmark_checks, benchmark_metrics
from facemanifold.demo.report import write_report
from facemanifold.demo.stages import BY_NAME, benchmark_dirs, peers_installed, stage_outputs


def _doc(ratio=0.1):
    def tracker(points, nme_common, fps, ratio_ours, pose):
        n = {"mean": nme_common, "median": nme_common, "p95": nme_common,
             "auc_at_0.08": 0.9, "failure_rate": 0.01, "failures": 1, "frames": 100}
        return {"points": points, "nme": {"68": None if points != "ibug68" else n, "42": n,
                                          "common": n},
                "rotation_err_deg": 1.2 if pose else None, "fps": fps,
                "cpu_ms_per_frame": 1000 / fps, "speed_ratio_ours": ratio_ours}
    return {"sequences": {"test": {
        "trackers": {"facemanifold": tracker("facemanifold42", 0.005, 20.0, None, True),
                     "dlib": tracker("ibug68", 0.05, 15.0, 20 / 15, False)},
        "common": {"name": "facemanifold42", "n": 42, "description": "..."},
        "best_peer": "dlib", "nme_ratio_best_peer": ratio}}}


def test_stage_runs_on_the_test_sequences_when_the_peers_are_installed():
    for quick in (True, False):
        cfg = DemoConfig.make(quick)
        outs = stage_outputs(cfg)
        assert ("benchmark" in outs) == peers_installed()
        assert set(benchmark_dirs(cfg)) == {"test", "test_alt"}
    stage = BY_NAME["benchmark"]
    assert {"train", "detectors", "render_test", "render_test_alt"} <= set(stage.deps(DemoConfig()))
    assert set(stage.outputs(DemoConfig())) == {"summary", "table", "ced"}


def test_metrics_checks_and_report_section(tmp_path):
    bench = benchmark_metrics(_doc(0.1))
    row = bench["test"]["trackers"]["dlib"]
    assert row["nme_common"] == 0.05 and row["nme_68"] == 0.05 and row["speed_ratio_ours"] > 1
    assert bench["test"]["trackers"]["facemanifold"]["nme_68"] is None
    checks = benchmark_checks(bench)
    assert len(checks) == 1 and checks[0]["passed"] and checks[0]["group"] == "Benchmark"
    assert not benchmark_checks(benchmark_metrics(_doc(0.5)))[0]["passed"]
    assert benchmark_metrics(None) == {} and benchmark_checks({}) == []
    cfg = DemoConfig.make(True)
    html = write_report(tmp_path, {"mode": "quick", "config": cfg.key(), "targets": checks,
                                   "benchmark": bench}, stage_outputs(cfg)).read_text()
    assert "Against other trackers" in html and "NME common" in html and "dlib" in html
    # without the stage's numbers, the section says why
    html = write_report(tmp_path, {"mode": "quick", "config": cfg.key(), "targets": []},
                        stage_outputs(cfg)).read_text()
    assert "facemanifold[peers]" in html
