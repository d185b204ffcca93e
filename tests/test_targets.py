"""The targets table: every row says where it comes from, and the evaluations and the
demo's checks decide pass or miss with its rows."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from facemanifold import targets as targets_module
from facemanifold.targets import TARGETS, Target, target


def test_every_target_has_a_source():
    names = [t.name for t in TARGETS]
    assert len(names) == len(set(names))
    for t in TARGETS:
        assert t.source in ("paper", "project"), t
        assert t.comparator in (">=", "<=", "=="), t
        assert t.group and t.label and t.unit is not None
        if t.source == "paper":  # the paper's table, figure or section
            assert any(w in t.reference for w in ("Table", "Figure", "section")), t
    # the paper is the source of Figure 7's comparison; the thresholds are the project's
    assert target("tv_best_from_second_level").source == "paper"
    assert target("percent_1d").source == "project"
    with pytest.raises(KeyError, match="known"):
        target("no_such_target")


def test_target_comparison_text_and_scaling():
    mean = target("landmarks_2d_mean_px")
    assert mean.met(1.5) and not mean.met(1.51)
    assert mean.threshold(320) == 0.75 and mean.met(0.75, 320) and not mean.met(0.76, 320)
    assert mean.text() == "<= 1.50" and mean.text(320) == "<= 0.75"
    assert target("percent_1d").text() == ">= 90 %"
    assert target("highest_level_reduction_vs_best_pca").text() == ">= 25 %"
    assert target("tv_best_from_second_level").text() == "yes"
    assert target("rotation_mean_deg").text() == "<= 1.5"
    assert target("lost_frames").text() == "<= 0"
    assert not target("recognition_accuracy").met(float("nan"))


def test_evaluations_use_the_table_rows():
    from facemanifold.evaluation import denoise, dimensionality, recognition, tracking

    assert dimensionality.TARGET is target("percent_1d")
    assert denoise.REDUCTION_TARGET is target("highest_level_reduction_vs_best_pca")
    assert recognition.ACC_TARGET is target("recognition_accuracy")
    assert recognition.RHO_TARGET is target("recognition_spearman")
    assert all(target(name) for name in tracking.TARGETS)


def _denoise_rows(reduction: float) -> list[dict]:
    """Two levels; Tensor Voting best at both, its top-level mean ``reduction`` below SPCA's."""
    rows = []
    for lv in (1.0, 5.0):
        rows.append({"method": "Tensor Voting", "noise": lv, "mean_px": 1.0 - reduction,
                     "max_px": 1.0, "within_2px": 99.0})
        rows.append({"method": "SPCA 90%", "noise": lv, "mean_px": 1.0, "max_px": 2.0,
                     "within_2px": 90.0})
    return rows


def test_denoise_pass_or_miss_comes_from_the_table(monkeypatch):
    from facemanifold.evaluation import denoise

    assert denoise.check_targets(_denoise_rows(0.3), [1.0, 5.0])["highest_level_target_met"]
    stricter = dataclasses.replace(denoise.REDUCTION_TARGET, value=0.4)
    monkeypatch.setattr(denoise, "REDUCTION_TARGET", stricter)
    assert not denoise.check_targets(_denoise_rows(0.3), [1.0, 5.0])["highest_level_target_met"]


def _tracking_metrics(mean_px: float) -> dict:
    return {"landmarks_2d_px": {"mean": mean_px, "p95": 1.0}, "lost_frames": 0,
            "rotation_deg": {"mean": 1.0},
            "expressions": {"accuracy": 0.95, "pearson_activation": {"joy": 0.97},
                            "blink": {"left": {"f1": 1.0}}}}


def test_demo_checks_come_from_the_table(monkeypatch):
    from facemanifold.demo import DemoConfig
    from facemanifold.demo.metrics import checks

    full, quick = DemoConfig.make(False), DemoConfig.make(True)
    dim = {"rows": [{"expression": "joy", "percent_1d": 92.0, "paper_percent_1d": 93.4}]}
    den = {"targets": {"tv_best_from_second_level": True, "failures": [],
                       "highest_level_reduction_vs_best_pca": 0.3}}
    rec = {"accuracy": 0.96}
    out = checks(dim, den, _tracking_metrics(1.0), {"tracking_fps": 31.0}, full, rec)
    by_name = {c["name"]: c for c in out}
    assert all(c["passed"] for c in out)
    assert {c["source"] for c in out} == {"paper", "project"}
    assert by_name["joy: % samples 1-D"]["target"] == ">= 90 % (paper 93.4 %)"
    assert by_name["Pearson r, estimated vs true activation: joy"]["target"] == ">= 0.95"
    assert by_name["blink F1, left eye"]["passed"]
    # the quick video is 320 px wide: the pixel targets halve
    mean = next(c for c in checks({}, {}, _tracking_metrics(1.0), {}, quick)
                if c["name"].startswith("2-D landmark error, mean"))
    assert not mean["passed"] and mean["target"] == "<= 0.75 (scaled to this 320-px-wide video)"
    # a changed row changes the outcome
    rows = dict(targets_module._BY_NAME)
    rows["percent_1d"] = dataclasses.replace(rows["percent_1d"], value=95.0)
    rows["tracking_fps"] = dataclasses.replace(rows["tracking_fps"], value=40.0)
    monkeypatch.setattr(targets_module, "_BY_NAME", rows)
    out = checks(dim, den, _tracking_metrics(1.0), {"tracking_fps": 31.0}, full, rec)
    missed = {c["name"] for c in out if not c["passed"]}
    assert missed == {"joy: % samples 1-D", "speed (frames/s, this machine, shared CPU)"}


def test_report_prose_reads_the_table(monkeypatch):
    from facemanifold.demo import DemoConfig
    from facemanifold.demo.report import Page, _recognition_prose, _tracking_prose
    from facemanifold.demo.stages import stage_outputs

    page = Page(Path("/nonexistent"), stage_outputs(DemoConfig()), {})
    assert "at least 95 %" in _recognition_prose(page)
    assert "&le; 1.5 px" in _tracking_prose(page) and "&le; 4 px" in _tracking_prose(page)
    rows = dict(targets_module._BY_NAME)
    rows["recognition_accuracy"] = dataclasses.replace(rows["recognition_accuracy"], value=0.9)
    monkeypatch.setattr(targets_module, "_BY_NAME", rows)
    assert "at least 90 %" in _recognition_prose(page)


def test_target_is_a_frozen_row():
    with pytest.raises(dataclasses.FrozenInstanceError):
        TARGETS[0].value = 1.0  # type: ignore[misc]
    assert isinstance(TARGETS[0], Target)
