"""training.soup: the mean of checkpoints' weights, one network, clear refusals."""
import json
from pathlib import Path

import pytest
import torch

from grasp.constants import WIDTH_SCALE
from training.checkpoint import load_checkpoint, save_checkpoint
from training.model import build_model
from training.soup import main, soup
from training.synthetic import generate_dataset
from tests.support.paths import REPO_ROOT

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
    assert "training" not in config and config["data"] == ["cornell:data/synthetic"]  # same data, other folds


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


def _recipe(tmp_path, members: str, epoch: int = 2) -> Path:
    scenes = tmp_path / "scenes"
    if not scenes.is_dir():
        generate_dataset(scenes, 10, 5, "cornell", 1, 2, 1, None)
    init = _member(tmp_path, "init", 0)
    (tmp_path / "metrics.jsonl").write_text('{"epoch": 1, "train_loss": 0.5}\n')  # the starting run's log
    every = [f"data.0.root={scenes}", f"init_weights={init}", "epochs=2", "batch_size=4", "workers=0", "folds=5",
             "val_fraction=0.25"]
    recipe = tmp_path / "recipe.toml"
    recipe.write_text(f'base = "{REPO_ROOT / "training/configs/synthetic-tilt.toml"}"\nruns = "{tmp_path / "runs"}"\n'
                      f"epoch = {epoch}\nset = {json.dumps(every)}\n{members}")
    return recipe


def test_a_recipe_trains_its_missing_members_then_averages_them(tmp_path, capsys):
    recipe = _recipe(tmp_path, '[[member]]\nname = "plain"\n\n'
                               '[[member]]\nname = "grey"\nset = ["colour_dropout=0.3"]\nepoch = 1\n')
    assert main(["--recipe", str(recipe), "--out", str(tmp_path / "soup")]) == 0
    members = [tmp_path / "runs/plain/epoch2.pt", tmp_path / "runs/grey/epoch1.pt"]
    states = [load_checkpoint(p)[0].state_dict() for p in members]
    mixed, config = load_checkpoint(tmp_path / "soup.pt")
    for name, value in mixed.state_dict().items():
        if value.is_floating_point():
            assert torch.allclose(value, (states[0][name] + states[1][name]) / 2, atol=1e-7), name
    assert [(m["name"], m["set"], m["path"]) for m in config["soup"]["members"]] == \
        [("plain", [], str(members[0])), ("grey", ["colour_dropout=0.3"], str(members[1]))]
    assert load_checkpoint(members[1])[1]["training"]["colour_dropout"] == 0.3  # the member's own override
    log = [json.loads(line) for line in (tmp_path / "soup-metrics.jsonl").read_text().splitlines()]
    assert [(r["stage"], r.get("member"), r["epoch"]) for r in log] == \
        [(1, None, 1), (2, "plain", 1), (2, "plain", 2), (2, "grey", 1)]  # grey's epoch 2 is not in the soup
    # Run again: every member is there, nothing is trained, the same soup comes out.
    before = [p.stat().st_mtime_ns for p in members]
    capsys.readouterr()
    assert main(["--recipe", str(recipe), "--out", str(tmp_path / "again")]) == 0
    assert capsys.readouterr().out.count(" is there") == 2 and [p.stat().st_mtime_ns for p in members] == before
    again = load_checkpoint(tmp_path / "again.pt")[0].state_dict()
    assert all(torch.equal(again[name], value) for name, value in mixed.state_dict().items())
    # A recipe's own parameter-free model options: the same mean, in a network built with them.
    padded = tmp_path / "padded.toml"
    padded.write_text(recipe.read_text().replace("[[member]]", 'model = { head_padding = "replicate" }\n[[member]]', 1))
    assert main(["--recipe", str(padded), "--out", str(tmp_path / "padded")]) == 0
    model, config = load_checkpoint(tmp_path / "padded.pt")
    assert config["model"] == {"head_padding": "replicate"} and model.heads.maps.padding_mode == "replicate"
    assert all(torch.equal(model.state_dict()[name], value) for name, value in mixed.state_dict().items())


def test_a_recipe_from_a_soup_continues_its_log(tmp_path):
    # How the shipped model is made: stage 3's members start from stage 2's soup, whose log lies
    # beside it; the new soup's log carries the stages before and numbers its members after them.
    first = _recipe(tmp_path, '[[member]]\nname = "a"\nepoch = 1\n\n[[member]]\nname = "b"\nepoch = 1\n')
    assert main(["--recipe", str(first), "--out", str(tmp_path / "stage2")]) == 0
    second = tmp_path / "stage3.toml"
    second.write_text(first.read_text().replace(str(tmp_path / "runs"), str(tmp_path / "runs3"))
                      .replace(f"init_weights={tmp_path / 'init.pt'}", f"init_weights={tmp_path / 'stage2.pt'}"))
    assert main(["--recipe", str(second), "--out", str(tmp_path / "stage3")]) == 0
    log = [json.loads(line) for line in (tmp_path / "stage3-metrics.jsonl").read_text().splitlines()]
    assert [(r["stage"], r.get("member"), r["epoch"]) for r in log] == \
        [(1, None, 1), (2, "a", 1), (2, "b", 1), (3, "a", 1), (3, "b", 1)]
    assert load_checkpoint(tmp_path / "runs3/a/epoch1.pt")[1]["training"]["init_weights"] == str(tmp_path / "stage2.pt")


@pytest.mark.parametrize("members, epoch, message", [
    ('[[member]]\nname = "only"\n', 2, "at least two [[member]] tables"),
    ('[[member]]\nname = "a"\n\n[[member]]\nname = "a"\n', 2, "distinct names"),
    ('[[member]]\nname = "a"\n\n[[member]]\nname = "b"\nepochs = 3\n', 2, "member b: unknown keys ['epochs']"),
    ('[[member]]\nname = "a"\n\n[[member]]\nname = "b"\n', 0, "member a: epoch must be a whole number >= 1"),
    ('[[member]]\nname = "a"\n\n[[member]]\nname = "b"\nset = "seed=1"\n', 2, "member b: set must be a list"),
    ('[[member]]\nname = "a"\n\n[[member]]\nname = "b"\nset = ["colour_dropout=2"]\n', 1, "member b did not write"),
    ('model = { decoder_channels = [8] }\n[[member]]\nname = "a"\n\n[[member]]\nname = "b"\n', 2,
     "model may set only the parameter-free options ['activation', 'head_padding']"),
    ('model = { head_padding = "reflect" }\n[[member]]\nname = "a"\n\n[[member]]\nname = "b"\n', 2,
     "model: head_padding must be one of ['zeros', 'replicate'], got 'reflect'"),
])
def test_bad_recipes_are_clear_errors(tmp_path, capsys, members, epoch, message):
    recipe = _recipe(tmp_path, members, epoch)
    assert main(["--recipe", str(recipe), "--out", str(tmp_path / "soup")]) == 2
    assert message in capsys.readouterr().err and not (tmp_path / "soup.pt").exists()


def test_a_recipe_whose_out_is_a_member_is_refused_before_any_training(tmp_path, capsys):
    recipe = _recipe(tmp_path, '[[member]]\nname = "a"\n\n[[member]]\nname = "b"\n', 2)
    assert main(["--recipe", str(recipe), "--out", str(tmp_path / "runs/b/epoch2")]) == 2
    assert "is one of the members" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()  # nothing was trained


def test_checkpoints_or_a_recipe_not_both(tmp_path, capsys):
    one, two = _member(tmp_path, "a", 0), _member(tmp_path, "b", 1)
    for argv in ([str(one), str(two), "--recipe", "r.toml"], []):
        with pytest.raises(SystemExit) as stopped:
            main([*argv, "--out", str(tmp_path / "s")])
        assert stopped.value.code == 2 and "either CHECKPOINTs or --recipe" in capsys.readouterr().err
    assert main(["--recipe", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "s")]) == 2
    assert "recipe" in capsys.readouterr().err
