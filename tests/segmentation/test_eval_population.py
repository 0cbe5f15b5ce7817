"""``rsv eval-segmenter --population DIR``: per neck and per stratum, pooled without predicting
twice (:func:`rsv_drake.segmentation.evaluate.combine`)."""

from __future__ import annotations

import json
import math

import pytest

from rsv_drake.cli import main
from rsv_drake.segmentation.evaluate import combine


def test_combine_pools_dice_over_frames_with_thyroid_and_presence_over_frames():
    a = {
        "dice": 0.9,
        "dice_min": 0.5,
        "presence_accuracy": 1.0,
        "frames": 10,
        "frames_with_thyroid": 8,
    }
    b = {
        "dice": 0.6,
        "dice_min": 0.2,
        "presence_accuracy": 0.5,
        "frames": 30,
        "frames_with_thyroid": 2,
    }
    c = {
        "dice": math.nan,
        "dice_min": math.nan,
        "presence_accuracy": 1.0,
        "frames": 5,
        "frames_with_thyroid": 0,
    }
    r = combine([a, b, c])
    assert r["dice"] == pytest.approx((0.9 * 8 + 0.6 * 2) / 10)
    assert r["dice_min"] == 0.2
    assert r["presence_accuracy"] == pytest.approx((10 + 15 + 5) / 45)
    assert (r["frames"], r["frames_with_thyroid"]) == (45, 10)
    assert math.isnan(combine([c])["dice"])


@pytest.mark.slow
def test_eval_on_a_sampled_population_reports_every_neck_and_stratum(tmp_path):
    necks = tmp_path / "necks"
    assert main(["phantom", "sample", "--n", "2", "--seed", "7", "--out", str(necks)]) == 0
    strata = {
        n["name"]: n["strata"] for n in json.loads((necks / "population.json").read_text())["necks"]
    }
    out = tmp_path / "eval.json"
    argv = ["eval-segmenter", "--population", str(necks), "--frames", "4", "--threads", "1"]
    assert main([*argv, "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert [r["phantom"] for r in result["per_phantom"]] == sorted(strata)
    assert result["frames"] == 8
    expected = {g for gs in strata.values() for g in gs}
    assert set(result["strata"]) == expected
    for group, figures in result["strata"].items():
        assert figures["necks"] == sum(group in gs for gs in strata.values())


def test_a_population_the_weights_trained_on_is_refused(tmp_path, capsys):
    from pathlib import Path

    from rsv_drake.errors import RsvError
    from rsv_drake.segmentation.cli import _refuse_trained_population

    (tmp_path / "population.json").write_text(json.dumps({"seed": 300, "necks": []}))
    meta = {"synthetic": json.dumps({"train_population": [300, 60], "val_population": [400, 12]})}
    with pytest.raises(RsvError, match="seed 300, which w.pt trained on"):
        _refuse_trained_population(tmp_path, meta, Path("w.pt"))
    (tmp_path / "population.json").write_text(json.dumps({"seed": 400}))
    _refuse_trained_population(tmp_path, meta, Path("w.pt"))
    assert "validation figures, not held-out ones" in capsys.readouterr().err
    (tmp_path / "population.json").write_text(json.dumps({"seed": 200}))
    _refuse_trained_population(tmp_path, meta, Path("w.pt"))  # held out: evaluated
    _refuse_trained_population(tmp_path, {}, Path("w.pt"))  # weights of no population
