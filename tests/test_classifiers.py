"""Tests for the JAX initiation classifiers, against sklearn's libsvm where possible."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ldsc_jax.classifiers import (
    ClassifierConfig,
    RBFClassifier,
    decision_function,
    fit_initiation,
    fit_one_class,
    fit_two_class,
    predict,
    split_config,
)

CAP = 256  # buffer capacity
N = 200  # real points per dataset; the rest of the buffer is padding


@pytest.fixture
def svm():
    return pytest.importorskip("sklearn.svm")


def _pad(X, *cols, seed=0):
    """Put the rows of X (and matching label columns) in a CAP buffer, garbage elsewhere."""
    rng = np.random.default_rng(seed)
    n = len(X)
    Xb = rng.normal(size=(CAP, 2)) * 1e3
    Xb[::7] = np.nan
    Xb[:n] = X
    mask = np.arange(CAP) < n
    out = [jnp.asarray(Xb, jnp.float32)]
    for c in cols:
        cb = np.zeros(CAP, dtype=c.dtype)
        cb[:n] = c
        out.append(jnp.asarray(cb))
    return (*out, jnp.asarray(mask))


def _grid(X, n=50, margin=1.5):
    lo, hi = X.min(0) - margin, X.max(0) + margin
    g = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)), -1)
    return g.reshape(-1, 2)


def _one_class_data(name, rng):
    if name == "blob":
        return rng.normal(size=(N, 2)) * [1.0, 0.5] + [2.0, -1.0]
    return np.concatenate([rng.normal(size=(N // 2, 2)) * 0.5, rng.normal(size=(N // 2, 2)) * 0.7 + [4.0, 2.0]])


def _two_class_data(name, rng):
    if name == "blobs":
        X = np.concatenate([rng.normal(size=(N // 2, 2)), rng.normal(size=(N // 2, 2)) + [4.0, 4.0]])
        y = np.arange(N) < N // 2
    elif name == "xor":
        X = rng.uniform(-1, 1, size=(N, 2))
        y = X[:, 0] * X[:, 1] > 0
    else:  # noisy concentric rings, unbalanced (60 inner / 140 outer)
        y = np.arange(N) < 60
        r = np.where(y, 1.0, 2.0) + 0.25 * rng.normal(size=N)
        th = rng.uniform(0, 2 * np.pi, N)
        X = np.stack([r * np.cos(th), r * np.sin(th)], -1)
    return X, y


@pytest.mark.parametrize("name", ["blob", "two_blobs"])
def test_one_class_matches_sklearn(svm, name):
    X = _one_class_data(name, np.random.default_rng(0))
    ref = svm.OneClassSVM(kernel="rbf", nu=0.1, gamma="scale").fit(X)
    Xb, mask = _pad(X)
    clf = fit_one_class(Xb, mask)

    grid = _grid(X)
    ours = np.asarray(predict(clf, jnp.asarray(grid, jnp.float32)))
    assert (ours == (ref.predict(grid) > 0)).mean() >= 0.95
    np.testing.assert_allclose(float(clf.gamma), 1.0 / (2 * X.var()), rtol=1e-4)
    assert np.isclose(float(clf.coef.sum()), 1.0, atol=1e-4)
    assert float(clf.coef.max()) <= 1.0 / (0.1 * N) * (1 + 1e-5)
    outliers = 1.0 - np.asarray(predict(clf, Xb))[:N].mean()
    assert abs(outliers - 0.1) <= 0.03
    assert abs(outliers - (ref.predict(X) < 0).mean()) <= 0.02


@pytest.mark.parametrize("name", ["blobs", "xor", "rings"])
def test_two_class_matches_sklearn(svm, name):
    X, y = _two_class_data(name, np.random.default_rng(1))
    ref = svm.SVC(kernel="rbf", gamma="scale", class_weight="balanced", C=1.0).fit(X, y)
    Xb, yb, mask = _pad(X, y)
    clf = fit_two_class(Xb, yb, mask)

    grid = _grid(X, margin=0.5)
    ours = np.asarray(predict(clf, jnp.asarray(grid, jnp.float32)))
    assert (ours == ref.predict(grid)).mean() >= 0.95
    train = np.asarray(predict(clf, Xb))[:N]
    assert (train == ref.predict(X)).mean() >= 0.97
    # sklearn's decision_function sign convention: positive means classes_[1] == True.
    np.testing.assert_allclose(np.asarray(decision_function(clf, Xb))[:N], ref.decision_function(X), atol=2e-2)


def test_fit_initiation_without_negatives_is_one_class(svm):
    X = _one_class_data("blob", np.random.default_rng(2))
    Xb, is_pos, mask = _pad(X, np.ones(N, bool))
    clf = fit_initiation(Xb, is_pos, mask)
    direct = fit_one_class(Xb, mask)
    np.testing.assert_allclose(clf.coef, direct.coef, atol=1e-6)
    np.testing.assert_allclose(clf.offset, direct.offset, atol=1e-6)

    ref = svm.OneClassSVM(kernel="rbf", nu=0.1, gamma="scale").fit(X)
    grid = _grid(X)
    assert (np.asarray(predict(clf, jnp.asarray(grid, jnp.float32))) == (ref.predict(grid) > 0)).mean() >= 0.95


def test_fit_initiation_with_negatives_matches_dsc_pipeline(svm):
    X, y = _two_class_data("rings", np.random.default_rng(3))
    two = svm.SVC(kernel="rbf", gamma="scale", class_weight="balanced", C=1.0).fit(X, y)
    ref = svm.OneClassSVM(kernel="rbf", nu=0.1, gamma="scale").fit(X[two.predict(X)])
    Xb, yb, mask = _pad(X, y)
    clf = fit_initiation(Xb, yb, mask)

    grid = _grid(X, margin=0.5)
    ours = np.asarray(predict(clf, jnp.asarray(grid, jnp.float32)))
    assert (ours == (ref.predict(grid) > 0)).mean() >= 0.95
    # The refined set sits inside the inner ring: most outer-ring points are excluded.
    train = np.asarray(predict(clf, Xb))[:N]
    assert train[~y].mean() < 0.2 and train[y].mean() > 0.6


def test_masked_padding_is_ignored():
    rng = np.random.default_rng(4)
    n = 150
    X, y = _two_class_data("xor", rng)
    X, y = X[:n], y[:n]
    # Garbage rows (NaN, huge, plausible) interleaved with the real ones, order preserved.
    slots = np.sort(rng.choice(CAP, n, replace=False))
    Xb = rng.uniform(-1, 1, size=(CAP, 2))
    Xb[::5] = np.nan
    Xb[1::5] = 1e30
    Xb[slots] = X
    yb = rng.uniform(size=CAP) < 0.5
    yb[slots] = y
    mask = np.zeros(CAP, bool)
    mask[slots] = True

    grid = jnp.asarray(_grid(X, n=40, margin=0.5), jnp.float32)
    for fit in (fit_two_class, fit_initiation):
        padded = fit(jnp.asarray(Xb, jnp.float32), jnp.asarray(yb), jnp.asarray(mask))
        exact = fit(jnp.asarray(X, jnp.float32), jnp.asarray(y), jnp.ones(n, bool))
        assert np.isfinite(np.asarray(decision_function(padded, grid))).all()
        np.testing.assert_allclose(
            decision_function(padded, grid), decision_function(exact, grid), atol=1e-4
        )
        assert (np.asarray(predict(padded, grid)) == np.asarray(predict(exact, grid))).mean() >= 0.999
        np.testing.assert_allclose(np.asarray(padded.coef)[~mask], 0.0)

    padded = fit_one_class(jnp.asarray(Xb, jnp.float32), jnp.asarray(mask))
    exact = fit_one_class(jnp.asarray(X, jnp.float32), jnp.ones(n, bool))
    np.testing.assert_allclose(decision_function(padded, grid), decision_function(exact, grid), atol=1e-4)


def test_vmap_equals_separate_fits_and_jit():
    rng = np.random.default_rng(5)
    data = [_pad(*_two_class_data(name, rng), seed=i) for i, name in enumerate(["blobs", "xor", "rings"])]
    Xs, ys, ms = (jnp.stack(c) for c in zip(*data))
    batched = jax.vmap(fit_initiation)(Xs, ys, ms)
    assert batched.coef.shape == (3, CAP) and batched.offset.shape == (3,)

    query = jnp.asarray(rng.uniform(-3, 6, size=(500, 2)), jnp.float32)
    batched_pred = jax.vmap(predict, in_axes=(0, None))(batched, query)
    for k, (X, y, m) in enumerate(data):
        single = fit_initiation(X, y, m)
        one = jax.tree_util.tree_map(lambda a: a[k], batched)
        np.testing.assert_allclose(one.coef, single.coef, atol=1e-5)
        np.testing.assert_allclose(one.offset, single.offset, atol=1e-5)
        assert (np.asarray(batched_pred[k]) == np.asarray(predict(single, query))).mean() >= 0.998

    # A seed axis over an option axis, fit and query inside one jitted program.
    @jax.jit
    def fit_and_query(X, y, m, q):
        clf = jax.vmap(jax.vmap(fit_initiation))(X, y, m)
        return jax.vmap(jax.vmap(predict, in_axes=(0, None)), in_axes=(0, None))(clf, q)

    nested = fit_and_query(Xs.reshape(3, 1, CAP, 2), ys.reshape(3, 1, CAP), ms.reshape(3, 1, CAP), query)
    assert nested.shape == (3, 1, 500)
    assert (np.asarray(nested[:, 0]) == np.asarray(batched_pred)).mean() >= 0.998


def _finite(clf: RBFClassifier):
    return all(np.isfinite(np.asarray(leaf, np.float64)).all() for leaf in jax.tree_util.tree_leaves(clf))


def test_degenerate_inputs():
    rng = np.random.default_rng(6)
    garbage = jnp.asarray(rng.normal(size=(CAP, 2)), jnp.float32)
    query = jnp.asarray(rng.normal(size=(64, 2)), jnp.float32)
    none = jnp.zeros(CAP, bool)
    first = jnp.arange(CAP) < 1
    first10 = jnp.arange(CAP) < 10
    all_pos = jnp.ones(CAP, bool)

    # No points: not fitted, predicts False everywhere.
    for clf in (
        fit_one_class(garbage, none),
        fit_two_class(garbage, all_pos, none),
        fit_initiation(garbage, all_pos, none),
        fit_initiation(garbage, ~all_pos, first10),  # only negatives -> no positives to refine on
    ):
        assert _finite(clf) and not bool(clf.fitted)
        assert not np.asarray(predict(clf, query)).any()

    # One point: fitted and finite (gamma "scale" still sees the variance of its two
    # coordinates, as in sklearn); the point itself lies on the boundary.
    clf = fit_initiation(garbage, all_pos, first)
    assert _finite(clf) and bool(clf.fitted)
    np.testing.assert_allclose(float(clf.gamma), 1.0 / (2 * np.var(np.asarray(garbage[0]))), rtol=1e-4)
    assert abs(float(decision_function(clf, garbage[0]))) < 1e-5
    assert not np.asarray(predict(clf, garbage[0] + 3.0))

    # Identical points, with and without contradicting labels. With equal coordinates the
    # variance over all entries is 0 and gamma falls back to 1.0.
    mixed = jnp.arange(CAP) % 2 == 0
    for point, zero_var in (([0.7, 0.7], True), ([0.3, -2.0], False)):
        same = jnp.tile(jnp.array([point], jnp.float32), (CAP, 1))
        for clf in (
            fit_one_class(same, first10),
            fit_two_class(same, mixed, first10),
            fit_two_class(same, all_pos, first10),
            fit_initiation(same, mixed, first10),
        ):
            assert _finite(clf) and bool(clf.fitted)
            assert (float(clf.gamma) == 1.0) == zero_var
            assert np.isfinite(np.asarray(decision_function(clf, query))).all()

    # Single-class two-class SVM: everything on that side.
    assert np.asarray(predict(fit_two_class(garbage, all_pos, first10), query)).all()
    assert not np.asarray(predict(fit_two_class(garbage, ~all_pos, first10), query)).any()


def test_config_changes_solution():
    X = _one_class_data("blob", np.random.default_rng(7))
    Xb, mask = _pad(X)
    loose = fit_one_class(Xb, mask, ClassifierConfig(nu=0.3))
    outliers = 1.0 - np.asarray(predict(loose, Xb))[:N].mean()
    assert abs(outliers - 0.3) <= 0.05
    # The settings a joint program holds as data (arrays) fit the same classifier, bitwise.
    static, data = split_config(ClassifierConfig(nu=jnp.float32(0.3), tol=jnp.float32(1e-3)))
    assert static == ClassifierConfig() and sorted(data) == ["nu", "tol"]
    traced = fit_one_class(Xb, mask, static, data)
    for x, y in zip(jax.tree_util.tree_leaves(traced), jax.tree_util.tree_leaves(loose)):
        np.testing.assert_array_equal(x, y)
