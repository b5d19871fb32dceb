import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.sparse import csgraph

from jaxmarl_lab.dynamics.flocking import neighbours as neighbour_matrix
from jaxmarl_lab.metrics.network import (action_sum, connectivity, consensus_fraction,
                                         neighbour_counts, num_components,
                                         topology, topology_change)


def graph(n, edges):
    """Symmetric bool adjacency of ``n`` vertices with the given undirected edges."""
    a = np.zeros((n, n), bool)
    for i, j in edges:
        a[i, j] = a[j, i] = True
    return jnp.asarray(a)


def ones(n):
    return jnp.ones(n, bool)


def path(n):
    return graph(n, [(i, i + 1) for i in range(n - 1)])


def test_path_and_complete_graphs_are_connected():
    conn = jax.jit(connectivity)
    for n in (2, 3, 7, 17):
        assert float(conn(path(n), ones(n))) == 1.0
        full = graph(n, [(i, j) for i in range(n) for j in range(i + 1, n)])
        assert float(conn(full, ones(n))) == 1.0


def test_path_needs_enough_squarings():
    # a path of n = 2**k vertices has diameter n - 1, just under the reach 2**k of the
    # k = ceil(log2 n) squarings. In index order every vertex but 0 has a lower neighbour,
    # so any reach finds the one leader; ordered 0 - (n-1) - (n-2) - ... - 1, vertex 1's
    # only lower vertex is 0, n - 1 links away: one squaring fewer (reach 2**(k-1) < n - 1)
    # would count 1 as a second leader
    comps = jax.jit(num_components)
    for n in (8, 16, 32):
        assert int(comps(path(n), ones(n))) == 1
        order = [0, *range(n - 1, 0, -1)]
        worst = graph(n, list(zip(order[:-1], order[1:])))
        assert int(comps(worst, ones(n))) == 1, n  # one component


def test_components_match_scipy_on_random_graphs_past_one_word():
    # rows are packed 32 vertices to a uint32 word: 33 and 100 vertices take 2 and 4 words
    rng = np.random.default_rng(0)
    comps = jax.jit(num_components)
    for n in (1, 2, 15, 31, 32, 33, 64, 100):
        for density in (0.0, 1.0 / n, 2.0 / n, 0.5):
            a = rng.random((n, n)) < density
            act = rng.random(n) < 0.8
            keep = np.flatnonzero(act)
            sub = (a | a.T)[np.ix_(keep, keep)]
            want = csgraph.connected_components(sub, directed=False)[0] if keep.size else 0
            assert int(comps(jnp.asarray(a), jnp.asarray(act))) == want, (n, density)


def test_two_components_give_the_exact_fraction():
    a = graph(5, [(0, 1), (1, 2), (3, 4)])
    assert int(num_components(a, ones(5))) == 2
    assert float(connectivity(a, ones(5))) == pytest.approx(3 / 4)


def test_isolated_nodes():
    n = 6
    empty = graph(n, [])
    assert int(num_components(empty, ones(n))) == n
    assert float(connectivity(empty, ones(n))) == 0.0
    a = graph(n, [(0, 1), (1, 2), (2, 3), (3, 4)])  # vertex 5 isolated
    assert float(connectivity(a, ones(n))) == pytest.approx(4 / 5)


def test_inactive_nodes_are_not_vertices():
    # 0 - 1 - 2 joined only through 1: with 1 inactive, {0} and {2} are apart
    a = path(3)
    act = jnp.array([True, False, True])
    assert int(num_components(a, act)) == 2
    assert float(connectivity(a, act)) == 0.0
    # an inactive isolated vertex does not break a connected graph
    b = graph(4, [(0, 1), (1, 2)])
    assert float(connectivity(b, ones(4))) < 1.0
    assert float(connectivity(b, jnp.array([True, True, True, False]))) == 1.0
    # one or no active robot: C = 1 by definition
    assert float(connectivity(b, jnp.array([False, False, True, False]))) == 1.0
    assert float(connectivity(b, jnp.zeros(4, bool))) == 1.0


def test_neighbour_matrix_boundary_coincidence_and_mask():
    px = jnp.array([0.0, 3.0, 0.0, 0.0, 10.0])
    py = jnp.array([0.0, 4.0, 0.0, 5.0001, 0.0])
    adj = neighbour_matrix(px, py, ones(5), 5.0)
    chex.assert_shape(adj, (5, 5))
    assert adj.dtype == jnp.bool_
    assert bool(adj[0, 1]) and bool(adj[1, 0])          # distance exactly r_a: a link
    assert not bool(adj[0, 2])                          # coincident: distance 0, no link
    assert not bool(adj[0, 3])                          # just past r_a
    assert not bool(adj[:, 4].any())                    # far away
    assert not bool(jnp.diag(adj).any())
    np.testing.assert_array_equal(adj, adj.T)
    np.testing.assert_array_equal(neighbour_counts(adj), [1, 3, 1, 1, 0])
    masked = neighbour_matrix(px, py, jnp.array([True, False, True, True, True]), 5.0)
    assert not bool(masked[1].any()) and not bool(masked[:, 1].any())
    assert neighbour_counts(masked).dtype == jnp.int32


def test_self_loops_are_not_neighbours():
    # adj with its diagonal set: robot i is not its own neighbour (eq. 10: i != j)
    adj = graph(3, [(0, 1)]) | jnp.eye(3, dtype=bool)
    np.testing.assert_array_equal(neighbour_counts(adj), [1, 1, 0])
    # the same link set at both steps, self-loops only now: no topology change
    np.testing.assert_array_equal(topology_change(graph(3, [(0, 1)]), adj, ones(3)), [0, 0, 0])


def test_topology_count_change():
    prev = graph(4, [(0, 1), (0, 2)])
    now = graph(4, [(0, 1), (0, 2), (0, 3), (1, 3)])
    t = topology_change(prev, now, ones(4))
    # 0: 2 -> 3; 1: 1 -> 2; 2: 1 -> 1 same set; 3: 0 -> 2
    np.testing.assert_array_equal(t, [1, 1, 0, 2])
    assert int(topology(prev, now, ones(4))) == 4
    assert t.dtype == jnp.int32


def test_topology_same_count_swapped_neighbour():
    prev = graph(4, [(0, 1)])
    now = graph(4, [(0, 2)])
    # 0 keeps one neighbour but swaps 1 for 2: one index change; 1 loses, 2 gains
    np.testing.assert_array_equal(topology_change(prev, now, ones(4)), [1, 1, 1, 0])
    prev = graph(5, [(0, 1), (0, 2)])
    now = graph(5, [(0, 3), (0, 4)])
    np.testing.assert_array_equal(topology_change(prev, now, ones(5)), [2, 1, 1, 1, 1])


def test_topology_no_change_and_inactive():
    a = graph(4, [(0, 1), (1, 2), (2, 3)])
    np.testing.assert_array_equal(topology_change(a, a, ones(4)), [0, 0, 0, 0])
    assert int(topology(a, a, ones(4))) == 0
    # robot 3 drops out: with the current mask at both steps it is simply gone
    act = jnp.array([True, True, True, False])
    np.testing.assert_array_equal(topology_change(a, a, act), [0, 0, 0, 0])
    # with the previous mask its departure counts for its neighbour 2, and 3 scores zero
    np.testing.assert_array_equal(topology_change(a, a, act, ones(4)), [0, 0, 1, 0])


def test_action_measures_on_the_papers_examples():
    actions = jnp.array([0] * 6 + [1] * 9)
    assert int(action_sum(actions, ones(15))) == 24
    assert float(consensus_fraction(actions, ones(15), 4)) == pytest.approx(9 / 15)
    same = jnp.full(15, 2)
    assert int(action_sum(same, ones(15))) == 45
    assert float(consensus_fraction(same, ones(15), 4)) == 1.0
    assert int(action_sum(jnp.full(15, 1), ones(15))) == 30  # Fig. 20's converged value


def test_action_measures_skip_inactive_robots():
    actions = jnp.array([0, 0, 0, 3, 3])
    act = jnp.array([False, False, True, True, True])
    assert int(action_sum(actions, act)) == 1 + 4 + 4
    assert float(consensus_fraction(actions, act, 4)) == pytest.approx(2 / 3)
    assert float(consensus_fraction(actions, jnp.zeros(5, bool), 4)) == 0.0
    assert int(action_sum(actions, jnp.zeros(5, bool))) == 0
    one = jnp.array([False, False, False, True, False])
    assert float(consensus_fraction(actions, one, 4)) == 1.0  # a lone robot agrees with itself


def random_episode(key, n):
    kx, ky, ka, kb = jax.random.split(key, 4)
    px = jax.random.uniform(kx, (n,)) * 10
    py = jax.random.uniform(ky, (n,)) * 10
    active = jax.random.uniform(ka, (n,)) > 0.2
    actions = jax.random.randint(kb, (n,), 0, 4)
    return px, py, active, actions


def test_jit_and_vmap_match_single_calls():
    n, b, r_a = 12, 8, 3.0
    px, py, active, actions = jax.vmap(lambda k: random_episode(k, n))(
        jax.random.split(jax.random.PRNGKey(0), b))
    prev_px = px + 0.5

    def all_metrics(px, py, prev_px, active, actions):
        adj = neighbour_matrix(px, py, active, r_a)
        prev = neighbour_matrix(prev_px, py, active, r_a)
        return (adj, neighbour_counts(adj), connectivity(adj, active),
                topology_change(prev, adj, active), topology(prev, adj, active),
                consensus_fraction(actions, active, 4), action_sum(actions, active))

    batched = jax.jit(jax.vmap(all_metrics))(px, py, prev_px, active, actions)
    for i in range(b):
        single = all_metrics(px[i], py[i], prev_px[i], active[i], actions[i])
        chex.assert_trees_all_close(jax.tree.map(lambda x: x[i], batched), single)
    chex.assert_shape(batched[2], (b,))
    assert batched[2].dtype == jnp.float32 and batched[4].dtype == jnp.int32


def test_random_geometric_graph_matches_scipy():
    n = 50
    for seed, r_a in [(1, 1.0), (2, 1.8), (3, 2.5), (4, 4.0)]:
        px, py, active, _ = random_episode(jax.random.PRNGKey(seed), n)
        adj = neighbour_matrix(px, py, active, r_a)
        idx = np.flatnonzero(np.asarray(active))
        sub = np.asarray(adj)[np.ix_(idx, idx)]
        ref, _ = csgraph.connected_components(sub, directed=False)
        got = int(jax.jit(num_components)(adj, active))
        assert got == ref
        want = (idx.size - ref) / (idx.size - 1)
        assert float(jax.jit(connectivity)(adj, active)) == pytest.approx(want)


@pytest.mark.parametrize("n", [1, 15, 33])
def test_batch_axes_after_the_agent_axes_match_one_episode_at_a_time(n):
    # the flocking world's layout: adj [n, n, *b], active [n, *b] (two batch axes here);
    # 33 robots take two words a row
    rng = np.random.default_rng(n)
    b = (3, 4)
    prev = rng.random((n, n) + b) < 2.0 / n
    adj = rng.random((n, n) + b) < 2.0 / n
    active = rng.random((n,) + b) < 0.8
    prev_active = rng.random((n,) + b) < 0.8

    def measures(p, a, act, pact):
        return (num_components(a, act), connectivity(a, act), neighbour_counts(a),
                topology_change(p, a, act), topology(p, a, act), topology(p, a, act, pact))

    args = (prev, adj, active, prev_active)
    batched = jax.jit(measures)(*args)
    one_at_a_time = measures
    for _ in b:  # one episode's arrays inside, the batch axes last outside
        one_at_a_time = jax.vmap(one_at_a_time, in_axes=-1, out_axes=-1)
    chex.assert_trees_all_equal(batched, jax.jit(one_at_a_time)(*args))
    chex.assert_shape(batched[0], b)


def test_batch_axes_that_do_not_match_are_refused():
    # active [n] against adj [n, n, n]: broadcasting would pair every robot with a run
    with pytest.raises(ValueError, match="does not match"):
        num_components(jnp.zeros((3, 3, 3), bool), jnp.ones(3, bool))
    with pytest.raises(ValueError, match="does not match"):
        topology(jnp.zeros((3, 3)), jnp.zeros((3, 3, 3), bool), jnp.ones(3, bool))
