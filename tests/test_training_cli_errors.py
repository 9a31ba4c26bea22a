"""Bad input to the training command-line tools: one `error:` line and exit 2, before any work starts."""
import json
import re

import pytest

from training.config import DataSource, TrainConfig, load_config, validate
from training.data.splits import make_split
from training.evaluate import main as evaluate_main
from training.selection import main as selection_main
from training.synthetic.__main__ import build_parser, main as synthetic_main
from training.train import main as train_main
from tests.support.paths import REPO_ROOT

CORNELL = str(REPO_ROOT / "training/configs/cornell.toml")  # one [[data]] table, epochs = 200


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    return err


@pytest.mark.parametrize("setting, message", [
    ("epochs=abc", "epochs must be a whole number, got 'abc'"),
    ("epochs=1.5", "epochs must be a whole number, got 1.5"),
    ("epochs=true", "epochs must be a whole number, got True"),
    ("lr=abc", "lr must be a number, got 'abc'"),
    ("amp=1", "amp must be true or false, got 1"),
    ("arch=3", "arch must be a string, got 3"),
    ("model=3", "model must be a table, got 3"),
    ("data.0.kind=5", "data.0.kind must be a string, got 5"),
    ("data.0.options=3", "data.0.options must be a table, got 3"),
    ("data.3.root=/x", "--set data.3.root: data has no entry '3'; its entries: [0]"),
    ("data.x.root=/x", "--set data.x.root: data has no entry 'x'"),
    ("epochs.x=1", "--set epochs.x: epochs is 200, not a table"),
    ("max_batches_per_epoch=-1", "max_batches_per_epoch must be 0 (the whole training set) or more, got -1"),
])
def test_train_refuses_a_bad_set_with_one_error_line(setting, message, capsys):
    # The config is refused before any data is opened (cornell.toml's data/cornell need not exist).
    assert train_main(["--config", CORNELL, "--set", setting]) == 2
    assert message in _one_error_line(capsys)


def test_train_refuses_a_float_for_an_int_in_the_toml_file(tmp_path, capsys):
    config = tmp_path / "c.toml"
    config.write_text('epochs = 1.5\n[[data]]\nkind = "cornell"\nroot = "x"\n')
    assert train_main(["--config", str(config)]) == 2
    assert "epochs must be a whole number, got 1.5" in _one_error_line(capsys)


def test_set_data_without_a_config_says_what_is_needed(capsys):
    assert train_main(["--set", "data.0.root=X"]) == 2
    err = _one_error_line(capsys)
    assert "data must be a list of [[data]] tables (kind, root)" in err
    assert "--config" in err


def test_right_types_pass_and_floats_take_ints():
    cfg = load_config(CORNELL, ["lr=1", "max_batches_per_epoch=0", "max_rotation_deg=10", "data.0.root=/elsewhere"])
    assert (cfg.lr, cfg.max_batches_per_epoch, cfg.data[0].root) == (1, 0, "/elsewhere")


def test_validate_checks_types_of_a_config_built_in_code():
    with pytest.raises(ValueError, match="batch_size must be a whole number, got '4'"):
        validate(TrainConfig(batch_size="4", data=[DataSource("cornell", "x")]))
    with pytest.raises(ValueError, match="data.0.root must be a string"):
        validate(TrainConfig(data=[DataSource("cornell", None)]))


@pytest.mark.parametrize("option", ["--report", "--misses"])
@pytest.mark.parametrize("below", [False, True])
def test_evaluate_refuses_an_output_folder_it_cannot_make_before_evaluating(tmp_path, capsys, option, below):
    # Stand-in weights: were the model loaded (evaluation begun), the error would be about them.
    weights = tmp_path / "weights.pt"
    weights.write_text("not a checkpoint")
    in_the_way = tmp_path / "a_file"
    in_the_way.write_text("keep me")
    folder = in_the_way / "sub" if below else in_the_way
    assert evaluate_main(["--weights", str(weights), "--dataset", "synthetic", "--root", str(tmp_path), "--all",
                          option, str(folder)]) == 2
    assert f"error: {option} {folder}: cannot make this folder" in _one_error_line(capsys)
    assert in_the_way.read_text() == "keep me"


@pytest.mark.parametrize("images", [[1, 2], ["a"], {"name": "x"}, "ab"])
def test_selection_refuses_images_that_are_not_a_list_of_objects(tmp_path, capsys, images):
    report = tmp_path / "report.json"
    report.write_text(json.dumps({"images": images}))
    assert selection_main([str(report), str(report)]) == 2
    assert "'images' must be a list of objects, one per image" in _one_error_line(capsys)


@pytest.mark.parametrize("argv, message", [
    (["--end-margin", "0.5"], "argument --end-margin: must be in [0, 0.5), got 0.5"),
    (["--end-margin", "-0.1"], "argument --end-margin: must be in [0, 0.5), got -0.1"),
    (["--end-margin", "nan"], "argument --end-margin: must be in [0, 0.5), got nan"),
    (["--coloured-tables", "1.5"], "argument --coloured-tables: must be in [0, 1], got 1.5"),
    (["--coloured-tables", "x"], "argument --coloured-tables: expected a number, got 'x'"),
])
def test_synthetic_refuses_out_of_range_options_before_generating(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as exit_info:
        synthetic_main(["--out", str(tmp_path / "out"), "--n", "1", *argv])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "scenes" not in err  # argparse's error, no progress bar
    assert not (tmp_path / "out").exists()


def test_synthetic_takes_the_ends_of_the_ranges():
    args = build_parser().parse_args(["--out", "x", "--n", "1", "--end-margin", "0.49", "--coloured-tables", "1",
                                      "--level-surround", "0"])
    assert (args.end_margin, args.coloured_tables, args.level_surround) == (0.49, 1.0, 0.0)


def test_the_split_line_quoted_in_the_training_doc_is_what_training_prints():
    """docs/training.md quotes the split a run on 20 scenes prints with the default recipe."""
    doc = (REPO_ROOT / "docs/training.md").read_text()
    quoted = re.search(r"for 20 scenes:\s*`([^`]+)`", doc).group(1)

    class TwentyScenes:
        object_ids = [None] * 20

        def __len__(self):
            return 20

    cfg = load_config(CORNELL)  # the recipe's folds, fold, seed and val_fraction
    split = make_split(TwentyScenes(), cfg.split, cfg.fold, cfg.folds, cfg.seed, cfg.val_fraction)
    assert quoted == split.describe() == "image-wise, fold 1/5, seed 0: 14 train, 2 val, 4 test"
