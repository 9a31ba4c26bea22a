"""training.evaluate's breakdown: kinds of miss, top-k, intervals, per-image results, --objects, --misses."""
import json
from pathlib import Path

import pytest

from grasp.rectangle import Grasp
from training.data.cornell import CornellDataset
from training.evaluate import analyse_top1, first_correct_rank, object_ids_for
from training.evaluate import main as evaluate_main
from training.synthetic import generate_dataset
from tests.support.paths import REPO_ROOT

SHIPPED = REPO_ROOT / "models/cffgn-synthetic.pt"
DEV_OBJECTS = REPO_ROOT / "training/data/cornell-01-objects.txt"
LABEL = Grasp(100, 100, 0.0, 40, 20)


def test_a_grasp_on_a_label_is_correct():
    found = analyse_top1(Grasp(102, 101, 0.1, 44, 22), [LABEL])
    assert found["kind"] == "correct" and found["best_iou"] > 0.7
    assert found["opening_ratio"] == pytest.approx(1.1) and found["distance_px"] == pytest.approx(2.2, abs=0.05)


def test_a_grasp_overlapping_a_label_at_the_wrong_angle_is_an_angle_miss():
    # Turned 40 degrees about the label's centre: IoU about 0.5, but 30 degrees or more off.
    found = analyse_top1(Grasp(100, 100, 0.698, 40, 20), [LABEL])
    assert found["kind"] == "angle" and found["best_iou"] > 0.25
    assert found["angle_diff_deg"] == pytest.approx(40, abs=0.1)


def test_a_grasp_away_from_every_label_is_far_whatever_its_angle():
    beside = analyse_top1(Grasp(160, 100, 0.0, 40, 20), [LABEL, Grasp(100, 60, 1.0, 40, 20)])
    assert beside["kind"] == "far" and beside["best_iou"] == 0 and beside["angle_diff_deg"] == 0
    assert beside["distance_px"] == pytest.approx(60)


def test_an_opening_miss_is_told_apart_from_a_place_miss():
    # Right place and angle, three times the opening: IoU below 0.25, fixed at the label's size.
    wide = analyse_top1(Grasp(100, 100, 0.0, 120, 60), [LABEL])
    assert wide["kind"] == "far" and wide["opening_ratio"] == 3 and wide["correct_at_label_size"]
    elsewhere = analyse_top1(Grasp(160, 100, 0.0, 40, 20), [LABEL])
    assert not elsewhere["correct_at_label_size"]
    assert analyse_top1(None, [LABEL])["kind"] == "no grasp"


def test_the_first_correct_rank_among_the_decoded_grasps():
    wrong, right = Grasp(160, 100, 0.0, 40, 20), Grasp(100, 100, 0.0, 40, 20)
    assert first_correct_rank([wrong, wrong, right, right], [LABEL]) == 3
    assert first_correct_rank([right], [LABEL]) == 1
    assert first_correct_rank([wrong], [LABEL]) is None and first_correct_rank([], [LABEL]) is None


def _shift_labels(scene: Path, numbers, dx: float) -> None:
    """Move every labelled rectangle of these images ``dx`` pixels to the right (the object stays)."""
    for number in numbers:
        cpos = next(scene.rglob(f"pcd{number:04d}cpos.txt"))
        lines = [line.split() for line in cpos.read_text().splitlines() if line.strip()]
        cpos.write_text("".join(f"{float(x) + dx:.2f} {y}\n" for x, y in lines))


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("scenes")
    generate_dataset(out, 6, 901, "cornell", 1, 1, 1, None)
    # Labels 90 px off the object (more than any rectangle is long): wherever the model grasps
    # the object, these images' top-1 is far from every label.
    _shift_labels(out, (101, 104), 90.0)
    return out


def test_misses_report_objects_and_per_image_results(scenes, tmp_path, capsys):
    objects = tmp_path / "objects.txt"
    objects.write_text("# our ids\n100 cup\n101 cup\n102 cup\n103 pen\n104 pen\n105 pen\n106 unused\n")
    misses, report = tmp_path / "misses", tmp_path / "report"
    assert evaluate_main(["--weights", str(SHIPPED), "--dataset", "synthetic", "--root", str(scenes), "--all",
                          "--objects", str(objects), "--misses", str(misses), "--report", str(report),
                          "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    images = {r["name"]: r for r in result["images"]}
    assert sorted(images) == [f"pcd{n:04d}" for n in range(100, 106)]
    assert [images[f"pcd{n:04d}"]["object"] for n in range(100, 106)] == ["cup"] * 3 + ["pen"] * 3
    for name in ("pcd0101", "pcd0104"):
        assert images[name]["kind"] == "far" and not images[name]["top1"] and not images[name]["top5"]
    # Top-1 and top-k agree with the per-image results, and top-k only grows with k.
    top1 = result["top1"]
    assert top1["correct"] == sum(r["top1"] for r in images.values()) and top1["n"] == 6
    assert top1["accuracy"] == result["accuracy"]
    ks = [t["correct"] for t in result["top_k"]]
    assert ks[0] == top1["correct"] and ks == sorted(ks) and ks[-1] == sum(r["top5"] for r in images.values())
    assert all(t["bootstrap"] is not None and t["objects"] == 2 for t in [top1, *result["top_k"]])
    assert [(o["object"], o["n"]) for o in result["per_object"]] == [("cup", 3), ("pen", 3)]
    assert result["objects_from"] == str(objects)
    # The misses report: every miss and only the misses, counted by kind.
    written = json.loads((misses / "misses.json").read_text())
    missed = {name for name, r in images.items() if not r["top1"]}
    assert {r["name"] for r in written["images"]} == missed
    kinds = written["misses"]["kinds"]
    assert sum(k["count"] for k in kinds.values()) == written["misses"]["count"] == len(missed)
    assert kinds["far"]["count"] >= 2 and written["opening"]["n"] == 6
    table = (misses / "misses.md").read_text()
    assert all(f"| {name} |" in table for name in missed) and "| far |" in table
    assert (misses / "misses.png").stat().st_size > 10_000
    assert json.loads((report / "report.json").read_text())["images"] == result["images"]
    assert "95 % CI, by object" in (report / "report.md").read_text()


def test_objects_file_errors_are_one_line(scenes, tmp_path, capsys):
    partial = tmp_path / "partial.txt"
    partial.write_text("100 cup\n101 cup\n")
    broken = tmp_path / "broken.txt"
    broken.write_text("cup 100\n")
    for path, message in ((tmp_path / "missing.txt", "objects file not found"),
                          (partial, "gives no object for 4 images"),
                          (broken, "expected 'image_number object_id")):
        assert evaluate_main(["--weights", str(SHIPPED), "--dataset", "synthetic", "--root", str(scenes),
                              "--all", "--objects", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err and "Traceback" not in err


def test_the_dev_objects_file_names_the_twelve_objects_of_cornell_folder_01(sample_data):
    dev = CornellDataset(sample_data / "cornell-dev")
    ids = object_ids_for(dev, DEV_OBJECTS)
    assert len(ids) == 49 and len(set(ids)) == 12
    assert ids.count("stapler") == 6 and ids.count("roll-of-tape") == 3
    assert ids[dev.image_numbers.index(129)] == "green-pen" and ids[-1] == "cereal-box"
