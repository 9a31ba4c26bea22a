"""Checkpoints: state_dict + JSON config, exact round trip, clear failures."""
import hashlib
import json

import pytest
import torch

from grasp.constants import WIDTH_SCALE
from training.checkpoint import (
    checkpoint_paths,
    config_hash,
    file_sha256,
    load_checkpoint,
    save_checkpoint,
)
from training.model import build_model


def _config(arch="cffgn", **extra):
    return {"arch": arch, "model": {}, "width_scale": WIDTH_SCALE, "input_size": [224, 224],
            "normalisation": "depth - mean clipped to [-1, 1]; rgb / 255 - mean", **extra}


def _trained(arch="cffgn", **overrides):
    """A model whose weights and BN statistics differ from a fresh one."""
    torch.manual_seed(0)
    model = build_model(arch, **overrides)
    model.train()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.01 * torch.randn_like(p))
        model(torch.randn(2, 4, 64, 64))  # updates BN running statistics
    return model.eval()


def _outputs(model, x):
    with torch.no_grad():
        return model.eval()(x)


@pytest.mark.parametrize("arch", ["cffgn", "baseline+mcdm", "ggcnn", "grconvnet"])
def test_round_trip_gives_identical_outputs(arch, tmp_path):
    model = _trained(arch)
    pt, js = save_checkpoint(tmp_path / "run" / "best", model, _config(arch, epoch=12, val_accuracy=0.93))
    assert (pt, js) == (tmp_path / "run" / "best.pt", tmp_path / "run" / "best.json")
    x = torch.randn(1, 4, 96, 128)
    expected = _outputs(model, x)
    for path in (pt, js, tmp_path / "run" / "best"):
        loaded, config = load_checkpoint(path)
        assert not loaded.training
        for e, g in zip(expected, _outputs(loaded, x)):
            assert torch.equal(e, g)
        assert config["epoch"] == 12 and config["val_accuracy"] == 0.93  # extra keys kept
        assert config["arch"] == arch and config["width_scale"] == WIDTH_SCALE
        assert config["weights_sha256"] == file_sha256(pt)


def test_overrides_rebuild_the_exact_model(tmp_path):
    overrides = {"decoder_channels": (32, 16), "dropout": 0.1, "use_cbam": False}
    model = _trained("cffgn", **overrides)
    save_checkpoint(tmp_path / "m", model, _config(model=overrides))
    loaded, config = load_checkpoint(tmp_path / "m.pt")
    assert loaded.config == model.config
    assert json.loads((tmp_path / "m.json").read_text())["model"]["decoder_channels"] == [32, 16]


def test_weights_file_is_a_plain_state_dict(tmp_path):
    model = _trained()
    pt, _ = save_checkpoint(tmp_path / "m", model, _config())
    state = torch.load(pt, weights_only=True)
    assert isinstance(state, dict) and set(state) == set(model.state_dict())
    assert all(isinstance(v, torch.Tensor) for v in state.values())


def test_wrapped_model_is_saved_without_the_wrapper_prefix(tmp_path):
    model = _trained("ggcnn")
    pt, _ = save_checkpoint(tmp_path / "m", torch.nn.DataParallel(model), _config("ggcnn"))
    assert set(torch.load(pt, weights_only=True)) == set(model.state_dict())
    loaded, _ = load_checkpoint(pt)
    x = torch.randn(1, 4, 64, 64)
    assert all(torch.equal(a, b) for a, b in zip(_outputs(model, x), _outputs(loaded, x)))


def test_directory_stem_uses_the_architecture_name(tmp_path):
    pt, js = save_checkpoint(tmp_path, _trained("ggcnn"), _config("ggcnn"))
    assert (pt.name, js.name) == ("ggcnn.pt", "ggcnn.json")


def test_save_fills_defaults_and_rejects_incomplete_or_wrong_configs(tmp_path):
    model = _trained()
    _, js = save_checkpoint(tmp_path / "a", model, {"arch": "cffgn", "input_size": 224, "normalisation": "x"})
    saved = json.loads(js.read_text())
    assert saved["model"] == {} and saved["width_scale"] == WIDTH_SCALE
    with pytest.raises(ValueError, match="lacks.*input_size"):
        save_checkpoint(tmp_path / "b", model, {"arch": "cffgn", "normalisation": "x"})
    with pytest.raises(ValueError, match="does not fit"):
        save_checkpoint(tmp_path / "c", model, _config("baseline"))
    with pytest.raises(ValueError, match="unknown architecture"):
        save_checkpoint(tmp_path / "d", model, _config("cffgn-xl"))
    with pytest.raises(ValueError, match="JSON"):
        save_checkpoint(tmp_path / "e", model, _config(output_dir=tmp_path))
    assert not list(tmp_path.glob("[bcde].*"))  # nothing half-written


def test_unknown_architecture_fails_clearly(tmp_path):
    _, js = save_checkpoint(tmp_path / "m", _trained(), _config())
    config = json.loads(js.read_text())
    js.write_text(json.dumps({**config, "arch": "cffgn-xl"}))
    with pytest.raises(ValueError, match="unknown architecture 'cffgn-xl'; known: cffgn"):
        load_checkpoint(js)


def _rewrite_weights(pt, js, state):
    torch.save(state, pt)
    config = json.loads(js.read_text())
    js.write_text(json.dumps({**config, "weights_sha256": file_sha256(pt)}))


def test_missing_and_unexpected_keys_fail_clearly(tmp_path):
    pt, js = save_checkpoint(tmp_path / "m", _trained(), _config())
    state = torch.load(pt, weights_only=True)
    state["extra.weight"] = state.pop("heads.maps.weight")
    _rewrite_weights(pt, js, state)
    with pytest.raises(ValueError, match=r"missing keys \['heads.maps.weight'\].*unexpected keys \['extra.weight'\]"):
        load_checkpoint(pt)


def test_shape_mismatch_fails_clearly(tmp_path):
    pt, js = save_checkpoint(tmp_path / "m", _trained(), _config())
    config = json.loads(js.read_text())
    js.write_text(json.dumps({**config, "model": {"decoder_channels": [32, 16]}}))
    with pytest.raises(ValueError, match=r"shape mismatches \['decoder.0.conv.1.weight: file \(40, 64, 1, 1\) vs model \(32"):
        load_checkpoint(pt)


def test_weights_that_do_not_match_the_recorded_hash_fail(tmp_path):
    pt, js = save_checkpoint(tmp_path / "m", _trained(), _config())
    torch.save(build_model("cffgn").state_dict(), pt)  # other weights, same keys
    with pytest.raises(ValueError, match="sha256"):
        load_checkpoint(js)


def test_missing_files_and_bad_json(tmp_path):
    with pytest.raises(FileNotFoundError, match="m.json"):
        load_checkpoint(tmp_path / "m.pt")
    pt, js = save_checkpoint(tmp_path / "m", _trained(), _config())
    pt.unlink()
    with pytest.raises(FileNotFoundError, match="m.pt"):
        load_checkpoint(js)
    js.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_checkpoint(js)
    js.write_text(json.dumps({"arch": "cffgn"}))
    with pytest.raises(ValueError, match="lacks"):
        load_checkpoint(js)


def test_pickled_model_is_refused(tmp_path):
    pt, js = save_checkpoint(tmp_path / "m", _trained("ggcnn"), _config("ggcnn"))
    torch.save(build_model("ggcnn"), pt)  # a whole pickled module, not a state_dict
    config = json.loads(js.read_text())
    config.pop("weights_sha256")
    js.write_text(json.dumps(config))
    with pytest.raises(ValueError, match="not a loadable state_dict"):
        load_checkpoint(pt)


def test_hash_helpers(tmp_path):
    f = tmp_path / "blob"
    f.write_bytes(b"cffgn" * 1000)
    assert file_sha256(f) == hashlib.sha256(b"cffgn" * 1000).hexdigest()
    assert config_hash({"a": 1, "b": [1, 2]}) == config_hash({"b": [1, 2], "a": 1})
    assert config_hash({"a": 1}) != config_hash({"a": 2})
    assert checkpoint_paths("x/y.json") == checkpoint_paths("x/y") == checkpoint_paths("x/y.pt")
