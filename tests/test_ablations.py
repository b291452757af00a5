"""The ablation summaries: mean and standard error over seeds, and the worst-case seed margin."""

import math

import pytest

from benchmarks.ablations import (
    load_results,
    run_name,
    runs,
    seed_margin,
    seed_values,
    summarise,
)


def _entry(values):
    return {"runs": [{"seed": i, "metrics": {"FGD": v, "BC": 0.5, "Diversity": 1.0, "acceleration": 1.0,
                                               "jerk": 1.0}} for i, v in enumerate(values)]}


def test_summarise_mean_and_standard_error():
    out = summarise(_entry([1.0, 3.0])["runs"])
    assert out["metrics"]["FGD"] == 2.0
    assert out["metrics_se"]["FGD"] == pytest.approx(1.0)          # sd sqrt(2), over sqrt(2)
    assert math.isnan(summarise(_entry([1.0])["runs"])["metrics_se"]["FGD"])


def test_seed_margin_is_the_worst_pair():
    res = {"a": _entry([1.0, 2.0]), "b": _entry([5.0, 3.0]), "c": _entry([1.5])}
    assert seed_values(res["b"]) == [5.0, 3.0]
    assert seed_margin(res, "a", "b") == pytest.approx(3.0 / 2.0)  # b's best seed against a's worst
    assert seed_margin(res, "b", "a") == pytest.approx(1.0 / 5.0)
    assert seed_margin(res, "a", "c") < 1 < seed_margin(res, "c", "b")  # one seed of c: a plain ratio
    with pytest.raises(KeyError, match="no results for 'd'"):
        seed_margin(res, "a", "d")


def test_committed_results_cover_both_tables_with_seed_0():
    res = load_results()
    for c, b in runs():
        entry = res[run_name(c, b)]
        assert 0 in entry["seeds"] and len(entry["runs"]) == len(entry["seeds"])
        assert entry["metrics"]["FGD"] == pytest.approx(sum(seed_values(entry)) / len(entry["runs"]))
