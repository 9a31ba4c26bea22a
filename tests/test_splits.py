from dataclasses import dataclass, field

import numpy as np
import pytest

from training.data.splits import image_folds, make_split, object_folds


@dataclass
class FakeDataset:
    object_ids: list
    image_numbers: list = field(default=None)

    def __len__(self):
        return len(self.object_ids)


def _objects(n_objects=40, seed=0):
    rng = np.random.default_rng(seed)
    return [f"obj{k}" for k in range(n_objects) for _ in range(rng.integers(2, 9))]


def test_image_folds_partition_and_seed():
    folds = image_folds(103, 5, seed=1)
    joined = np.concatenate(folds)
    assert sorted(joined) == list(range(103))
    assert {len(f) for f in folds} <= {20, 21}
    again = image_folds(103, 5, seed=1)
    assert all(np.array_equal(a, b) for a, b in zip(folds, again))
    assert not all(np.array_equal(a, b) for a, b in zip(folds, image_folds(103, 5, seed=2)))


def test_object_folds_keep_objects_together_and_balance():
    ids = _objects()
    folds = object_folds(ids, 5, seed=0)
    assert sorted(np.concatenate(folds)) == list(range(len(ids)))
    owners = [{ids[i] for i in f} for f in folds]
    for a in range(5):
        for b in range(a + 1, 5):
            assert not owners[a] & owners[b]
    sizes = [len(f) for f in folds]
    assert max(sizes) - min(sizes) <= 8  # at most one object's worth apart
    with pytest.raises(ValueError, match="at least 5 objects"):
        object_folds(["a", "b", "a", "b", "c", "c"], 5)


@pytest.mark.parametrize("kind", ["image", "object"])
def test_every_split_keeps_test_out_of_train_and_val(kind):
    ids = _objects()
    ds = FakeDataset(ids)
    tests = []
    for fold in range(5):
        s = make_split(ds, kind, fold, seed=4, val_fraction=0.1)
        train, val, test = set(s.train), set(s.val), set(s.test)
        assert not (train & val) and not (train & test) and not (val & test)
        assert train | val | test == set(range(len(ids)))
        assert 0.05 * len(ids) < len(val) < 0.2 * len(ids)
        assert not s.object_blocks
        if kind == "object":
            test_objects = {ids[i] for i in test}
            assert not test_objects & {ids[i] for i in train | val}
            assert not {ids[i] for i in val} & {ids[i] for i in train}  # val objects unseen too
        tests.append(test)
    assert sorted(i for t in tests for i in t) == list(range(len(ids)))  # test folds partition


def test_object_split_without_ids_uses_contiguous_blocks():
    n = 50
    numbers = list(range(100, 100 + n))[::-1]  # index order reversed w.r.t. image numbers
    ds = FakeDataset([None] * n, numbers)
    s = make_split(ds, "object", 0)
    assert s.object_blocks and "contiguous blocks" in s.describe()
    test_numbers = sorted(numbers[i] for i in s.test)
    assert test_numbers == list(range(100, 110))  # the first block of image numbers
    assert len(s.val) >= 4 and not set(s.val) & set(s.test)


def test_bad_arguments():
    ds = FakeDataset(_objects())
    with pytest.raises(ValueError, match="split kind"):
        make_split(ds, "scene", 0)
    with pytest.raises(ValueError, match="fold must be"):
        make_split(ds, "image", 5)
    with pytest.raises(ValueError, match="cannot make"):
        image_folds(3, 5)
