"""Training data: blocks, context, normalisation from train only, TBPTT pieces."""

import numpy as np
import pandas as pd
import pytest
from twin_data import small

from skinlearn.data.schema import FEATURES_UNI
from skinlearn.data.table import read_dataset
from skinlearn.train import TrainError
from skinlearn.train.data import blocks, cut_pieces, fit_normalisation, pad, whole


def test_blocks_and_context() -> None:
    table, manifest = read_dataset(small())
    features = tuple(manifest.features)
    assert features == FEATURES_UNI
    train = blocks(table, features, "train")
    alpha = blocks(table, features, "alpha", context=True)
    assert len(train) == len(alpha) == 3
    for t, a in zip(train, alpha, strict=True):
        assert a.session == t.session and a.n_context == len(t) == 1427
        assert len(a) == 1427 + 306
        assert not a.valid[: a.n_context].any() and np.isnan(a.y_rad[: a.n_context]).all()
        np.testing.assert_array_equal(a.x[: a.n_context], t.x)
    whole_sessions = blocks(table, features, None)
    assert [len(b) for b in whole_sessions] == [2039, 2039, 2039, 1019]


def test_normalisation_uses_train_rows_only() -> None:
    table, manifest = read_dataset(small())
    features = tuple(manifest.features)
    norm = fit_normalisation(blocks(table, features, "train"), features)
    rows = table[table["split"] == "train"]
    assert norm.mean == pytest.approx(tuple(rows[list(features)].mean()), rel=1e-6)
    assert norm.std == pytest.approx(tuple(rows[list(features)].std(ddof=0)), rel=1e-6)
    y = rows.loc[rows["valid"], "curvature_rad"]
    assert norm.target_mean == pytest.approx(y.mean(), rel=1e-9)
    # wild values outside train change nothing
    other = table.copy()
    held = other["split"] != "train"
    other.loc[held, "skin_a"] = 1e6
    other.loc[held & other["valid"], "curvature_rad"] = 50.0
    assert fit_normalisation(blocks(other, features, "train"), features) == norm


def test_empty_train_split_is_an_error() -> None:
    with pytest.raises(TrainError, match="training split is empty"):
        fit_normalisation([], FEATURES_UNI)


def test_pieces_cover_every_train_row_once() -> None:
    table, manifest = read_dataset(small())
    features = tuple(manifest.features)
    train = blocks(table, features, "train")
    norm = fit_normalisation(train, features)
    for n_pieces, burn_in in ((3, 0), (8, 0), (8, 50)):
        pieces = cut_pieces(train, n_pieces, burn_in)
        assert len(pieces) == max(n_pieces, len(train))
        in_loss = sum(int(p.in_loss.sum()) for p in pieces)
        assert in_loss == sum(int(b.valid.sum()) for b in train)
        batch = pad(pieces, norm)
        assert int(batch.mask.sum()) == in_loss
        assert batch.x.shape[0] == len(pieces)
        # a block's first piece has no burn-in; the others start burn_in rows early
        lead = sorted(int(np.argmax(p.in_loss)) for p in pieces)
        assert sum(p.session_start for p in pieces) == len(train)
        assert lead[: len(train)] == [0] * len(train)
        assert all(n == burn_in for n in lead[len(train) :])
    full = pad(whole(train), norm)
    z = full.z[full.mask.bool()].numpy()
    assert abs(z.mean()) < 1e-5 and z.std() == pytest.approx(1.0, rel=1e-4)


def test_unknown_split_is_an_error() -> None:
    with pytest.raises(TrainError, match="unknown split"):
        blocks(pd.DataFrame({"session": [], "split": []}), FEATURES_UNI, "gamma")
