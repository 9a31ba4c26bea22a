"""training.soup: the mean of checkpoints' weights, one network, clear refusals."""
import json

import pytest
import torch

from grasp.constants import WIDTH_SCALE
from training.checkpoint import load_checkpoint, save_checkpoint
from training.model import build_model
from training.soup import main, soup

SPLIT = {"split": "image", "folds": 10, "fold": 0, "seed": 0, "val_fraction": 0.05,
         "data": [{"kind": "cornell", "root": "data/synthetic", "options": {}}]}


def _member(tmp_path, name, init, arch="cffgn", **training):
    torch.manual_seed(init)
    model = build_model(arch).train()
    with torch.no_grad():
        model(torch.randn(2, 4, 64, 64))  # BatchNorm statistics of its own
    config = {"arch": arch, "model": {}, "width_scale": WIDTH_SCALE, "input_size": 224,
              "normalisation": "n", "training": {**SPLIT, "lr": 3e-4, "init_weights": "runs/synthetic/best.pt", **training}, "data": ["cornell:data/synthetic"]}
    pt, _ = save_checkpoint(tmp_path / name, model.eval(), config)
    return pt


def test_the_soup_is_the_mean_of_the_weights_and_statistics(tmp_path):
    paths = [_member(tmp_path, f"m{k}", k) for k in range(3)]
    states = [load_checkpoint(p)[0].state_dict() for p in paths]
    assert main([*map(str, paths), "--out", str(tmp_path / "soup")]) == 0
    mixed, config = load_checkpoint(tmp_path / "soup.pt")
    for name, value in mixed.state_dict().items():
        if value.is_floating_point():
            assert torch.allclose(value, sum(s[name] for s in states) / 3, atol=1e-7), name
    assert "bn.running_var" in " ".join(mixed.state_dict())  # the statistics were averaged too
    assert [m["weights_sha256"] for m in config["soup"]["members"]] == \
        [json.loads(p.with_suffix(".json").read_text())["weights_sha256"] for p in paths]
    assert config["training"]["split"] == "image" and config["training"]["fold"] == 0  # one split: kept
    assert "warning" not in config["soup"]  # one starting point
    out = mixed(torch.randn(1, 4, 64, 64))
    assert len(out) == 4 and all(torch.isfinite(o).all() for o in out)


def test_members_with_other_splits_give_a_soup_without_a_test_fold(tmp_path):
    paths = [_member(tmp_path, "a", 0), _member(tmp_path, "b", 1, seed=1)]  # seed 1: another split
    _, config = soup(paths)
    assert "training" not in config and "data" not in config


def test_refusals(tmp_path, capsys):
    one = _member(tmp_path, "a", 0)
    other_arch = _member(tmp_path, "g", 0, arch="ggcnn")
    assert main([str(one), "--out", str(tmp_path / "s")]) == 2
    assert "at least two" in capsys.readouterr().err
    assert main([str(one), str(one.with_suffix(".json")), "--out", str(tmp_path / "s")]) == 2
    assert "listed twice" in capsys.readouterr().err
    assert main([str(one), str(other_arch), "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert "differs from" in err and "'arch'" in err
    two = _member(tmp_path, "b", 1)
    before = two.read_bytes()
    assert main([str(one), str(two), "--out", str(tmp_path / "b")]) == 2
    assert "is one of the members" in capsys.readouterr().err and two.read_bytes() == before
    folder = tmp_path / "folder"
    folder.mkdir()
    inside = _member(folder, "cffgn", 2)  # --out FOLDER writes FOLDER/cffgn.pt
    assert main([str(one), str(inside), "--out", str(folder)]) == 2
    assert "is one of the members" in capsys.readouterr().err
    assert main([str(one), str(tmp_path / "missing.pt"), "--out", str(tmp_path / "s")]) == 2
    assert "not found" in capsys.readouterr().err
    assert not (tmp_path / "s.pt").exists()


def test_members_from_other_starting_weights_are_averaged_with_a_warning(tmp_path, capsys):
    paths = [_member(tmp_path, "a", 0), _member(tmp_path, "b", 1, init_weights="")]  # b: from scratch
    assert main([*map(str, paths), "--out", str(tmp_path / "soup")]) == 0
    err = capsys.readouterr().err
    assert "warning: the members do not all name the same starting weights" in err and "from scratch" in err
    assert "warning" in json.loads((tmp_path / "soup.json").read_text())["soup"]
