"""benchmarks.candidates: the shipped-model comparison is computed from each candidate's files,
and a dense / paced mix-up is refused."""

import json

import pytest

from benchmarks import candidates
from benchmarks.runner import options, run_benchmark


def _files(tmp_path, paced_material="ood_speech_paced"):
    d = tmp_path / "run"
    d.mkdir()
    (d / "model.json").write_text(json.dumps({"info": {"command": "python -m diffgesture_lite train ...",
                                                       "seconds": 10.0, "final_val_loss": 0.02}}))
    row = lambda fgd, bc, jerk: {"FGD": fgd, "BC": bc, "Diversity": 40.0, "acceleration": 2.0, "jerk": jerk}  # noqa: E731
    (tmp_path / "eval.json").write_text(json.dumps({"rows": {
        "ground truth": row(0.0, 0.63, 20.0), "DiffGesture (tiny)": row(0.8, 0.70, 25.0),
        "control: other window's audio": row(1.6, 0.58, 30.0)}}))
    ood = lambda m, material: {"margin": m, "margin_se": 0.01, "clips_with_positive_margin": 9, "n_clips": 12,  # noqa: E731
                               "material": material}
    (tmp_path / "ood.json").write_text(json.dumps(ood(0.03, "ood_speech")))
    (tmp_path / "paced.json").write_text(json.dumps(ood(0.1, paced_material)))
    return [str(p) for p in (d, tmp_path / "eval.json", tmp_path / "ood.json", tmp_path / "paced.json")]


def test_the_measures_come_from_the_files(tmp_path):
    c = candidates.entry(*_files(tmp_path))
    assert c["fgd_ratio_own_other"] == pytest.approx(0.5) and c["bc_margin"] == pytest.approx(0.12)
    assert c["jerk_ratio"] == pytest.approx(1.25) and (c["ood_margin"], c["paced_margin"]) == (0.03, 0.1)
    out, other = tmp_path / "cands.json", tmp_path / "other"
    other.mkdir()
    res, path = run_benchmark("candidates", options("candidates", ["--add", "a run", *_files(other)]), out=out)
    assert path == out and json.loads(out.read_text())["candidates"].keys() == {"a run"} == res["candidates"].keys()
    assert "| a run | 0.800 | 0.50 | +0.120 | 1.25 | +0.030 (se 0.010, 9/12) | +0.100 (se 0.010, 9/12) |" in \
        candidates.table(res)


def test_swapped_materials_are_refused(tmp_path):
    with pytest.raises(ValueError, match="paced material"):
        candidates.entry(*_files(tmp_path, paced_material="ood_speech"))


def test_nothing_to_gather_is_refused(tmp_path):
    with pytest.raises(ValueError, match="give every candidate with --add"):
        run_benchmark("candidates", options("candidates"), out=tmp_path / "cands.json")
    assert not (tmp_path / "cands.json").exists()
