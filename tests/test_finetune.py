"""make finetune: the shipped weights fine-tuned on a Cornell-format folder (training/configs/finetune.toml)."""
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from training.checkpoint import load_checkpoint
from training.config import load_config
from training.synthetic import generate_dataset
from tests.support.paths import REPO_ROOT

CONFIG = REPO_ROOT / "training/configs/finetune.toml"
SHIPPED = REPO_ROOT / "models/cffgn-synthetic.pt"
# The venv stamp counts as up to date: the test must not install anything.
MAKE = ["make", "--no-print-directory", "-o", ".venv/.dev-installed", "-o", ".venv/.service-installed"]


def _make(*args: str) -> subprocess.CompletedProcess:
    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run([*MAKE, *args], cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=300)


def test_the_config_starts_from_the_shipped_model_at_a_lower_rate(monkeypatch, tmp_path):
    monkeypatch.chdir(REPO_ROOT)  # init_weights is relative to the repository, where make runs
    cfg = load_config(CONFIG, [f"data.0.root={tmp_path}"])
    shipped = load_config(REPO_ROOT / "training/configs/synthetic.toml")
    assert Path(cfg.init_weights).resolve() == SHIPPED
    assert cfg.arch == load_checkpoint(SHIPPED)[1]["arch"]
    assert cfg.lr < shipped.lr and cfg.epochs <= 6 and cfg.off_grasp_weight == shipped.off_grasp_weight
    assert cfg.split == "none" and cfg.out_dir == "runs/finetune"


def test_one_epoch_on_a_tiny_folder_moves_the_shipped_weights_a_little(tmp_path):
    scenes = tmp_path / "scenes"
    generate_dataset(scenes, 6, 5, "cornell", 1, 1, 1, None)
    out = tmp_path / "run"
    done = _make("finetune", f"ROOT={scenes}", f"SET=epochs=1 batch_size=2 out_dir={out}")
    assert done.returncode == 0, done.stderr[-3000:]
    tuned, config = load_checkpoint(out / "best.pt")
    assert config["training"]["init_weights"] == "models/cffgn-synthetic.pt"
    start = load_checkpoint(SHIPPED)[0].state_dict()
    weights = [k for k, v in start.items() if v.is_floating_point() and v.ndim > 1]
    moved = sum((tuned.state_dict()[k] - start[k]).abs().sum() for k in weights)
    size = sum(start[k].abs().sum() for k in weights)
    # Trained (the weights changed), from the shipped ones (a fresh init would differ by ~100 %).
    assert 0 < moved / size < 0.05


def test_without_a_root_it_says_so():
    done = _make("finetune")
    assert done.returncode == 2 and "error: make finetune needs ROOT=DIR" in done.stderr
