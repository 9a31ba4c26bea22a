"""The input probes of training.probe: the as-is row is exactly the evaluation, the others change the input."""
import json

import numpy as np
import pytest

from training.evaluate import main as evaluate_main
from training.probe import TENSOR_PROBES, ZOOMS, _flattened, main as probe_main
from training.synthetic import generate_dataset
from service.settings import DEFAULT_MODEL

CHECKPOINT = DEFAULT_MODEL.with_suffix(".pt")


def test_flattening_removes_a_plane_and_keeps_what_stands_on_it():
    x = np.zeros((4, 32, 48), np.float32)
    rows, cols = np.mgrid[:32, :48]
    x[0] = 0.01 * rows - 0.004 * cols
    x[0, 10:14, 20:24] += 0.05  # a box on the tilted table
    flat = _flattened(x)[0]
    assert abs(x[0, 0, 0] - x[0, 31, 47]) > 0.1 and abs(flat[0, 0] - flat[31, 47]) < 5e-3  # the tilt is gone
    assert flat[12, 22] - flat[0, 0] == pytest.approx(0.05, abs=2e-3)  # the box is still 5 cm high


def test_probe_rows_match_the_evaluation(tmp_path, capsys):
    generate_dataset(tmp_path, 6, 321, "cornell", 1, 1, 1, None)
    assert evaluate_main(["--weights", str(CHECKPOINT), "--dataset", "synthetic", "--root", str(tmp_path),
                          "--all", "--json"]) == 0
    evaluated = json.loads(capsys.readouterr().out)
    assert probe_main(["--weights", str(CHECKPOINT), "--dataset", "synthetic", "--root", str(tmp_path), "--json"]) == 0
    rows = {r["probe"]: r for r in json.loads(capsys.readouterr().out)}
    assert set(rows) == set(TENSOR_PROBES) | set(ZOOMS)
    assert all(r["n"] == 6 and 0 <= r["top1"] <= r["top5"] <= 1 for r in rows.values())
    assert rows["as-is"]["top1"] == pytest.approx(evaluated["accuracy"])
    assert any(r["top1"] != rows["as-is"]["top1"] or r["top5"] != rows["as-is"]["top5"] for r in rows.values())


def test_the_shipped_model_leans_on_colour_on_real_images(sample_data, capsys):
    # The model card's diagnosis, measured on the 49 real development images: 79.6 % as is, 32.7 %
    # without colour, 77.6 % without depth.
    dev = sample_data / "cornell-dev" / "01"
    if not dev.is_dir():
        pytest.skip(f"{dev} is not there")
    assert probe_main(["--weights", str(CHECKPOINT), "--dataset", "cornell", "--root", str(dev), "--json"]) == 0
    rows = {r["probe"]: r["top1"] for r in json.loads(capsys.readouterr().out)}
    assert rows["no-colour"] < rows["as-is"] - 0.3 and rows["no-depth"] > rows["no-colour"] + 0.3, rows


def test_bad_weights_is_a_clear_error(tmp_path, capsys):
    assert probe_main(["--weights", str(tmp_path / "none.pt"), "--dataset", "cornell", "--root", str(tmp_path)]) == 2
    assert "weights not found" in capsys.readouterr().err
