import json

from rsv_drake.cli import main


def test_train_then_eval_on_the_toy_source(tmp_path, capsys):
    weights = tmp_path / "w.pt"
    args = [
        "train-segmenter",
        "--source", "toy",
        "--out", str(tmp_path / "run"),
        "--steps", "3",
        "--width", "4",
        "--kernel", "3",
        "--input-size", "32x32",
        "--batch-size", "2",
        "--val-frames", "4",
        "--val-every", "0",
        "--threads", "1",
        "--pool-size", "0",
        "--export", str(weights),
        "--json", str(tmp_path / "train.json"),
    ]  # fmt: skip
    assert main(args) == 0
    summary = json.loads((tmp_path / "train.json").read_text())
    assert summary["steps"] == 3 and summary["finished"] and summary["weights"] == str(weights)
    assert (tmp_path / "w.pt.sha256").read_text().split()[0] == summary["sha256"]
    # A second run into the same folder without --resume is refused with the fix (exit 2).
    assert main(args) == 2
    assert "--resume" in capsys.readouterr().err
    out_json = tmp_path / "eval.json"
    assert (
        main(
            [
                "eval-segmenter",
                "--source",
                "toy",
                "--weights",
                str(weights),
                "--frames",
                "5",
                "--threads",
                "1",
                "--json",
                str(out_json),
            ]  # fmt: skip
        )
        == 0
    )
    result = json.loads(out_json.read_text())
    assert {"dice", "presence_accuracy", "per_phantom"} <= set(result)
    assert result["frames"] == 5 and result["per_phantom"][0]["phantom"] == "toy-ellipses"
    assert 0.0 <= result["presence_accuracy"] <= 1.0
    assert "toy-ellipses" in capsys.readouterr().out


def test_missing_weights_exit_2_with_the_command(tmp_path, capsys):
    assert main(["eval-segmenter", "--weights", str(tmp_path / "none.pt"), "--source", "toy"]) == 2
    err = capsys.readouterr().err
    assert "not found" in err and "rsv train-segmenter --export" in err
