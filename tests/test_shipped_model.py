"""The model the repository ships: its checkpoint loads, its ONNX is that checkpoint, it grasps."""
import json
import tomllib

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from grasp.inputs import make_input
from service.settings import DEFAULT_MODEL
from training.checkpoint import file_sha256, load_checkpoint
from training.config import load_config
from training.evaluate import main as evaluate_main
from training.soup import member_checkpoint, read_recipe
from training.synthetic import generate_dataset
from tests.support.paths import REPO_ROOT

ONNX = DEFAULT_MODEL
CHECKPOINT = DEFAULT_MODEL.with_suffix(".pt")
LOG = DEFAULT_MODEL.with_name(f"{DEFAULT_MODEL.stem}-metrics.jsonl")
STAGE2 = REPO_ROOT / "training" / "configs" / "synthetic-soup.toml"
RECIPE = REPO_ROOT / "training" / "configs" / "synthetic-silu-soup.toml"  # stage 3, the last


@pytest.fixture(scope="module")
def shipped():
    model, config = load_checkpoint(CHECKPOINT)
    return model, config


def test_checkpoint_is_cffgn_trained_on_synthetic_scenes_only(shipped):
    model, config = shipped
    assert config["arch"] == "cffgn"
    assert 101_900 <= sum(p.numel() for p in model.parameters()) <= 106_100
    assert config["data"] and all(d.startswith("cornell:data/synthetic") for d in config["data"])
    assert config["width_scale"] == 150.0


def test_checkpoint_is_the_soup_of_the_shipped_recipe(shipped):
    # models/README.md says make train-shipped remakes it: the last recipe must name exactly its
    # members, each a SiLU fine-tune of stage 2's soup, whose 13 members the training log lists, and
    # every member's training config must be one training accepts.
    model, config = shipped
    recipe, stage2 = read_recipe(RECIPE), read_recipe(STAGE2)
    members = config["soup"]["members"]
    assert [(m["name"], m["set"]) for m in members] == [(m["name"], m.get("set", [])) for m in recipe["member"]]
    assert [m["path"] for m in members] == [str(member_checkpoint(recipe, m)) for m in recipe["member"]]
    assert all(len(m["weights_sha256"]) == 64 for m in members) and "warning" not in config["soup"]
    # The recipe's own model options: SiLU from the members, replicate-padded heads from the recipe.
    assert config["model"] == {"activation": "silu", "head_padding": "replicate"} == {
        "activation": "silu", **recipe["model"]}
    assert model.config.activation == "silu" and model.heads.maps.padding_mode == "replicate"
    log = [json.loads(line) for line in LOG.read_text().splitlines()]
    named = lambda stage: list(dict.fromkeys(r["member"] for r in log if r["stage"] == stage))
    assert {r["stage"] for r in log} == {1, 2, 3}
    assert named(2) == [m["name"] for m in stage2["member"]] and named(3) == [m["name"] for m in recipe["member"]]
    base = tomllib.loads((REPO_ROOT / recipe["base"]).read_text())
    assert base["init_weights"] == "runs/synthetic/best.pt" and base["depth_tilt_m"] == 0.8 and base["colour_jitter"] == 0.3
    assert "init_weights=runs/soup/mean.pt" in recipe["set"]
    for stage, epochs in [(stage2, 6), (recipe, 3)]:  # the earlier weights are not in a clone: an existing file
        for member in stage["member"]:
            cfg = load_config(REPO_ROOT / stage["base"], [*stage["set"], *member.get("set", []), f"init_weights={CHECKPOINT}"])
            assert cfg.depth_tilt_m == 0.8 and cfg.epochs == epochs
            assert cfg.model.get("activation", "mish") == ("silu" if stage is recipe else "mish")


def test_onnx_is_the_checkpoint(shipped):
    meta = {p.key: p.value for p in onnx.load(str(ONNX)).metadata_props}
    assert meta["weights_sha256"] == file_sha256(CHECKPOINT)
    assert meta["architecture"] == "cffgn" and meta["input_channels"] == "depth,r,g,b"
    assert float(meta["width_scale"]) == 150.0


def test_onnx_runs_the_heads_folded_below_the_last_resize(shipped):
    # export.fold: the last bilinear x2 goes into the heads' convolution (replicate padding, 16
    # phase channels, DepthToSpace); test_onnx_matches_pytorch_on_a_scene checks the maps.
    nodes = onnx.load(str(ONNX)).graph.node
    assert [n.op_type for n in nodes].count("DepthToSpace") == 1
    assert [a.s for n in nodes if n.op_type == "Pad" for a in n.attribute if a.name == "mode"] == [b"edge"]


def test_onnx_matches_pytorch_on_a_scene(shipped, tmp_path):
    from training.data.cornell import CornellDataset

    generate_dataset(tmp_path, 1, 77, "cornell", 1, 2, 1, None)
    sample = CornellDataset(tmp_path)[0]
    x = make_input(sample.rgb[128:352, 208:432], sample.depth[128:352, 208:432])[None]
    model, _ = shipped
    with torch.no_grad():
        expected = [t.numpy() for t in model.eval()(torch.from_numpy(x))]
    session = ort.InferenceSession(str(ONNX), providers=["CPUExecutionProvider"])
    got = session.run(None, {"rgbd": x})
    assert max(float(np.abs(a - b).max()) for a, b in zip(got, expected)) < 1e-4


def test_it_grasps_synthetic_scenes_it_never_saw(tmp_path, capsys):
    # Seed 901 is not the training seed (1): these scenes were never seen. Measured: 10 of these 12
    # (85 % of 40 such scenes); an untrained cffgn scores 0 of 12 and 0 of 40.
    generate_dataset(tmp_path, 12, 901, "cornell", 1, 1, 1, None)
    assert evaluate_main(["--weights", str(CHECKPOINT), "--dataset", "synthetic", "--root", str(tmp_path),
                          "--all", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["n"] == 12 and result["accuracy"] >= 0.5


@pytest.mark.parametrize("rotations, at_least", [(1, 36), (4, 42)])
def test_real_cornell_development_set(sample_data, capsys, rotations, at_least):
    # The 49 real images of 12 objects that chose the stage-2 recipe (never trained on). Measured:
    # 39 of 49 (79.6 %); the model before the depth-tilt stage scored 32 of 49, and the bound
    # sits between them, so a regression to it fails here. With the four quarter turns averaged
    # (peaks ranked by Q x the turns' agreement on the angle): 44 of 49; the bound is above the
    # plain 39, so turns that stopped helping fail here.
    dev = sample_data / "cornell-dev"
    if not dev.is_dir():
        pytest.skip(f"{dev} is not there")
    objects = CHECKPOINT.parents[1] / "training" / "data" / "cornell-01-objects.txt"
    assert evaluate_main(["--weights", str(CHECKPOINT), "--dataset", "cornell", "--root", str(dev), "--all",
                          "--objects", str(objects), "--rotations", str(rotations), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["n"] == 49 and result["rotations"] == rotations and result["accuracy"] >= at_least / 49


def test_real_samples_are_scored(sample_data, capsys):
    assert evaluate_main(["--weights", str(CHECKPOINT), "--dataset", "cornell",
                          "--root", str(sample_data / "cornell"), "--all", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["n"] == 2 and result["trained_on"] == ["cornell:data/synthetic"]


@pytest.mark.parametrize("rotations, at_least", [(1, 33), ("auto", 39)])
def test_real_cornell_images_posted_as_they_are(sample_data, rotations, at_least):
    # What a client gets posting the 49 development images with no ROI: roi=peak, the 224 x 224
    # window around a first look's top grasp, checks on. Measured: 36 of 49 in one pass, 41 with
    # the default rotations=auto (four turns at this size; the centred square gave 34 and 38): the
    # bound on auto fails a default that stopped turning such windows or went back to the centre.
    from grasp.checks import Gripper
    from grasp.metric import grasp_success
    from service.pipeline import predict_checked
    from service.runner import GraspRunner
    from service.schemas import GraspOptions
    from training.data.cornell import CornellDataset

    dev = sample_data / "cornell-dev" / "01"
    if not dev.is_dir():
        pytest.skip(f"{dev} is not there")
    runner, images = GraspRunner(ONNX, threads=1), CornellDataset(dev)
    correct = 0
    for i in range(len(images)):
        image = images[i]
        result = predict_checked(runner, image.rgb, image.depth, GraspOptions(maps="none", rotations=rotations),
                                 Gripper())
        correct += bool(result.grasps) and grasp_success(result.grasps[0][0], image.grasps)
    assert len(images) == 49 and correct >= at_least


def sound_real_frames(sample_data, factor: float, with_intrinsics: bool, approach: str = "camera") -> int:
    """How many of the real camera frames (resampled by ``factor``) get a physically sound top grasp
    from POST /grasp's defaults, checks on, posted with or without their intrinsics (judged with them)."""
    from bench.realcam import judge, read_frames, resampled
    from grasp.checks import Gripper
    from service.pipeline import predict_checked
    from service.runner import GraspRunner
    from service.schemas import GraspOptions

    root = sample_data / "realcam"
    if not root.is_dir():
        pytest.skip(f"{root} is not there")
    runner, gripper = GraspRunner(ONNX, threads=1), Gripper()
    sound = 0
    for frame in read_frames(root):
        frame = frame if factor == 1.0 else resampled(frame, factor)
        k = frame.intrinsics
        camera = dict(fx=k.fx, fy=k.fy, cx=k.cx, cy=k.cy) if with_intrinsics else {}
        result = predict_checked(runner, frame.rgb, frame.depth,
                                 GraspOptions(maps="none", approach=approach, **camera), gripper)
        sound += judge(result.grasps[0][0] if result.grasps else None, frame, gripper, approach).sound
    return sound


@pytest.mark.parametrize("factor, approach, at_least", [(1.0, "camera", 15), (2.0, "camera", 14), (1.0, "table", 16)])
def test_real_camera_frames_posted_with_their_intrinsics(sample_data, factor, approach, at_least):
    # What a robot gets posting its frames with the intrinsics and no ROI: the square around the
    # objects found in the depth at the training pixels per metre (roi=auto&size=auto), checks on.
    # Measured: 16 of 19 sound top grasps at the frames' own resolution and 16 as a camera of twice
    # the resolution sees them; the old default (the centred 224 x 224 square) 15 and 4: the bound at
    # twice the resolution fails a default that fell back to the centred square. Checked and judged
    # for the pose from above the table: 17 (16 with heights along the optical axis, as before).
    assert sound_real_frames(sample_data, factor, with_intrinsics=True, approach=approach) >= at_least


@pytest.mark.parametrize("factor, at_least", [(1.0, 13), (2.0, 11)])
def test_real_camera_frames_posted_without_their_intrinsics(sample_data, factor, at_least):
    # A client that sends no intrinsics gets roi=peak with the checks in pixels; judged with the
    # intrinsics. Measured: 15 of 19 at the frames' own resolution and 13 at twice it (its windows
    # scaled by the width over 640); fixed 224 and 320 windows gave 8 at twice the resolution.
    assert sound_real_frames(sample_data, factor, with_intrinsics=False) >= at_least
