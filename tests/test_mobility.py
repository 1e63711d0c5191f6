"""Single-body mobilities against their defining slender-body integrals (eqs 2.2, 2.3, 2.7-2.10)."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from tfibre import mobility


def _force_density_from_velocity(direction, velocity, spin, aspect_ratio):
    """f(s) from (2.7) with u = 0: (x' + s p') = log(2r)/(4 pi) (I + p p) f(s)."""
    inverse = (np.eye(3) - 0.5 * np.outer(direction, direction)) * 4 * math.pi / math.log(2 * aspect_ratio)
    return lambda s: inverse @ (velocity + s * spin)


@pytest.mark.parametrize("aspect_ratio", [5.0, 20.0, 500.0])
def test_rigid_motion_from_eqs_2_2_and_2_3_balances_force_and_torque_of_slender_body_integral(aspect_ratio):
    rng = np.random.default_rng(3)
    for _ in range(5):
        p = rng.standard_normal(3)
        p /= np.linalg.norm(p)
        force = rng.standard_normal(3)
        lam = rng.uniform(-0.5, 0.5)
        velocity, spin = mobility.fibre_velocity(p, force, lam * force, aspect_ratio)
        f = _force_density_from_velocity(p, velocity, spin, aspect_ratio)
        net = np.array([quad(lambda s: f(s)[i], -0.5, 0.5)[0] for i in range(3)])
        torque = np.array([quad(lambda s: np.cross(s * p, f(s))[i], -0.5, 0.5)[0] for i in range(3)])
        stresslet = quad(lambda s: s * p @ f(s), -0.5, 0.5)[0]
        # (2.10): the fluid force balances the contact force and its torque p ^ lambda N;
        # a rigid fibre in no flow has zero stresslet (2.11) with u = 0
        np.testing.assert_allclose(net, force, atol=1e-10)
        np.testing.assert_allclose(torque, np.cross(p, lam * force), atol=1e-10)
        assert abs(stresslet) < 1e-10
        assert abs(spin @ p) < 1e-12          # dp/dt stays perpendicular to p


def test_mobility_coefficients_have_closed_forms():
    r = 20.0
    assert mobility.fibre_translational_mobility(r) == pytest.approx(math.log(40) / (4 * math.pi))
    assert mobility.fibre_rotational_mobility(r) == pytest.approx(3 * math.log(40) / math.pi)
    sigma = 0.5
    # weight 3 pi sigma and Stokes mobility 1/(3 pi sigma): an isolated sphere falls at U0 = 1
    assert mobility.sphere_weight(sigma) * mobility.sphere_mobility(sigma) == pytest.approx(1.0)


def test_fibre_moves_twice_as_fast_along_its_axis_as_across_it():
    p = np.array([0.0, 0.0, 1.0])
    along, _ = mobility.fibre_velocity(p, p, np.zeros(3), 20.0)
    across, _ = mobility.fibre_velocity(p, np.array([1.0, 0, 0]), np.zeros(3), 20.0)
    assert along[2] == pytest.approx(2 * across[0])


def _dense_mobility(directions, aspect_ratio, sphere_diameter):
    """The block-diagonal mobility matrix of the sphere and fibres, written out."""
    blocks = [np.eye(3) / (3 * math.pi * sphere_diameter)]
    for p in directions:
        pp = np.outer(p, p)
        blocks.append(math.log(2 * aspect_ratio) / (4 * math.pi) * (np.eye(3) + pp))
        blocks.append(3 * math.log(2 * aspect_ratio) / math.pi * (np.eye(3) - pp))
    size = 3 * len(blocks)
    dense = np.zeros((size, size))
    for k, block in enumerate(blocks):
        dense[3 * k:3 * k + 3, 3 * k:3 * k + 3] = block
    return dense


def test_isolated_bodies_operator_equals_the_dense_block_diagonal_matrix():
    from tfibre.state import Contacts, State

    rng = np.random.default_rng(8)
    directions = rng.standard_normal((7, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    state = State(0.0, np.zeros(3), rng.uniform(0, 5, (7, 3)), directions, Contacts())
    operator = mobility.IsolatedBodies(aspect_ratio=35.0, sphere_diameter=0.3, fibre_count=7)
    bodies = np.array([1, 4, 5])
    forces = rng.standard_normal((3 + 6 * len(bodies), 4))
    expected = _dense_mobility(directions[bodies], 35.0, 0.3) @ forces
    np.testing.assert_allclose(operator.apply(state, bodies, forces), expected, rtol=1e-13, atol=1e-14)
    free = operator.free_velocity(state, bodies)
    assert free.shape == (3 + 6 * 3,) and free[2] == pytest.approx(-1.0) and not free[3:].any()


def test_which_fibres_move_is_the_mobility_s_choice():
    cluster = np.array([2, 3])
    assert mobility.IsolatedBodies(20, 0.5, 6).movers(None, cluster).tolist() == [2, 3]
    assert mobility.IsolatedBodies(20, 0.5, 6, pinned=True).movers(None, cluster).size == 0
    everyone = mobility.IsolatedBodies(20, 0.5, 6, rule="all")
    assert everyone.movers(None, cluster).tolist() == list(range(6))
    assert everyone.coupled(np.arange(6), np.array([3, 2, 3])).tolist() == [2, 3]


def _dense_apply(operator, state, bodies, forces):
    """IsolatedBodies.apply before it skipped the all-zero blocks: every block by one formula."""
    rows = forces.T
    count = rows.shape[0]
    out = np.empty(forces.shape)
    out[0:3] = operator.sphere * rows[:, 0:3].T
    if len(bodies):
        p = state.directions[bodies]
        blocks = rows[:, 3:].reshape(count, len(bodies), 2, 3)
        jx, jp = blocks[:, :, 0, :], blocks[:, :, 1, :]
        vx = operator.translational * (jx + np.einsum("kmi,mi->km", jx, p)[..., None] * p)
        vp = operator.rotational * (jp - np.einsum("kmi,mi->km", jp, p)[..., None] * p)
        out[3:] = np.stack([vx, vp], axis=2).reshape(count, -1).T
    return out


def _random_contacts(contacts, fibres, distinct=False):
    """(rng, operator, state, bodies, pairs, normal, lam): `contacts` random contacts (the sphere
    or a moving fibre against a moving fibre) on `fibres` moving fibres of fibres + 5;
    `distinct`: never a fibre against itself. normal[0, 1] = 0 (-0 entries where side * 0)."""
    from tfibre.state import SPHERE

    rng = np.random.default_rng(contacts)
    operator = mobility.IsolatedBodies(20.0, 2.0, fibres + 5)
    directions = rng.standard_normal((fibres + 5, 3))
    state = type("S", (), {"directions": directions / np.linalg.norm(directions, axis=1, keepdims=True)})()
    bodies = np.sort(rng.choice(fibres + 5, fibres, replace=False))
    a = rng.choice(np.concatenate([[SPHERE], bodies]), contacts)
    b = rng.choice(bodies, contacts)
    if distinct:
        b = np.where(a == b, bodies[(np.searchsorted(bodies, b) + 1) % fibres], b)
    normal = rng.standard_normal((contacts, 3))
    normal[0, 1] = 0.0
    lam = rng.uniform(-0.5, 0.5, (contacts, 2))
    return rng, operator, state, bodies, np.column_stack([a, b]), normal, lam


@pytest.mark.parametrize("contacts, fibres", [(1, 1), (4, 3), (40, 30), (250, 220)])
def test_operator_on_sparse_jacobians_is_the_dense_formula_bit_for_bit(contacts, fibres):
    """M J^T computed block by block where J^T has a bit set equals the dense formula, zeros
    (and a block of -0 entries) included; also on a dense random F."""
    from tfibre.constraints import jacobian

    rng, operator, state, bodies, pairs, normal, lam = _random_contacts(contacts, fibres)
    J = jacobian(pairs, lam, normal, bodies, fibres + 5)
    J[0, 3:9] = -0.0                                      # a block of negative zeros only
    dense = rng.standard_normal(J.shape)
    for forces in (J.T, dense.T, np.ascontiguousarray(dense.T)):        # the last: the dense path
        fast, slow = operator.apply(state, bodies, forces), _dense_apply(operator, state, bodies, forces)
        assert fast.flags.c_contiguous and slow.flags.c_contiguous
        assert np.array_equal(fast.view(np.int64), slow.view(np.int64))      # signs of zeros too


@pytest.mark.parametrize("contacts, fibres", [(40, 30), (250, 220)])
def test_sparse_contact_system_is_the_dense_one(contacts, fibres):
    """The large-system route (constraints.assemble from SPARSE_FROM contacts): J built from
    its entries equals the dense J, M J^T from the sparse J^T equals the dense scan bit for
    bit, and the Delassus matrix summed over J's non-zeros equals the dense product to
    rounding."""
    from tfibre.constraints import ContactSystem, jacobian

    rng, operator, state, bodies, pairs, normal, lam = _random_contacts(contacts, fibres, distinct=True)
    J = jacobian(pairs, lam, normal, bodies, fibres + 5)
    sparse_J = jacobian(pairs, lam, normal, bodies, fibres + 5, sparse=True)
    fast = operator.apply(state, bodies, sparse_J.T)
    slow = operator.apply(state, bodies, J.T)
    for sparse, full in ((sparse_J, J), (fast, slow)):     # stored entries bit for bit, zeros elsewhere
        entries = sparse.tocoo()
        assert np.array_equal(entries.data.view(np.int64), full[entries.row, entries.col].view(np.int64))
        assert np.array_equal(sparse.toarray(), full)
    rows = np.arange(contacts)
    dense_system = ContactSystem(rows, bodies, None, lam, normal, J, slow, None)
    sparse_system = ContactSystem(rows, bodies, None, lam, normal, sparse_J, fast, None)
    scale = np.abs(dense_system.delassus).max()
    np.testing.assert_allclose(sparse_system.delassus, dense_system.delassus, rtol=0, atol=1e-14 * scale)
    force = rng.uniform(0, 1, contacts)
    np.testing.assert_allclose(sparse_system.mobility_jt @ force, slow @ force, rtol=0, atol=1e-14 * np.abs(slow).max())


@pytest.mark.parametrize("contacts, fibres", [(1, 1), (4, 3), (40, 30), (250, 220), (300, 40), (200, 3), (400, 2)])
def test_contact_blocks_are_the_sparse_route_bit_for_bit(contacts, fibres):
    """constraints.ContactBlocks (the large-system route without scipy.sparse): J, M J^T,
    J v, M J^T f and J M J^T equal the CSR route's bit for bit (signs of zeros too; a normal
    with a zero component gives -0 entries), on systems from one contact to 400, with few
    bodies (many contacts on each: long sums; of 400 on the sphere and two fibres about 130
    are on the sphere, its block summed apart) and many; and the sparse J M J^T (the large
    LCP's, MobilityBlocks.sparse_delassus) stores the dense one's entries bit for bit."""
    from tfibre.constraints import ContactBlocks, jacobian

    rng, operator, state, bodies, pairs, normal, lam = _random_contacts(contacts, fibres, distinct=True)
    count = fibres + 5
    sparse_J = jacobian(pairs, lam, normal, bodies, count, sparse=True)
    sparse_W = operator.apply(state, bodies, sparse_J.T)
    slot = np.full(count, -1, np.int64)
    slot[bodies] = np.arange(len(bodies))
    blocks = ContactBlocks(pairs, lam, normal, slot, len(bodies))
    W = blocks.mobility_jt(state, bodies, operator)
    velocity, force = rng.normal(size=sparse_J.shape[1]), rng.uniform(0.0, 1.0, contacts)
    force[::3] = 0.0
    for got, expected in ((blocks.toarray(), sparse_J.toarray()), (W.toarray(), sparse_W.toarray()),
                          (blocks @ velocity, sparse_J @ velocity), (W @ force, sparse_W @ force),
                          (W.delassus(), (sparse_J @ sparse_W).toarray()),
                          (W.sparse_delassus().toarray(), W.delassus())):
        assert got.shape == expected.shape
        assert np.array_equal(got.view(np.int64), expected.view(np.int64))


@pytest.mark.parametrize("contacts, fibres", [(4, 3), (250, 220), (300, 40), (400, 2)])
def test_the_split_delassus_is_the_delassus_matrix_to_rounding(contacts, fibres):
    """MobilityBlocks.split_delassus (the large LCP's A: the fibres' part sparse, the sphere's
    block as its rank-3 factors V W^T) has the dense J M J^T's entries, diagonal, products
    and principal blocks to rounding; |F| x + |V| |W|^T x bounds |A| x; its symmetry test
    passes, and fails once W is no longer V times a symmetric 3 x 3."""
    from tfibre.constraints import ContactBlocks

    rng, operator, state, bodies, pairs, normal, lam = _random_contacts(contacts, fibres, distinct=True)
    slot = np.full(fibres + 5, -1, np.int64)
    slot[bodies] = np.arange(len(bodies))
    W = ContactBlocks(pairs, lam, normal, slot, len(bodies)).mobility_jt(state, bodies, operator)
    dense, split = W.delassus(), W.split_delassus()
    scale = np.abs(dense).max()
    assert len(split.on_sphere) == np.count_nonzero(pairs[:, 0] < 0)
    for got, expected in ((split.toarray(), dense), (split.tocsr().toarray(), dense),
                          (split.diagonal(), np.diag(dense))):
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-14 * scale)
    vector = rng.normal(size=contacts)
    np.testing.assert_allclose(split @ vector, dense @ vector, rtol=0, atol=1e-13 * scale * np.abs(vector).sum())
    assert np.all(split.absolute_product(np.abs(vector)) >= np.abs(dense) @ np.abs(vector) * (1 - 1e-12))
    assert split.largest_entry() == pytest.approx(scale, rel=1e-14)
    keep = np.sort(rng.choice(contacts, max(1, contacts // 2), replace=False))
    np.testing.assert_allclose(split.principal(keep).toarray(), dense[np.ix_(keep, keep)], rtol=0, atol=1e-14 * scale)
    assert split.is_symmetric(1e-12 * scale)
    if len(split.on_sphere) > 1:            # one contact's 1 x 1 block is symmetric whatever W is
        split.mobile[:, 0] += 1e-6 * split.largest_entry() * split.rows[:, 1] / np.abs(split.rows).max() ** 2
        block = split.rows @ split.mobile.T
        assert np.abs(block - block.T).max() > 1e-12 * scale
        assert not split.is_symmetric(1e-12 * scale)


@pytest.mark.parametrize("contacts, fibres, on_sphere, split_form",
                         [(4, 3, 0, False), (300, 40, 0, False), (400, 2, 0, False), (300, 200, 150, True),
                          (600, 400, 40, False), (600, 400, 300, True)])
def test_the_large_lcp_takes_the_split_form_only_where_the_sphere_block_outweighs_the_rest(
        contacts, fibres, on_sphere, split_form):
    """MobilityBlocks.lcp_delassus: a SplitDelassus where the sphere's K_s^2 block outnumbers
    the fibres' terms (`on_sphere` of the contacts moved onto the sphere: a large sphere's
    cluster), else sparse_delassus's CSR matrix bit for bit (few sphere contacts, or many on
    few fibres: Woodbury's extra right-hand sides cost more than the block saves)."""
    import scipy.sparse

    from tfibre.constraints import ContactBlocks, SplitDelassus
    from tfibre.state import SPHERE

    rng, operator, state, bodies, pairs, normal, lam = _random_contacts(contacts, fibres, distinct=True)
    pairs[:on_sphere, 0] = SPHERE
    slot = np.full(fibres + 5, -1, np.int64)
    slot[bodies] = np.arange(len(bodies))
    W = ContactBlocks(pairs, lam, normal, slot, len(bodies)).mobility_jt(state, bodies, operator)
    chosen, split = W.lcp_delassus(), W.split_delassus()
    _, _, passes = W._delassus_terms(sphere_block=False)
    assert (len(split.on_sphere) ** 2 > sum(len(i) for i, _, _ in passes)) == split_form
    if split_form:
        assert isinstance(chosen, SplitDelassus)
        np.testing.assert_array_equal(chosen.toarray(), split.toarray())
    else:
        assert scipy.sparse.issparse(chosen)
        one = W.sparse_delassus()
        for got, expected in ((chosen.indptr, one.indptr), (chosen.indices, one.indices),
                              (chosen.data.view(np.int64), one.data.view(np.int64))):
            np.testing.assert_array_equal(got, expected)
