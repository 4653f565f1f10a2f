"""The learned text-space projection of the embedded backend (services/perception/projection.py)."""

from __future__ import annotations

import numpy as np
import pytest

from services.perception.projection import (
    TextProjection,
    conse_prior_map,
    fit_ridge,
    load_projections,
    projection_inputs,
    save_projection,
    shape_features,
    size_features,
    support_extent,
    top_k_renormalised,
)


def test_top_k_keeps_the_k_largest_and_renormalises() -> None:
    p = np.array([[0.1, 0.4, 0.2, 0.3], [0.0, 0.0, 0.0, 0.0]])
    got = top_k_renormalised(p, 2)
    assert np.allclose(got[0], [0.0, 0.4 / 0.7, 0.0, 0.3 / 0.7])
    assert np.allclose(got[1], 0.0)  # nothing to renormalise: stays zero, no NaN


def test_inputs_are_both_crops_then_the_ssd_scores() -> None:
    x = projection_inputs(np.eye(3)[[0]], np.eye(3)[[2]], np.array([[0.5, 0.25]]), top_k=1)
    assert x.tolist() == [[1, 0, 0, 0, 0, 1, 0.5, 0.25]]
    assert projection_inputs(np.eye(3)[[1]], None, None, top_k=1).tolist() == [[0, 1, 0]]  # crop-only recipe
    with pytest.raises(ValueError, match="at least one"):
        projection_inputs(None, None, None, top_k=1)


def test_prior_map_has_the_parts_of_the_recipe() -> None:
    C, K = np.ones((4, 2)), 2 * np.ones((3, 2))
    assert conse_prior_map(C, K, weight_crop=0.75, ssd_weight=0.5).shape == (11, 2)
    assert conse_prior_map(C, K, weight_crop=1.0, ssd_weight=0.0).tolist() == C.tolist()
    both = conse_prior_map(C, None, weight_crop=0.25, ssd_weight=0.5)
    assert both.shape == (8, 2) and both[0, 0] == 0.25 and both[4, 0] == 0.75


def test_ridge_recovers_an_exact_map_and_stays_at_the_prior_when_strong() -> None:
    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, 6))
    W_true = rng.normal(size=(6, 3))
    W0 = np.zeros((6, 3))
    assert np.abs(fit_ridge(X, X @ W_true, lam=1e-6, W0=W0) - W_true).max() < 1e-3
    W_prior = rng.normal(size=(6, 3))
    assert np.abs(fit_ridge(X, X @ W_true, lam=1e9, W0=W_prior) - W_prior).max() < 1e-3
    with pytest.raises(ValueError, match="lam"):
        fit_ridge(X, X @ W_true, lam=0.0, W0=W0)


def test_projection_moves_a_systematic_confusion_onto_the_true_label() -> None:
    # three "classifier classes" whose names sit at labels a, b, c; objects of label b always read as class 0
    E = np.eye(3, dtype=np.float32)  # label embeddings a, b, c
    X = np.array([[1.0, 0, 0]] * 20 + [[0, 0, 1.0]] * 20)  # b-objects -> class 0, c-objects -> class 2
    Y = np.array([E[1]] * 20 + [E[2]] * 20)
    W = fit_ridge(X, Y, lam=0.1, W0=E)  # prior: class i means label i (plain ConSE)
    proj = TextProjection(W=W, blend=0.0, lam=0.1, base_recipe="r")
    f = proj.apply(X[:1], X[:1] @ E)
    assert int(np.argmax(f @ E.T)) == 1  # ConSE alone says a
    # the zero-shot expert's weight pulls back towards ConSE's answer
    f_blend = TextProjection(W=W, blend=3.0, lam=0.1, base_recipe="r").apply(X[:1], X[:1] @ E)
    assert int(np.argmax(f_blend @ E.T)) == 0


def test_projections_are_stored_per_recipe_and_the_key_changes_with_the_fit(tmp_path) -> None:  # type: ignore[no-untyped-def]
    proj = TextProjection(W=np.arange(12, dtype=np.float32).reshape(4, 3), blend=0.75, lam=3.0, base_recipe="r",
                          command="cmd")
    path = tmp_path / "p.npz"
    save_projection(proj, path)
    save_projection(TextProjection(W=np.ones((2, 3), np.float32), blend=0.0, lam=1.0, base_recipe="fast"), path)
    save_projection(TextProjection(W=np.zeros((2, 3), np.float32), blend=0.0, lam=1.0, base_recipe="fast"), path)
    stored = load_projections(path)
    assert set(stored) == {"r", "fast"} and not stored["fast"].W.any()  # replaced, the other kept
    got = stored["r"]
    assert np.array_equal(got.W, proj.W) and got.key == proj.key
    assert (got.blend, got.lam, got.base_recipe, got.command) == (0.75, 3.0, "r", "cmd")
    assert TextProjection(W=proj.W, blend=1.0, lam=3.0, base_recipe="r").key != proj.key
    sized = TextProjection(W=proj.W, blend=0.75, lam=3.0, base_recipe="r", size_scale=0.2)
    assert sized.key != proj.key  # a size scale is part of the recipe
    save_projection(sized, path)
    assert load_projections(path)["r"].size_scale == 0.2 and not load_projections(path)["r"].shape_rows
    shaped = TextProjection(W=proj.W, blend=0.75, lam=3.0, base_recipe="r", size_scale=0.2, shape_rows=True)
    assert shaped.key not in (sized.key, proj.key)  # shape rows are part of the recipe too
    save_projection(shaped, path)
    assert load_projections(path)["r"].shape_rows
    with pytest.raises(ValueError, match="size_scale"):
        TextProjection(W=proj.W, blend=0.75, lam=3.0, base_recipe="r", shape_rows=True)
    assert load_projections(tmp_path / "missing.npz") == {}
    with pytest.raises(ValueError, match="features"):
        proj.apply(np.zeros((1, 5)), np.zeros((1, 3)))


def test_support_extent_ignores_a_stray_point_and_size_bins_ignore_a_turn() -> None:
    rng = np.random.default_rng(0)
    can = rng.uniform([0, 0, 0], [0.066, 0.066, 0.12], size=(400, 3))  # 6.6 cm wide, 12 cm tall
    ext = support_extent(np.vstack([can, [[3.0, 3.0, 3.0]]]))
    assert np.allclose(ext, [0.06, 0.06, 0.108], atol=0.006)  # 5-95%: 90% of each side; the stray point ignored
    box = np.array([[0.2, 0.05, 0.3]])
    f = size_features(box, scale=0.5)
    assert f.shape == (1, 30) and f.sum() == 1.5 and set(np.unique(f)) == {0.0, 0.5}
    assert np.array_equal(size_features(box[:, [1, 0, 2]], scale=0.5), f)  # turned 90 degrees: same bins
    assert not np.array_equal(size_features(np.array([[0.2, 0.05, 0.1]]), scale=0.5), f)  # shorter: other bin
    with pytest.raises(ValueError, match="no support points"):
        support_extent(np.zeros((0, 3)))


def test_inputs_append_size_bins_only_for_a_sized_projection() -> None:
    p = np.eye(3)[[0]]
    assert projection_inputs(p, None, None, top_k=1, extent_m=np.array([[0.1, 0.1, 0.1]])).shape == (1, 3)
    x = projection_inputs(p, None, None, top_k=1, extent_m=np.array([[0.1, 0.1, 0.1]]), size_scale=0.2)
    assert x.shape == (1, 33) and x[0, 3:].sum() == pytest.approx(0.6)
    with pytest.raises(ValueError, match="size"):
        projection_inputs(p, None, None, top_k=1, size_scale=0.2)


def test_shape_bins_keep_an_objects_proportions_at_any_size_and_tell_a_disc_from_a_can() -> None:
    clock = np.array([[0.2, 0.04, 0.2]])  # a disc on its edge: as tall as wide, thin
    can = np.array([[0.066, 0.066, 0.12]])  # a stout cylinder
    f = shape_features(clock, scale=0.5)
    assert f.shape == (1, 22) and f.sum() == 1.0 and set(np.unique(f)) == {0.0, 0.5}
    assert np.array_equal(shape_features(clock * 1.6, scale=0.5), f)  # a larger clock: the same shape bins
    assert np.array_equal(shape_features(clock[:, [1, 0, 2]], scale=0.5), f)  # turned: the same
    assert not np.array_equal(size_features(clock * 1.6, scale=0.5), size_features(clock, scale=0.5))
    assert not np.array_equal(shape_features(can, scale=0.5), f)


def test_inputs_append_shape_bins_after_the_size_bins() -> None:
    p = np.eye(3)[[0]]
    ext = np.array([[0.1, 0.05, 0.2]])
    x = projection_inputs(p, None, None, top_k=1, extent_m=ext, size_scale=0.2, shape_rows=True)
    assert x.shape == (1, 3 + 30 + 22)
    assert np.array_equal(x[0, 3:33], size_features(ext, scale=0.2)[0])
    assert np.array_equal(x[0, 33:], shape_features(ext, scale=0.2)[0])
