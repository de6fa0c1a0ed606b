"""Topology families at any N: MH with several modules and bridges, random geometric graphs."""

from __future__ import annotations

import numpy as np
import pytest

from zenfleet.config import load_config
from zenfleet.topologies import build_topology, graphs


def test_mh_with_two_bridges_between_each_pair_of_modules():
    a = graphs.modular_hierarchical(20, 4, bridges=2)
    blocks = graphs.module_blocks(20, 4)
    between = {(i, j) for i, j in graphs.edges_of(a) if i // 5 != j // 5}
    assert between == {(3, 8), (2, 7), (8, 13), (7, 12), (13, 18), (12, 17)}
    for block in blocks:
        idx = np.array(block)
        assert a[np.ix_(idx, idx)].sum() == 5 * 4  # complete modules
    assert (a == a.T).all() and not a.diagonal().any()


def test_the_paper_mh_is_unchanged_with_one_bridge():
    assert graphs.edges_of(graphs.modular_hierarchical(10, 2)) == graphs.edges_of(
        graphs.modular_hierarchical(10, 2, bridges=1))
    assert [e for e in graphs.edges_of(graphs.modular_hierarchical(10, 2)) if e[0] < 5 <= e[1]] == [(3, 8)]


def test_mh_dropout_moves_each_lost_bridge_to_its_nearest_survivor():
    topo = build_topology(load_config(None, ["topology.bridges=2"]).topology, 10)
    alive = np.ones(10, dtype=bool)
    alive[[3, 7]] = False  # bridge carriers 3 (of 3-8) and 7 (of 2-7)
    after = topo.after_dropout(alive, "preserve")
    between = {(i, j) for i, j in graphs.edges_of(after) if i < 5 <= j}
    assert between == {(2, 8), (2, 6)}  # 3 -> 2 (nearest survivor, lower id on ties), 7 -> 6


def test_random_geometric_graph_is_seeded_and_near_its_mean_degree():
    a, pos = graphs.random_geometric_graph(200, 6.0, seed=3)
    b, _ = graphs.random_geometric_graph(200, 6.0, seed=3)
    assert (a == b).all() and pos.shape == (200, 2) and (pos >= 0).all() and (pos <= 10).all()
    assert 4.5 < a.sum(axis=1).mean() < 6.5  # edge effects lower it a little
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    radius = np.sqrt(6.0 * 100 / (np.pi * 199))
    assert (a == ((d <= radius) & ~np.eye(200, dtype=bool))).all()


def test_rgg_topology_from_config_and_its_dropout_is_removal():
    cfg = load_config(None, ['topology.name="rgg"', "topology.rgg_degree=3.0", "topology.rgg_seed=7"]).topology
    topo = build_topology(cfg, 20)
    assert topo.name == "rgg" and (topo.adjacency == graphs.random_geometric_graph(20, 3.0, 7)[0]).all()
    alive = np.ones(20, dtype=bool)
    alive[:5] = False
    assert (topo.after_dropout(alive, "preserve") == topo.after_dropout(alive, "none")).all()


@pytest.mark.parametrize("override, key", [("topology.bridges=0", "topology.bridges"),
                                           ("topology.rgg_degree=0.0", "topology.rgg_degree")])
def test_bad_family_parameters_name_the_key(override, key):
    from zenfleet.config import ConfigError

    with pytest.raises(ConfigError) as err:
        load_config(None, [override])
    assert err.value.key == key
