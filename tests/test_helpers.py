"""The small array helpers that replace NumPy and SciPy calls on the step's hot path
(contacts.lengths, contacts.cross_product, state.members, the sphere cluster's search):
each must give exactly what the call it replaces gives, or contact-only results change."""

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from tfibre.contacts import cross_product, lengths
from tfibre.state import SPHERE, Contacts, members


def _vectors(rng, shape):
    """Random vectors over many decades, so rounding differences would show."""
    return rng.normal(size=shape) * np.exp(3.0 * rng.normal(size=shape))


@pytest.mark.parametrize("shape", [(0, 3), (1, 3), (5, 3), (4000, 3), (7, 11, 3)])
def test_lengths_and_cross_products_are_numpys_bit_for_bit(shape):
    rng = np.random.default_rng(len(shape) * 100 + shape[0])
    a, b = _vectors(rng, shape), _vectors(rng, shape)
    assert np.array_equal(lengths(a), np.linalg.norm(a, axis=-1))
    assert np.array_equal(cross_product(a, b), np.cross(a, b))
    if shape[0]:
        assert np.array_equal(cross_product(a[0], b), np.cross(a[0], b))     # broadcast one vector
        assert np.array_equal(cross_product(a.reshape(-1, 3)[0], b.reshape(-1, 3)[-1]),
                              np.cross(a.reshape(-1, 3)[0], b.reshape(-1, 3)[-1]))


def test_members_is_isin():
    rng = np.random.default_rng(3)
    for trial in range(500):
        pool = rng.integers(-1, 60, rng.integers(0, 30))
        values = rng.integers(-3, 70, rng.integers(0, 50))
        assert np.array_equal(members(values, pool), np.isin(values, pool))
    assert members(np.int64(4), [1, 4]) and not members(np.int64(5), [1, 4])
    assert members(np.zeros(0, np.int64), []).shape == (0,)


def _cluster_by_connected_components(pairs):
    """The sphere's cluster by SciPy's connected components of the contact graph (the oracle)."""
    nodes, inverse = np.unique(pairs, return_inverse=True)
    if nodes[0] != SPHERE:
        return np.zeros(0, np.int64)
    inverse = inverse.reshape(pairs.shape)
    graph = coo_matrix((np.ones(len(pairs)), (inverse[:, 0], inverse[:, 1])), shape=(len(nodes),) * 2)
    _, labels = connected_components(graph, directed=False)
    return nodes[(labels == labels[0]) & (nodes != SPHERE)]


def test_sphere_cluster_is_the_connected_component_of_the_sphere():
    rng = np.random.default_rng(11)
    sizes = []
    for trial in range(1500):
        fibres, count = int(rng.integers(2, 200)), int(rng.integers(1, 150))
        pairs = np.column_stack([rng.integers(-1, fibres, count), rng.integers(0, fibres, count)])
        contacts = Contacts()
        contacts.add(pairs, np.ones(count), 1)
        cluster = contacts.sphere_cluster()
        expected = _cluster_by_connected_components(pairs)
        assert cluster.dtype == np.int64 and np.array_equal(cluster, expected)
        sizes.append(len(cluster))
    assert min(sizes) == 0 and max(sizes) > 100      # empty, small and large clusters were tried
    chain = np.array([[SPHERE, 0]] + [[k + 1, k] for k in range(40)])   # a chain 41 contacts long
    contacts = Contacts()
    contacts.add(chain, np.ones(len(chain)), 1)
    assert np.array_equal(contacts.sphere_cluster(), np.arange(41))


def test_velocities_of_gives_each_moving_fibres_rows_and_zero_for_the_others():
    from tfibre.state import Velocities

    rng = np.random.default_rng(5)
    moving = np.sort(rng.choice(500, 40, replace=False))
    fibre, spin = rng.normal(size=(40, 3)), rng.normal(size=(40, 3))
    velocities = Velocities(np.zeros(3), moving, fibre, spin)
    row = {int(f): k for k, f in enumerate(moving)}
    for top in (50, 20, 500, 300):          # later calls reach past the table built first
        fibres = rng.integers(0, top, 200)
        velocity, turning = velocities.of(fibres)
        for f, v, w in zip(fibres.tolist(), velocity, turning):
            expected = (fibre[row[f]], spin[row[f]]) if f in row else (np.zeros(3), np.zeros(3))
            assert np.array_equal(v, expected[0]) and np.array_equal(w, expected[1])
    assert velocities.of(np.zeros(0, np.int64))[0].shape == (0, 3)
    assert not velocities.of(np.array([SPHERE]))[0].any()     # the sphere is no moving fibre
    still = Velocities(np.zeros(3), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)))
    assert not still.of(np.array([3, 4]))[0].any()


def test_cholesky_solve_by_lapack_is_scipys_cho_solve_bit_for_bit():
    """solver._solve_free calls dpotrf/dpotrs as scipy.linalg.cho_factor/cho_solve do: the same
    solution bit for bit on positive definite matrices (symmetric to rounding only, as a
    Delassus matrix's principal blocks are), and the same least-squares fallback on one that
    is not positive definite."""
    import scipy.linalg

    from tfibre.solver import _solve_free

    rng = np.random.default_rng(11)
    for size in (1, 2, 5, 17, 60, 150):
        for _ in range(5):
            basis = rng.normal(size=(size, size))
            matrix = basis @ basis.T + rng.uniform(1e-6, 1.0) * np.eye(size)
            matrix[0, -1] += 1e-15 * matrix[0, -1]                 # symmetric to rounding only
            rhs = rng.normal(size=size)
            expected = scipy.linalg.cho_solve(scipy.linalg.cho_factor(matrix, check_finite=False), rhs,
                                              check_finite=False)
            assert np.array_equal(_solve_free(matrix, rhs).view(np.int64), expected.view(np.int64))
    singular = np.array([[1.0, 2.0], [2.0, 1.0]])                  # indefinite: least squares
    np.testing.assert_array_equal(_solve_free(singular, np.array([1.0, 0.0])),
                                  np.linalg.lstsq(singular, np.array([1.0, 0.0]), rcond=None)[0])


def test_take_rows_is_fancy_indexing():
    """contacts.take_rows(array, index) = array[index] for int32 and int64 indices, negative ones
    (counted from the end), repeats and empty ones; an index out of range raises as indexing does."""
    from tfibre.contacts import take_rows

    rng = np.random.default_rng(12)
    array = rng.normal(size=(500, 3))
    for index in (rng.integers(-500, 500, 3000), rng.integers(0, 500, 7).astype(np.int32),
                  np.zeros(0, np.int64), np.array([499, 499, -1, 0])):
        assert np.array_equal(take_rows(array, index), array[index])
    with pytest.raises(IndexError):
        take_rows(array, np.array([500]))


def test_bundles_are_scipys_connected_components_of_the_links():
    # lubrication._bundles by union-find: the same partition, numbered by the lowest fibre as
    # connected_components numbers it, on random link graphs (chains, stars, repeats, self pairs)
    from tfibre.lubrication import Links, _bundles

    rng = np.random.default_rng(7)
    for trial in range(400):
        count = int(rng.integers(1, 40))
        pool = rng.choice(500, size=int(rng.integers(2, 60)), replace=False)
        links = Links()
        links.add(rng.choice(pool, count), rng.choice(pool, count), np.ones(count), np.ones(count))
        labels, fibres = _bundles(links)
        expected_fibres, inverse = np.unique(np.concatenate([links.end_fibre, links.side_fibre]),
                                             return_inverse=True)
        graph = coo_matrix((np.ones(count), (inverse[:count], inverse[count:])),
                           shape=(len(expected_fibres), len(expected_fibres)))
        _, expected = connected_components(graph, directed=False)
        assert np.array_equal(fibres, expected_fibres) and np.array_equal(labels, expected)
    assert len(_bundles(Links())[0]) == 0


def test_planar_end_side_times_bisect_a_few_pairs_in_python_floats_bit_for_bit(monkeypatch):
    # up to SCALAR_EXITS brackets are bisected row by row (_planar_distance_one); the times,
    # ends and normals must be those of the NumPy bisection of every row together
    from tfibre import contacts

    rng = np.random.default_rng(11)
    e = np.array([0.0, 1.0, 0.0])

    def planar(shape):
        v = _vectors(rng, shape) * 0.1
        v[..., 1] = 0.0
        return v

    found = 0
    for trial in range(300):
        count = int(rng.integers(1, 6))
        xa = rng.uniform(0, 1.2, (count, 3)) * [1, 0, 1]
        xb = rng.uniform(0, 1.2, (count, 3)) * [1, 0, 1]
        pa, pb = planar((count, 3)), planar((count, 3))
        pa /= np.linalg.norm(pa, axis=1, keepdims=True)
        pb /= np.linalg.norm(pb, axis=1, keepdims=True)
        va, vb = planar((count, 3)), planar((count, 3))
        wa = planar((count, 3)); wa -= np.sum(wa * pa, axis=1, keepdims=True) * pa
        wb = planar((count, 3)); wb -= np.sum(wb * pb, axis=1, keepdims=True) * pb
        horizon = float(10.0 ** rng.uniform(-6, 0))
        args = (xa, va, pa, wa, xb, vb, pb, wb, horizon, e)
        scalar = contacts.planar_end_side_times(*args)
        with monkeypatch.context() as patch:
            patch.setattr(contacts, "SCALAR_EXITS", -1)
            vector = contacts.planar_end_side_times(*args)
        for got, want in zip(scalar, vector):
            assert np.array_equal(got, want)
        found += int(np.isfinite(scalar[0]).sum())
    assert found > 50                     # the comparison saw many contacts
