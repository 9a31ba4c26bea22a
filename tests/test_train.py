"""Training, evaluation and ablation on tiny synthetic data in Cornell's file format."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from training.checkpoint import load_checkpoint
from training.config import config_from_dict, load_config, validate
from training.evaluate import main as evaluate_main
from training.synthetic import generate_dataset
from training.train import main as train_main
from tests.support.paths import REPO_ROOT


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("scenes")
    generate_dataset(out, 10, 5, "cornell", 1, 2, 1, None)
    return out


def _overrides(scenes: Path, out: Path, *extra: str) -> list[str]:
    args = ["--config", str(REPO_ROOT / "training/configs/synthetic.toml"), "--set", f"data.0.root={scenes}",
            "--set", f"out_dir={out}", "--set", "batch_size=4", "--set", "workers=0", "--set", "folds=5",
            "--set", "val_fraction=0.25"]
    for item in extra:
        args += ["--set", item]
    return args


def _log(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


def test_two_epochs_lower_the_loss_and_write_loadable_checkpoints(scenes, tmp_path):
    out = tmp_path / "run"
    assert train_main(_overrides(scenes, out, "epochs=2")) == 0
    log = _log(out)
    assert [r["epoch"] for r in log] == [1, 2]
    assert log[1]["train_loss"] < log[0]["train_loss"]
    model, config = load_checkpoint(out / "best.pt")
    assert config["arch"] == "cffgn" and config["width_scale"] == 150.0
    assert config["training"]["split"] == "image" and "val_accuracy" in config["metrics"]
    q, cos2, sin2, width = model.eval()(torch.zeros(1, 4, 224, 224))
    assert q.shape == (1, 1, 224, 224) and 0 <= q.min() and q.max() <= 1


def test_keep_every_epoch_writes_each_epochs_checkpoint(scenes, tmp_path):
    out = tmp_path / "run"
    assert train_main(_overrides(scenes, out, "epochs=2", "keep_every_epoch=true")) == 0
    last = torch.load(out / "last.pt", weights_only=True)
    second = torch.load(out / "epoch2.pt", weights_only=True)
    first, config = load_checkpoint(out / "epoch1.pt")
    assert all(torch.equal(last[k], second[k]) for k in last)
    assert config["metrics"]["epoch"] == 1
    assert not all(torch.equal(first.state_dict()[k], second[k]) for k in second)


def test_resume_continues_where_it_stopped(scenes, tmp_path):
    out = tmp_path / "run"
    assert train_main(_overrides(scenes, out, "epochs=1")) == 0
    assert train_main(_overrides(scenes, out, "epochs=2") + ["--resume"]) == 0
    assert [r["epoch"] for r in _log(out)] == [1, 2]  # epoch 1 not repeated


def test_same_seed_same_weights(scenes, tmp_path):
    for name in ("a", "b"):
        assert train_main(_overrides(scenes, tmp_path / name, "epochs=1", "augment=true")) == 0
    a = torch.load(tmp_path / "a/last.pt", weights_only=True)
    b = torch.load(tmp_path / "b/last.pt", weights_only=True)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_bad_config_is_a_clear_error(tmp_path, capsys):
    assert train_main(["--config", str(tmp_path / "missing.toml")]) == 2
    assert "config file not found" in capsys.readouterr().err
    with pytest.raises(ValueError, match="split must be one of"):
        load_config(REPO_ROOT / "training/configs/cornell.toml", ["split=diagonal"])
    with pytest.raises(ValueError, match="unknown config keys"):
        load_config(REPO_ROOT / "training/configs/cornell.toml", ["learning_rate=1"])
    assert train_main(["--config", str(REPO_ROOT / "training/configs/cornell.toml"),
                       "--set", f"data.0.root={tmp_path / 'nowhere'}"]) == 2
    assert "not a folder" in capsys.readouterr().err


def test_evaluation_per_fold_and_report(scenes, tmp_path, capsys):
    runs = tmp_path / "runs"
    assert train_main(_overrides(scenes, runs, "epochs=1") + ["--all-folds"]) == 0
    capsys.readouterr()
    report = tmp_path / "report"
    assert evaluate_main(["--weights", str(runs), "--dataset", "synthetic", "--root", str(scenes),
                          "--split", "image", "--report", str(report), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert len(result["folds"]) == 5 and result["n"] == 10  # every image tested exactly once
    assert 0 <= result["accuracy"] <= 1 and result["params"] > 100_000
    assert (report / "report.md").read_text().startswith("| Model |")
    assert (report / "predictions.png").stat().st_size > 10_000
    # A checkpoint trained image-wise cannot be scored object-wise: its folds would overlap.
    assert evaluate_main(["--weights", str(runs), "--dataset", "synthetic", "--root", str(scenes),
                          "--split", "object"]) == 2


@pytest.mark.slow
def test_two_process_ddp_on_cpu(scenes, tmp_path):
    out = tmp_path / "ddp"
    # --standalone: the rendezvous binds port 0 itself (picking a free port first and binding it
    # later raced with other tests).
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "training.train", *_overrides(scenes, out, "epochs=1")]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(REPO_ROOT))
    done = subprocess.run(cmd, cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    (record,) = _log(out)
    assert record["val_n"] == 2  # validation shards of both ranks summed back
    load_checkpoint(out / "last.pt")


def test_ablation_trains_and_scores_each_variant(scenes, tmp_path):
    from training.ablation import main as ablation_main

    out = tmp_path / "ablation"
    code = ablation_main(["--config", str(REPO_ROOT / "training/configs/synthetic.toml"), "--root", str(scenes),
                          "--out", str(out), "--epochs", "1", "--variants", "baseline,cffgn",
                          "--set", "batch_size=4", "--set", "workers=0", "--set", "folds=5",
                          "--set", "val_fraction=0.25"])
    assert code == 0
    rows = json.loads((out / "ablation.json").read_text())
    assert [r["arch"] for r in rows] == ["baseline", "cffgn"]
    assert all(r["n"] == 2 for r in rows)  # fold 0's test images
    table = (out / "ablation.md").read_text()
    assert "| baseline |" in table and "| cffgn |" in table
    assert ablation_main(["--variants", "baseline,nonsense"]) == 2


def test_off_grasp_weight_moves_the_angle_and_width_loss_between_all_pixels_and_grasp_pixels():
    import torch.nn.functional as F
    from training.train import grasp_loss

    target = torch.zeros(1, 4, 8, 8)
    target[:, 0, 2:4, 2:4] = 1.0   # the grasp pixels (4 of 64)
    target[:, 3, 2:4, 2:4] = 0.3   # their width
    pred = [target[:, i : i + 1].clone() for i in range(4)]
    assert grasp_loss(pred, target, "mse", off_grasp_weight=0.0) == 0
    off_grasp = [p.clone() for p in pred]
    off_grasp[3][:, :, 6, 6] = 0.9  # wrong width away from the grasp: ignored at weight 0
    assert grasp_loss(off_grasp, target, "mse", off_grasp_weight=0.0) == 0
    # weight 1 is the plain mean over all pixels; 0.5 weighs the one wrong pixel half as much
    assert torch.isclose(grasp_loss(off_grasp, target, "mse"), F.mse_loss(off_grasp[3], target[:, 3:4]))
    assert torch.isclose(grasp_loss(off_grasp, target, "mse", off_grasp_weight=0.5), torch.tensor(0.5 * 0.81 / 34))
    on_grasp = [p.clone() for p in pred]
    on_grasp[3][:, :, 2, 2] = 0.0   # wrong width on the grasp: scored at any weight, most at 0
    losses = [grasp_loss(on_grasp, target, "mse", off_grasp_weight=w) for w in (0.0, 0.1, 1.0)]
    assert losses[0] > losses[1] > losses[2] > 0
    assert torch.isclose(losses[0], torch.tensor(0.09 / 4))


def test_off_grasp_weight_outside_0_1_is_refused():
    with pytest.raises(ValueError, match="off_grasp_weight must be a number in \\[0, 1\\]"):
        validate(config_from_dict({"off_grasp_weight": 2, "data": [{"kind": "cornell", "root": "x"}]}))


@pytest.mark.parametrize("bad, message", [({"depth_tilt_m": 2}, "depth_tilt_m must be in"),
                                          ({"colour_dropout": 1.5}, "colour_dropout must be in"),
                                          ({"colour_patches": "0.5"}, "colour_patches must be a number"),
                                          ({"max_rotation_deg": 200}, "max_rotation_deg must be in")])
def test_augmentations_out_of_range_are_refused_with_the_config(bad, message):
    with pytest.raises(ValueError, match=message):
        validate(config_from_dict({**bad, "data": [{"kind": "cornell", "root": "x"}]}))


def test_init_weights_starts_from_a_checkpoint_and_refuses_another_architecture(scenes, tmp_path, capsys):
    first = tmp_path / "first"
    assert train_main(_overrides(scenes, first, "epochs=1")) == 0
    # lr=0: the fine-tuned weights stay those it started from, so they must be the checkpoint's.
    tuned = tmp_path / "tuned"
    assert train_main(_overrides(scenes, tuned, "epochs=1", "lr=0", "weight_decay=0",
                                 f"init_weights={first / 'best.pt'}")) == 0
    start = torch.load(first / "best.pt", weights_only=True)
    after = torch.load(tuned / "last.pt", weights_only=True)
    assert all(torch.equal(start[k], after[k]) for k in start if "running" not in k and "num_batches" not in k)
    fresh = tmp_path / "fresh"
    assert train_main(_overrides(scenes, fresh, "epochs=1", "lr=0", "weight_decay=0")) == 0
    other = torch.load(fresh / "last.pt", weights_only=True)
    assert not all(torch.equal(start[k], other[k]) for k in start)
    # The activation and the heads' padding have no weights: a fine-tune may swap them (here both at
    # once; each alone in "back" and "zeros" below); any other architecture change is refused.
    assert train_main(_overrides(scenes, tmp_path / "silu", "epochs=1", "model.activation=silu",
                                 "model.head_padding=replicate", f"init_weights={first / 'best.pt'}")) == 0
    # Not named, the parameter-free options are the starting weights' (SiLU weights stay SiLU); named,
    # they are the config's.
    for name, sets, activation, padding in [("kept", [], "silu", "replicate"),
                                            ("back", ["model.activation=mish"], "mish", "replicate"),
                                            ("zeros", ["model.head_padding=zeros"], "silu", "zeros")]:
        assert train_main(_overrides(scenes, tmp_path / name, "epochs=1", *sets,
                                     f"init_weights={tmp_path / 'silu' / 'best.pt'}")) == 0
        model, config = load_checkpoint(tmp_path / name / "best.pt")
        assert config["model"] == {"activation": activation, "head_padding": padding}
        assert model.config.activation == activation and model.heads.maps.padding_mode == padding
    assert train_main(_overrides(scenes, tmp_path / "x", "epochs=1", "arch=ggcnn",
                                 f"init_weights={first / 'best.pt'}")) == 2
    assert "init_weights" in capsys.readouterr().err
    assert train_main(_overrides(scenes, tmp_path / "y", f"init_weights={tmp_path / 'none.pt'}")) == 2
    assert "checkpoint not found" in capsys.readouterr().err


def test_loader_workers_see_each_epochs_augmentations(scenes):
    """The epoch seeds the augmentation; a data-loader worker must not keep the first epoch's."""
    from types import SimpleNamespace

    from training.data.cornell import CornellDataset
    from training.data.torch_dataset import GraspTorchDataset
    from training.sources import GraspConcat
    from training.train import _train_loader

    train_set = GraspConcat([GraspTorchDataset(CornellDataset(scenes), augment=True, seed=0)])
    loader, _ = _train_loader(train_set, SimpleNamespace(seed=0, batch_size=2, workers=1),
                              SimpleNamespace(distributed=False, world=1, rank=0))
    def views() -> dict[int, torch.Tensor]:  # by image: the shuffle changes the order each pass
        return {int(i): x for inputs, _, indices in loader for i, x in zip(indices, inputs)}

    epochs = []
    for epoch in range(2):
        train_set.set_epoch(epoch)  # as training.train does before each epoch
        epochs.append(views())
    assert any(not torch.equal(epochs[0][i], epochs[1][i]) for i in epochs[0])
    train_set.set_epoch(0)  # and the same epoch gives the same views again
    again = views()
    assert all(torch.equal(again[i], epochs[0][i]) for i in again)


def test_object_wise_folds_without_object_ids_are_reported_as_blocks(scenes, tmp_path, capsys):
    no_ids = tmp_path / "no-ids"
    shutil.copytree(scenes, no_ids, ignore=shutil.ignore_patterns("z.txt"))
    runs = tmp_path / "runs"
    assert train_main(_overrides(no_ids, runs, "epochs=1", "split=object", "max_batches_per_epoch=1")
                      + ["--all-folds"]) == 0
    capsys.readouterr()
    assert evaluate_main(["--weights", str(runs), "--dataset", "cornell", "--root", str(no_ids),
                          "--split", "object", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["split"] == "object (no object ids: folds are blocks of image numbers)"


@pytest.mark.parametrize("every_epoch", [True, False])
def test_augment_every_epoch_decides_whether_the_views_are_redrawn(scenes, tmp_path, monkeypatch, every_epoch):
    from training.sources import GraspConcat

    epochs_set = []
    original = GraspConcat.set_epoch
    monkeypatch.setattr(GraspConcat, "set_epoch", lambda self, epoch: (epochs_set.append(epoch), original(self, epoch)))
    assert train_main(_overrides(scenes, tmp_path / "run", "epochs=2", "max_batches_per_epoch=1",
                                 f"augment_every_epoch={str(every_epoch).lower()}")) == 0
    # Without set_epoch the dataset stays at epoch 0: each image keeps its first draw.
    assert epochs_set == ([0, 1] if every_epoch else [])


def test_q_target_reaches_the_training_targets(scenes):
    from training.sources import build_split_datasets
    base = {"data": [{"kind": "cornell", "root": str(scenes)}], "folds": 5, "val_fraction": 0.25, "augment": False}
    flat_config, bump_config = config_from_dict(base), config_from_dict({**base, "q_target": "gaussian"})
    validate(flat_config), validate(bump_config)
    flat_set, _, _ = build_split_datasets(flat_config)
    bump_set, _, _ = build_split_datasets(bump_config)
    flat, bump = flat_set[0][1][0], bump_set[0][1][0]
    assert torch.equal(flat > 0, bump > 0) and set(flat.unique().tolist()) == {0.0, 1.0}
    assert 0 < bump[bump > 0].min() < 0.9 and bump.max() == pytest.approx(1.0, abs=0.05)
    with pytest.raises(ValueError, match="q_target must be one of"):
        validate(config_from_dict({**base, "q_target": "cone"}))


def _training_views(scenes: Path) -> torch.Tensor:
    """The training split's views of ``scenes`` (the folds of ``_overrides``), unaugmented, as one batch."""
    from training.sources import build_split_datasets

    config = config_from_dict({"data": [{"kind": "cornell", "root": str(scenes)}], "folds": 5, "val_fraction": 0.25,
                               "augment": False})
    validate(config)
    train_views = build_split_datasets(config)[0]
    return torch.stack([view for view, _, _ in (train_views[i] for i in range(len(train_views)))])


def test_turn_consistency_makes_the_network_agree_with_itself_turned(scenes, tmp_path):
    from training.train import turn_consistency_loss

    x = _training_views(scenes)
    disagreement = {}
    for weight in (0, 100):
        out = tmp_path / f"run{weight}"
        assert train_main(_overrides(scenes, out, "epochs=3", "batch_size=1", "lr=3e-3", f"turn_consistency={weight}")) == 0
        model = load_checkpoint(out / "last.pt")[0].eval()
        with torch.no_grad():
            disagreement[weight] = sum(float(turn_consistency_loss(model(x), model(torch.rot90(x, k, dims=(2, 3))), k))
                                       for k in (1, 2, 3))
    assert disagreement[100] < 0.5 * disagreement[0], disagreement
    with pytest.raises(ValueError, match="turn_consistency must be a number >= 0"):
        validate(config_from_dict({"turn_consistency": -1, "data": [{"kind": "cornell", "root": "x"}]}))


def test_distillation_pulls_the_network_to_its_teachers_four_turns(scenes, tmp_path):
    from training.train import grasp_loss, turned_teacher_targets

    teacher_run = tmp_path / "teacher"
    assert train_main(_overrides(scenes, teacher_run, "epochs=2", "batch_size=2", "lr=3e-3")) == 0
    teacher = load_checkpoint(teacher_run / "last.pt")[0].eval()
    x = _training_views(scenes)
    target = turned_teacher_targets(teacher, x)
    distance = {}
    for weight in (0, 1):
        out = tmp_path / f"student{weight}"
        extra = [f"teacher_weights={teacher_run / 'last.pt'}", f"distil_weight={weight}"] if weight else []
        assert train_main(_overrides(scenes, out, "epochs=3", "batch_size=1", "lr=3e-3", "augment=false", *extra)) == 0
        with torch.no_grad():
            distance[weight] = float(grasp_loss(load_checkpoint(out / "last.pt")[0].eval()(x), target, "smooth_l1"))
    assert distance[1] < 0.9 * distance[0], distance  # measured: 0.070 against 0.085 (same seed, same steps)


@pytest.mark.parametrize("settings, message", [
    ({"distil_weight": 0.5}, "distil_weight > 0 and teacher_weights go together"),
    ({"teacher_weights": "x.pt"}, "distil_weight > 0 and teacher_weights go together"),
    ({"distil_weight": 1.5, "teacher_weights": "x.pt"}, "distil_weight must be a number in [0, 1]"),
    ({"distil_weight": 0.5, "teacher_weights": "missing.pt"}, "teacher_weights: checkpoint not found"),
])
def test_bad_distillation_settings_are_refused(settings, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        validate(config_from_dict({**settings, "data": [{"kind": "cornell", "root": "x"}]}))
