"""Wilson and cluster-bootstrap intervals of an accuracy."""
import pytest

from training.intervals import accuracy_summary, cluster_bootstrap_interval, wilson_interval


def test_wilson_matches_the_textbook_values():
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson_interval(32, 49) == pytest.approx((0.5131, 0.7708), abs=1e-4)


def test_objects_that_all_score_alike_give_no_spread_by_object():
    correct = [True, False] * 10
    objects = [f"o{i // 2}" for i in range(20)]  # every object 1 of 2
    assert cluster_bootstrap_interval(correct, objects) == (0.5, 0.5)


def test_all_or_nothing_objects_widen_the_interval_beyond_wilson():
    # 10 objects x 5 views, half of the objects always right, half always wrong: 25 independent
    # trials' worth of evidence is really 10 objects' worth.
    correct = [i < 25 for i in range(50)]
    objects = [f"o{i // 5}" for i in range(50)]
    summary = accuracy_summary(correct, objects)
    wilson, by_object = summary["wilson"], summary["bootstrap"]
    assert summary["accuracy"] == 0.5 and summary["objects"] == 10
    assert by_object[1] - by_object[0] > 1.2 * (wilson[1] - wilson[0])


def test_without_object_ids_there_is_no_bootstrap():
    summary = accuracy_summary([True, False, True], [None, None, None])
    assert summary["bootstrap"] is None and summary["objects"] is None
    assert summary["correct"] == 2 and summary["n"] == 3


def test_a_paired_difference_counts_what_changed_and_resamples_objects_together():
    from training.intervals import paired_difference

    objects = [f"o{i // 2}" for i in range(8)]
    before = [True, False, True, False, True, True, False, False]
    after = [True, True, True, True, True, False, False, False]  # fixes 2, breaks 1
    paired = paired_difference(before, after, objects)
    assert paired["fixed"] == 2 and paired["broken"] == 1 and paired["difference"] == 1 / 8
    low, high = paired["bootstrap"]
    assert low < 1 / 8 < high
    # The same change in every object: no spread whichever objects are drawn.
    same = paired_difference([False, True] * 4, [True, True] * 4, objects)
    assert same["bootstrap"] == [0.5, 0.5]
    # Image order does not move the interval.
    order = [5, 2, 7, 0, 3, 6, 1, 4]
    shuffled = paired_difference([before[i] for i in order], [after[i] for i in order], [objects[i] for i in order])
    assert shuffled["bootstrap"] == paired["bootstrap"]
