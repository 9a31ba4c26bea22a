"""Choosing among candidates on one image set, and the leave-one-object-out estimate of that choice."""
import json

import pytest

from training.selection import main as selection_main

OBJECTS = ("a", "b", "c", "d")  # two images each


def _report(tmp_path, name: str, top1: list[bool], top5: list[bool] | None = None) -> str:
    """A report.json like training.evaluate's, with made-up per-image results (2 images per object)."""
    images = [{"name": f"pcd{i:04d}", "object": OBJECTS[i // 2], "top1": ok, "top5": (top5 or top1)[i]}
              for i, ok in enumerate(top1)]
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps({"weights": name, "images": images}))
    return str(path)


def _run(capsys, *args) -> dict:
    assert selection_main([*args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_a_candidate_best_on_every_object_is_chosen_without_optimism(tmp_path, capsys):
    strong = _report(tmp_path, "strong", [True, True, True, False, True, True, True, False])   # 6/8
    weak = _report(tmp_path, "weak", [True, False, False, False, True, False, False, False])    # 2/8
    result = _run(capsys, weak, strong)
    assert result["chosen"] == strong
    assert result["in_sample"]["accuracy"] == 0.75
    assert set(result["chosen_per_held_out_object"].values()) == {strong}
    assert result["leave_one_object_out"]["accuracy"] == 0.75 and result["optimism"] == 0
    # A choice that every resample makes too: nothing to correct but the resampling's own noise.
    assert abs(result["bootstrap_optimism"]) < 0.01
    # Paired against the first listed: strong fixes 4 of weak's misses and breaks none.
    assert result["candidates"][0]["vs_first"] is None
    assert result["candidates"][1]["vs_first"]["fixed"] == 4 and result["candidates"][1]["vs_first"]["broken"] == 0


def test_candidates_best_only_by_chance_on_one_object_are_flattered(tmp_path, capsys):
    # Candidate k gets only object k right: each scores 2/8, and whichever is chosen without an
    # object is one that fails it, so the selection's held-out accuracy is 0.
    reports = [_report(tmp_path, f"lucky-{k}", [i // 2 == k for i in range(8)]) for k in range(4)]
    result = _run(capsys, *reports)
    assert result["chosen"] == reports[0]  # ties go to the first listed
    assert result["in_sample"]["accuracy"] == 0.25
    assert result["leave_one_object_out"]["accuracy"] == 0
    assert result["optimism"] == 0.25
    # Each resample favours whichever object it drew most, and that object's candidate.
    assert result["bootstrap_optimism"] > 0.2
    # Held out: object a -> lucky-1 (first of the three with 2/6), b, c, d -> lucky-0.
    assert result["chosen_per_held_out_object"] == {"a": reports[1], "b": reports[0], "c": reports[0],
                                                    "d": reports[0]}


def test_the_held_out_choice_is_scored_on_the_held_out_object_only(tmp_path, capsys):
    # "steady" is right on one view of every object (4/8); "spiky" on both views of a and b (4/8).
    steady = _report(tmp_path, "steady", [True, False] * 4)
    spiky = _report(tmp_path, "spiky", [True, True, True, True, False, False, False, False])
    result = _run(capsys, steady, spiky)
    # Without a: steady 3/6, spiky 2/6 -> steady, 1/2 on a; same for b. Without c: steady 3/6,
    # spiky 4/6 -> spiky, 0/2 on c; same for d. Pooled: 2/8.
    assert result["chosen"] == steady and result["in_sample"]["accuracy"] == 0.5
    assert result["leave_one_object_out"]["correct"] == 2
    assert result["optimism"] == pytest.approx(0.25)


def test_every_figure_has_its_intervals_and_the_metric_can_be_top5(tmp_path, capsys):
    a = _report(tmp_path, "a", [False] * 8, top5=[True] * 8)
    b = _report(tmp_path, "b", [True] * 4 + [False] * 4)
    result = _run(capsys, a, b, "--metric", "top5")
    assert result["chosen"] == a and result["in_sample"]["accuracy"] == 1
    for summary in [*result["candidates"], result["in_sample"], result["leave_one_object_out"]]:
        low, high = summary["wilson"]
        assert 0 <= low <= summary["accuracy"] <= high <= 1
        assert summary["bootstrap"] is not None and summary["objects"] == 4
    assert selection_main([a, b]) == 0
    out = capsys.readouterr().out
    assert "leave-one-object-out" in out and "Wilson" in out and "by object" in out


def test_bad_input_is_one_error_line(tmp_path, capsys):
    a = _report(tmp_path, "a", [True] * 8)
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"images": [{"name": "pcd9999", "object": "a", "top1": True, "top5": True}]}))
    no_ids = tmp_path / "no-ids.json"
    no_ids.write_text(json.dumps({"images": [{"name": "pcd0000", "object": None, "top1": True, "top5": True}]}))
    not_json = tmp_path / "broken.json"
    not_json.write_text("{")
    for args, message in (([a, str(other)], "scored different images"), ([str(no_ids)], "no object ids"),
                          ([str(not_json)], "is not JSON"), ([str(tmp_path / "missing.json")], "report not found")):
        assert selection_main(args) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err and "Traceback" not in err
