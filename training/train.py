"""Train a grasp network.

    python -m training.train --config training/configs/cornell.toml [--set key=value ...]
    torchrun --nproc_per_node 2 -m training.train --config ...      # DistributedDataParallel

Writes into `out_dir`: best.pt/.json and last.pt/.json (state_dict + config, see
training/checkpoint.py; with `keep_every_epoch`, epoch<N>.pt/.json too), state.pt (optimiser, scheduler and progress, for --resume) and
metrics.jsonl (one line per epoch). Validation accuracy is the rectangle metric (docs/conventions.md) on the
top-1 grasp of a validation subset carved from the training folds; the test fold is never seen.

Loss: smooth L1 (Huber, beta 1) on each of the four maps, averaged over pixels and summed over
maps, as in GR-ConvNet; `loss = "mse"` gives GG-CNN's choice. The targets are 0 away from the
grasps, so the angle and width heads are also taught to stay quiet where Q is 0.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch.utils.data import DataLoader, DistributedSampler
from tqdm import tqdm

from grasp.constants import CHANNELS, WIDTH_SCALE
from grasp.inputs import NORMALISATION
from grasp.maps import MAP_NAMES
from training.checkpoint import load_checkpoint, read_checkpoint_config, save_checkpoint
from training.config import TrainConfig, load_config
from training.sources import build_split_datasets
from training.model import PARAMETER_FREE_OPTIONS, build_model
from training.predict import accuracy_on


@dataclass
class Runtime:
    """Where this process runs: device, and its rank in a torchrun group (rank 0 alone writes)."""

    device: torch.device
    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world > 1


def init_runtime() -> Runtime:
    cuda = torch.cuda.is_available()
    if "WORLD_SIZE" in os.environ and int(os.environ["WORLD_SIZE"]) > 1:
        dist.init_process_group(backend="nccl" if cuda else "gloo")
        local = int(os.environ.get("LOCAL_RANK", 0))
        device = torch.device("cuda", local) if cuda else torch.device("cpu")
        if cuda:
            torch.cuda.set_device(device)
        return Runtime(device, dist.get_rank(), dist.get_world_size())
    return Runtime(torch.device("cuda" if cuda else "cpu"))


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def grasp_loss(pred: tuple[torch.Tensor, ...], target: torch.Tensor, kind: str,
               off_grasp_weight: float = 1.0, grasp_pixels: torch.Tensor | None = None) -> torch.Tensor:
    """Sum over the four maps (q, cos2, sin2, width) of the per-map mean loss.

    Q is averaged over every pixel. The angle and width maps are a weighted mean: weight 1 on the
    grasp pixels (target Q > 0, or ``grasp_pixels`` where given), `off_grasp_weight` elsewhere. 1 is
    the plain mean over all pixels (GG-CNN, GR-ConvNet); 0 scores them on grasp pixels only; in
    between, the zeros around the grasps (a few percent of the pixels are grasps) no longer outweigh
    the openings on them.
    """
    fn = F.smooth_l1_loss if kind == "smooth_l1" else F.mse_loss
    on_grasps = target[:, 0:1] > 0 if grasp_pixels is None else grasp_pixels
    weight = torch.where(on_grasps, 1.0, float(off_grasp_weight))
    # Clamped, not branched on: with no weight at all (no grasp pixels, weight 0) the term is 0.
    total_weight = weight.sum().clamp_min(1e-12)
    total = fn(pred[0].float(), target[:, 0:1])
    for i, p in enumerate(pred[1:], start=1):
        per_pixel = fn(p.float(), target[:, i : i + 1], reduction="none")
        total = total + (per_pixel * weight).sum() / total_weight
    return total


def unturned(maps: tuple[torch.Tensor, ...], k: int) -> tuple[torch.Tensor, ...]:
    """The maps (q, cos2, sin2, width; N x 1 x H x W) of an input turned by ``k`` quarter turns, in the
    unturned input's pixels and angles, as ``grasp.rotations.unturned`` turns them back: the pixels
    by ``-k`` quarter turns, the doubled angle's cos and sin negated for odd ``k``."""
    sign = -1.0 if k % 2 else 1.0
    return tuple(torch.rot90(m, -k, dims=(2, 3)) * (sign if name in ("cos2", "sin2") else 1.0)
                 for name, m in zip(MAP_NAMES, maps))


def turn_consistency_loss(pred: tuple[torch.Tensor, ...], turned_pred: tuple[torch.Tensor, ...], k: int) -> torch.Tensor:
    """How far the maps of the input turned by ``k`` quarter turns, turned back, are from the maps of
    the input itself: the mean squared difference, summed over the four maps (q, cos2, sin2, width).
    It asks for what averaging the turns at test time gives (peaks that every orientation agrees
    on) from one pass, on every pixel, grasps or not.
    """
    return sum((F.mse_loss(p.float(), back.float()) for p, back in zip(pred, unturned(turned_pred, k))),
               pred[0].new_zeros(()))


@torch.no_grad()
def turned_teacher_targets(teacher: torch.nn.Module, x: torch.Tensor, agreement: bool = True) -> torch.Tensor:
    """What the service's ``rotations=4`` makes of ``teacher`` on ``x``, as an N x 4 x H x W target:
    its maps over the four quarter turns, turned back and averaged (``grasp.rotations.average``),
    with Q times the turns' agreement on the angle where ``agreement`` (``grasp.maps``: the averaged
    angle vector's length over the views' mean length, per pixel, unsmoothed), which is what the
    service ranks the peaks by. Learning it asks one pass for the four turns' peaks."""
    views = [unturned(teacher(torch.rot90(x, k, dims=(2, 3))), k) for k in range(4)]
    q, cos2, sin2, width = (torch.stack([v[i].float() for v in views]).mean(0) for i in range(4))
    if agreement:
        view_length = torch.stack([torch.hypot(v[1].float(), v[2].float()) for v in views]).mean(0)
        q = q * torch.where(view_length > 0, torch.hypot(cos2, sin2) / view_length.clamp_min(1e-12), 0.0).clamp(max=1.0)
    return torch.cat([q, cos2, sin2, width], dim=1)


def checkpoint_config(cfg: TrainConfig, extra: dict) -> dict:
    """The config stored next to the weights: enough to rebuild the model and to say how it was made."""
    return {
        "arch": cfg.arch,
        "model": cfg.model,
        "width_scale": WIDTH_SCALE,
        "input_size": cfg.input_size,
        "normalisation": NORMALISATION,
        "channels": list(CHANNELS),
        "training": cfg.to_dict(),
        "data": [f"{d.kind}:{d.root}" for d in cfg.data],
        **extra,
    }


def _weighted_options(overrides: dict) -> dict:
    """The model options the weights depend on (all but PARAMETER_FREE_OPTIONS)."""
    return {key: value for key, value in overrides.items() if key not in PARAMETER_FREE_OPTIONS}


def _with_start_options(cfg: TrainConfig) -> TrainConfig:
    """A fine-tune keeps its starting weights' parameter-free options (activation, head padding)
    unless the config names them: weights trained with SiLU (the shipped model's) would otherwise
    be fine-tuned as the default Mish."""
    if not cfg.init_weights:
        return cfg
    try:
        start = read_checkpoint_config(cfg.init_weights).get("model", {})
    except FileNotFoundError:  # _initial_model says what is missing
        return cfg
    inherited = {key: start[key] for key in PARAMETER_FREE_OPTIONS if key in start and key not in cfg.model}
    return replace(cfg, model={**cfg.model, **inherited}) if inherited else cfg


def _initial_model(cfg: TrainConfig) -> torch.nn.Module:
    """A fresh model, or the weights of ``cfg.init_weights`` (fine-tuning) when its architecture matches."""
    model = build_model(cfg.arch, **cfg.model)
    if not cfg.init_weights:
        return model
    start, config = load_checkpoint(cfg.init_weights)
    # A fine-tune may change the parameter-free options (the rest must match).
    if config["arch"] != cfg.arch or _weighted_options(config.get("model", {})) != _weighted_options(cfg.model):
        raise ValueError(f"init_weights {cfg.init_weights} is a {config['arch']} {config.get('model', {})}, "
                         f"not the configured {cfg.arch} {cfg.model}")
    model.load_state_dict(start.state_dict())
    return model


def train(cfg: TrainConfig, rt: Runtime | None = None) -> dict:
    """Train one model into ``cfg.out_dir``; the summary (best validation accuracy and its epoch)."""
    rt = rt or init_runtime()
    cfg = _with_start_options(cfg)
    seed_everything(cfg.seed)
    out = Path(cfg.out_dir)
    if rt.main:
        out.mkdir(parents=True, exist_ok=True)

    train_set, val_set, split_info = build_split_datasets(cfg)
    for line in split_info:
        _say(rt, f"data {line}")
    loader, sampler = _train_loader(train_set, cfg, rt)

    model = _initial_model(cfg).to(rt.device)
    optimiser = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=cfg.epochs)
    state_path = out / "state.pt"
    progress = {"epoch": 0, "best_accuracy": -1.0, "best_epoch": -1, "stale": 0}
    if cfg.resume and state_path.exists():
        progress = _load_state(state_path, model, optimiser, scheduler, rt.device)
        _say(rt, f"resumed from {state_path} at epoch {progress['epoch']}")
    net = torch.nn.parallel.DistributedDataParallel(model) if rt.distributed else model
    precision = mixed_precision(cfg, rt.device)
    teacher = load_checkpoint(cfg.teacher_weights)[0].to(rt.device).eval().requires_grad_(False) \
        if cfg.distil_weight > 0 else None

    for epoch in range(progress["epoch"], cfg.epochs):
        started = time.perf_counter()
        if sampler is not None:
            sampler.set_epoch(epoch)
        if cfg.augment_every_epoch:
            train_set.set_epoch(epoch)  # per-epoch augmentation, deterministic by seed
        train_loss = _train_one_epoch(net, loader, optimiser, precision, cfg, rt, f"epoch {epoch + 1}/{cfg.epochs}",
                                      teacher)
        scheduler.step()
        val_accuracy, val_n = accuracy_on(model, val_set, rt.device, batch_size=cfg.batch_size,
                                          rank=rt.rank, world=rt.world)

        improved = val_accuracy > progress["best_accuracy"]
        progress["epoch"] = epoch + 1
        if improved:
            progress.update(best_accuracy=val_accuracy, best_epoch=epoch + 1, stale=0)
        else:
            progress["stale"] += 1
        record = {
            "epoch": epoch + 1,
            "train_loss": round(train_loss, 6),
            "val_accuracy": round(val_accuracy, 4),
            "val_n": val_n,
            "lr": scheduler.get_last_lr()[0],
            "seconds": round(time.perf_counter() - started, 1),
        }
        if rt.main:
            _write_checkpoints(out, cfg, model, {"metrics": record, "split": split_info}, improved)
            _save_state(state_path, model, optimiser, scheduler, progress)
            with (out / "metrics.jsonl").open("a") as fh:
                fh.write(json.dumps(record) + "\n")
        _say(rt, f"epoch {epoch + 1}/{cfg.epochs} loss {train_loss:.4f} val_acc {val_accuracy:.3f} (n={val_n}) "
                 f"best {progress['best_accuracy']:.3f}@{progress['best_epoch']} {record['seconds']}s")
        if progress["stale"] >= cfg.patience:
            _say(rt, f"early stop: no better validation accuracy for {cfg.patience} epochs")
            break

    summary = {"out_dir": str(out), "epochs_run": progress["epoch"], "best_accuracy": progress["best_accuracy"],
               "best_epoch": progress["best_epoch"], "split": split_info}
    if rt.main:
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
    if rt.distributed:
        dist.barrier()
    return summary


def _say(rt: Runtime, message: str) -> None:
    """Progress on stderr, from rank 0 only (stdout carries the JSON summary)."""
    if rt.main:
        print(message, file=sys.stderr, flush=True)


def _train_loader(train_set, cfg: TrainConfig, rt: Runtime) -> tuple[DataLoader, DistributedSampler | None]:
    """Shuffled batches, seeded; under torchrun each rank draws its own shard."""
    sampler = DistributedSampler(train_set, rt.world, rt.rank, shuffle=True, seed=cfg.seed) if rt.distributed else None
    loader = DataLoader(
        train_set,
        batch_size=cfg.batch_size,
        shuffle=sampler is None,
        sampler=sampler,
        num_workers=cfg.workers,
        drop_last=len(train_set) > cfg.batch_size * rt.world,
        generator=torch.Generator().manual_seed(cfg.seed),
        # Not persistent: a worker keeps the dataset as it was when it started, so persistent ones
        # would never see set_epoch and every epoch would repeat the first one's augmentations.
        persistent_workers=False,
    )
    return loader, sampler


@dataclass
class Precision:
    """How the forward pass runs: autocast on CUDA when ``amp`` is on, float32 elsewhere."""

    enabled: bool
    dtype: torch.dtype
    scaler: torch.amp.GradScaler  # loss scaling, needed by float16 only


def mixed_precision(cfg: TrainConfig, device: torch.device) -> Precision:
    enabled = cfg.amp and device.type == "cuda"
    dtype = torch.bfloat16 if enabled and torch.cuda.is_bf16_supported() else torch.float16
    return Precision(enabled, dtype, torch.amp.GradScaler("cuda", enabled=enabled and dtype == torch.float16))


def _train_one_epoch(net: torch.nn.Module, loader: DataLoader, optimiser, precision: Precision, cfg: TrainConfig,
                     rt: Runtime, title: str, teacher: torch.nn.Module | None = None) -> float:
    """One pass over the loader (at most ``max_batches_per_epoch`` batches); the mean loss over all ranks.
    With a ``teacher``, the loss is ``1 - distil_weight`` of the labels' and ``distil_weight`` of the
    teacher's turned targets' (weighed on the labels' grasp pixels as the labels are)."""
    net.train()
    total, count = 0.0, 0
    limit = cfg.max_batches_per_epoch or len(loader)
    bar = tqdm(loader, total=min(limit, len(loader)), desc=title, disable=not rt.main, leave=False, file=sys.stderr)
    for step, (x, y, _) in enumerate(bar):
        if step >= limit:
            break
        x, y = x.to(rt.device, non_blocking=True), y.to(rt.device, non_blocking=True)
        with torch.autocast(rt.device.type, dtype=precision.dtype, enabled=precision.enabled):
            if cfg.turn_consistency > 0:
                k = 1 + step % 3  # every quarter turn in turn, no random draw
                both = net(torch.cat([x, torch.rot90(x, k, dims=(2, 3))]))
                pred = tuple(p[: len(x)] for p in both)
                loss = grasp_loss(pred, y, cfg.loss, cfg.off_grasp_weight)
                loss = loss + cfg.turn_consistency * turn_consistency_loss(pred, tuple(p[len(x):] for p in both), k)
            elif teacher is not None:
                pred = net(x)
                taught = grasp_loss(pred, turned_teacher_targets(teacher, x, cfg.distil_agreement), cfg.loss, cfg.off_grasp_weight,
                                    grasp_pixels=y[:, 0:1] > 0)
                loss = (1 - cfg.distil_weight) * grasp_loss(pred, y, cfg.loss, cfg.off_grasp_weight) \
                    + cfg.distil_weight * taught
            else:
                loss = grasp_loss(net(x), y, cfg.loss, cfg.off_grasp_weight)
        optimiser.zero_grad(set_to_none=True)
        precision.scaler.scale(loss).backward()
        precision.scaler.unscale_(optimiser)
        torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip)
        precision.scaler.step(optimiser)
        precision.scaler.update()
        total += loss.item() * len(x)
        count += len(x)
        bar.set_postfix(loss=f"{total / count:.4f}")
    return _mean_over_ranks(total, count, rt)


def _write_checkpoints(out: Path, cfg: TrainConfig, model: torch.nn.Module, meta: dict, improved: bool) -> None:
    """last (always), best (when validation improved), epoch<N> (with ``keep_every_epoch``)."""
    config = checkpoint_config(cfg, meta)
    if improved:
        save_checkpoint(out / "best", model, config)
    save_checkpoint(out / "last", model, config)
    if cfg.keep_every_epoch:
        save_checkpoint(out / f"epoch{meta['metrics']['epoch']}", model, config)


def _save_state(path: Path, model, optimiser, scheduler, progress: dict) -> None:
    """Everything --resume needs to go on as if never stopped, the torch RNG included."""
    torch.save({"model": model.state_dict(), "optimiser": optimiser.state_dict(), "scheduler": scheduler.state_dict(),
                "progress": progress, "torch_rng": torch.get_rng_state()}, path)


def _load_state(path: Path, model, optimiser, scheduler, device: torch.device) -> dict:
    """Restore what ``_save_state`` wrote; the progress (epochs done, best so far)."""
    saved = torch.load(path, map_location=device, weights_only=True)
    model.load_state_dict(saved["model"])
    optimiser.load_state_dict(saved["optimiser"])
    scheduler.load_state_dict(saved["scheduler"])
    torch.set_rng_state(saved["torch_rng"])
    return saved["progress"]


def _mean_over_ranks(total: float, count: int, rt: Runtime) -> float:
    if rt.distributed:
        t = torch.tensor([total, float(count)], dtype=torch.float64)
        dist.all_reduce(t)
        total, count = t.tolist()
    return total / max(count, 1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.train", description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", help="TOML file (see training/configs/)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key, e.g. --set epochs=2 --set data.0.root=DIR")
    parser.add_argument("--resume", action="store_true", help="continue from out_dir/state.pt")
    parser.add_argument("--all-folds", action="store_true",
                        help="train one model per test fold into out_dir/fold<k> (for the 5-fold tables)")
    args = parser.parse_args(argv)
    try:
        cfg = load_config(args.config, args.set + (["resume=true"] if args.resume else []))
        folds = range(cfg.folds) if args.all_folds else [cfg.fold]
        base = cfg.out_dir
        rt = init_runtime()
        for fold in folds:
            if args.all_folds:
                cfg.fold, cfg.out_dir = fold, str(Path(base) / f"fold{fold}")
            summary = train(cfg, rt)
            if rt.main:
                print(json.dumps(summary))
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    sys.exit(main())
