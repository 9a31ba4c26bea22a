"""From a PyTorch model's four output maps to ranked grasps, and the top-1 accuracy on a dataset.

The decoding itself is grasp.maps.decode, the same code the service runs on onnxruntime outputs.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.distributed as dist

from grasp.inputs import make_input
from grasp.maps import GraspMaps, decode
from grasp.metric import grasp_success
from grasp.rotations import average, turned, turns_for, unturned


def to_maps(outputs: tuple[torch.Tensor, ...]) -> list[GraspMaps]:
    """(q, cos2, sin2, width) tensors of N x 1 x H x W -> one GraspMaps of float32 arrays per image."""
    arrays = [o.detach().float().cpu().numpy()[:, 0] for o in outputs]
    return [GraspMaps(*(a[i] for a in arrays)) for i in range(arrays[0].shape[0])]


@torch.no_grad()
def evaluate_items(model: torch.nn.Module, dataset, device: torch.device, batch_size: int = 16,
                   indices: list[int] | None = None, top_k: int = 1, change_input=None,
                   rotations: int = 1) -> list[dict]:
    """Per image: its index, the top-1 grasp (or None) and whether it is correct under the metric,
    the first ``top_k`` decoded grasps (best first) and the ground truth, both in the view's pixels.

    `dataset.view(i)` gives the image and its ground truth in the network's pixels; each image is
    read once, and the input is built by grasp.inputs.make_input as everywhere else;
    ``change_input`` (4 x H x W array -> array) alters it on purpose (training.probe); ``rotations``
    4 averages the maps over the input's quarter turns, as the service's ``rotations`` does.
    """
    model.eval()
    indices = list(range(len(dataset))) if indices is None else indices
    turns = turns_for(rotations)
    results = []
    for start in range(0, len(indices), batch_size):
        chunk = indices[start : start + batch_size]
        views = [dataset.view(i) for i in chunk]
        inputs = [make_input(v.rgb, v.depth) for v in views]
        if change_input is not None:
            inputs = [change_input(a) for a in inputs]
        per_turn = [to_maps(model(torch.stack([torch.from_numpy(turned(a, k)) for a in inputs]).to(device)))
                    for k in turns]
        maps = [average([unturned(turn[n], k) for k, turn in zip(turns, per_turn)]) for n in range(len(inputs))]
        for i, view, grasps in zip(chunk, views, (decode(m, top_k=top_k) for m in maps)):
            best = grasps[0] if grasps else None
            ok = best is not None and grasp_success(best, view.grasps)
            results.append({"index": i, "grasp": best, "correct": bool(ok), "grasps": grasps,
                            "truth": view.grasps})
    return results


def accuracy_on(model: torch.nn.Module, dataset, device: torch.device, batch_size: int = 16,
                rank: int = 0, world: int = 1) -> tuple[float, int]:
    """Top-1 accuracy over `dataset`, sharded across a torchrun group and summed back."""
    if dataset is None or len(dataset) == 0:
        return 0.0, 0
    mine = list(range(rank, len(dataset), world))
    items = evaluate_items(model, dataset, device, batch_size, mine)
    counts = np.array([sum(r["correct"] for r in items), len(items)], dtype=np.float64)
    if world > 1:
        t = torch.from_numpy(counts)
        dist.all_reduce(t)
        counts = t.numpy()
    return float(counts[0] / max(counts[1], 1)), int(counts[1])
