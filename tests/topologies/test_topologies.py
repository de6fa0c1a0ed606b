"""Topology presets (exact adjacency), generalisations, files, statistics and dropout rewiring."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

from zenfleet.config import ConfigError, load_config
from zenfleet.topologies import SW10_EDGES, build_topology, graph_stats
from zenfleet.topologies.adjacency_file import load_adjacency
from zenfleet.topologies.graphs import edges_of, from_edges, ring, watts_strogatz

REPO_CONFIGS = __import__("pathlib").Path(__file__).resolve().parents[2] / "configs"


def topo(name: str, n: int = 10, *extra: str):
    cfg = load_config(None, [f"topology.name={name}", *extra])
    return build_topology(cfg.topology, n)


def test_fc_is_k10():
    a = topo("fc").adjacency
    assert a.sum() == 90 and not a.diagonal().any() and (a == a.T).all()


def test_ring_is_c10_by_id():
    assert edges_of(topo("ring").adjacency) == sorted([(i, i + 1) for i in range(9)] + [(0, 9)])


def test_mh_is_two_complete_modules_and_bridge_3_8():
    t = topo("mh")
    expected = {(i, j) for i in range(5) for j in range(i + 1, 5)}
    expected |= {(i, j) for i in range(5, 10) for j in range(i + 1, 10)} | {(3, 8)}
    assert set(edges_of(t.adjacency)) == expected
    assert t.modules == ((0, 1, 2, 3, 4), (5, 6, 7, 8, 9))


def test_sw_is_the_pinned_rewired_ring_and_differs_from_the_ring():
    t = topo("sw")
    assert edges_of(t.adjacency) == sorted(SW10_EDGES)
    assert not np.array_equal(t.adjacency, ring(10))
    # networkx still produces the pinned list (if this fails after an upgrade, the preset is still pinned).
    assert edges_of(watts_strogatz(10, 2, 0.1, 1)) == sorted(SW10_EDGES)
    # ... and a third of seeds would have given the plain ring: the reason for pinning.
    same = [s for s in range(30) if np.array_equal(watts_strogatz(10, 2, 0.1, s), ring(10))]
    assert 0 in same and len(same) >= 5


def test_sw_edge_list_file_matches_the_pinned_preset():
    a = load_adjacency(REPO_CONFIGS / "topologies" / "sw_n10_k2_p0.1_seed1.edges", 10)
    assert np.array_equal(a, topo("sw").adjacency)


def test_sw4_is_a_rewired_k4_lattice():
    a = topo("sw4").adjacency
    lattice = watts_strogatz(10, 4, 0.0, 0)
    assert a.sum() == lattice.sum() and not np.array_equal(a, lattice)


@pytest.mark.parametrize("n", [2, 3, 7, 20, 50])
def test_families_generalise_to_any_n(n):
    assert topo("fc", n).adjacency.sum() == n * (n - 1)
    assert topo("ring", n).adjacency.sum() == (2 * n if n > 2 else 2)
    mh = topo("mh", n, "topology.modules=3" if n >= 3 else "topology.modules=2")
    stats = graph_stats(mh.adjacency)
    assert stats["connected"]
    assert len(mh.modules) == (3 if n >= 3 else 2)
    assert graph_stats(topo("sw", n).adjacency)["edges"] == (n if n > 3 else n * (n - 1) // 2)


def test_mh_with_m_modules_has_m_minus_1_bridges():
    t = topo("mh", 20, "topology.modules=4")
    a = t.adjacency
    within = sum(len(m) * (len(m) - 1) // 2 for m in t.modules)
    assert graph_stats(a)["edges"] == within + 3


def test_statistics_on_known_graphs():
    fc = graph_stats(topo("fc").adjacency)
    assert fc["clustering"] == 1.0 and fc["mean_path_length"] == 1.0
    assert fc["algebraic_connectivity"] == pytest.approx(10)
    r = graph_stats(topo("ring").adjacency)
    assert r["clustering"] == 0.0 and r["degrees"] == [2] * 10 and r["diameter"] == 5
    assert r["mean_path_length"] == pytest.approx(nx.average_shortest_path_length(nx.cycle_graph(10)))
    assert r["algebraic_connectivity"] == pytest.approx(2 - 2 * np.cos(2 * np.pi / 10))
    mh = graph_stats(topo("mh").adjacency)
    assert mh["degrees"][3] == 5 and mh["degrees"][0] == 4 and mh["connected"]
    split = graph_stats(from_edges(4, [(0, 1), (2, 3)]))
    assert split["components"] == 2 and not split["connected"] and split["algebraic_connectivity"] == 0.0


def test_files_npy_csv_and_edge_list(tmp_path):
    a = topo("mh").adjacency
    np.save(tmp_path / "a.npy", a.astype(int))
    np.savetxt(tmp_path / "a.csv", a.astype(int), delimiter=",", fmt="%d")
    (tmp_path / "a.edges").write_text("# mh\n" + "\n".join(f"{i} {j}" for i, j in edges_of(a)) + "\n")
    for name in ("a.npy", "a.csv", "a.edges"):
        t = topo("custom", 10, f'topology.path="{tmp_path / name}"')
        assert np.array_equal(t.adjacency, a), name


def test_directed_matrix_is_kept(tmp_path):
    a = np.zeros((3, 3), dtype=int)
    a[1, 0] = 1  # 1 hears 0, 0 does not hear 1
    np.save(tmp_path / "d.npy", a)
    t = topo("custom", 3, f'topology.path="{tmp_path / "d.npy"}"')
    assert t.senders_to(1).tolist() == [0] and t.senders_to(0).tolist() == []
    assert graph_stats(t.adjacency)["directed"]


@pytest.mark.parametrize("content,fragment", [
    ("0 1\n1 x\n", "two robot ids"), ("0 12\n", "out of range"), ("3 3\n", "self-loop"),
])
def test_bad_edge_lists_name_the_key(tmp_path, content, fragment):
    (tmp_path / "bad.edges").write_text(content)
    with pytest.raises(ConfigError) as info:
        topo("custom", 10, f'topology.path="{tmp_path / "bad.edges"}"')
    assert info.value.key == "topology.path" and fragment in str(info.value)


def test_bad_matrices_name_the_key(tmp_path):
    np.save(tmp_path / "small.npy", np.zeros((3, 3)))
    np.save(tmp_path / "loop.npy", np.eye(10))
    np.save(tmp_path / "two.npy", np.full((10, 10), 2))
    for name, fragment in (("small.npy", "10 x 10"), ("loop.npy", "diagonal"), ("two.npy", "0 or 1"),
                           ("missing.npy", "not found")):
        with pytest.raises(ConfigError, match=fragment):
            topo("custom", 10, f'topology.path="{tmp_path / name}"')
    with pytest.raises(ConfigError) as info:
        load_config(None, ["topology.name=custom"])
    assert info.value.key == "topology.path"


def _alive(dead, n=10):
    alive = np.ones(n, dtype=bool)
    alive[list(dead)] = False
    return alive


def test_dropout_none_just_removes():
    t = topo("ring")
    a = t.after_dropout(_alive([3]), "none")
    assert not a[3].any() and not a[:, 3].any()
    assert not a[2, 4] and a[4, 5]  # the ring is broken, not closed


def test_dropout_preserve_closes_the_ring_over_survivors():
    a = topo("ring").after_dropout(_alive([3, 7]), "preserve")
    assert set(edges_of(a)) == {(0, 1), (1, 2), (2, 4), (4, 5), (5, 6), (6, 8), (8, 9), (0, 9)}


def test_dropout_preserve_keeps_fc_complete():
    a = topo("fc").after_dropout(_alive([0, 5]), "preserve")
    assert a.sum() == 8 * 7 and not a[0].any()


def test_dropout_preserve_restores_the_mh_bridge():
    t = topo("mh")
    a = t.after_dropout(_alive([3]), "preserve")
    assert not a[3].any()
    assert a[2, 8] or a[4, 8]  # a surviving member of module 0 took over the bridge
    assert graph_stats(a, np.flatnonzero(_alive([3])))["connected"]
    removed = t.after_dropout(_alive([3]), "none")
    assert not graph_stats(removed, np.flatnonzero(_alive([3])))["connected"]  # plain removal cuts MH in two


def test_dropout_preserve_regenerates_sw_over_survivors():
    t = topo("sw4")
    a = t.after_dropout(_alive([1, 2]), "preserve")
    keep = np.flatnonzero(_alive([1, 2]))
    assert np.array_equal(a[np.ix_(keep, keep)], watts_strogatz(8, 4, 0.1, 1))

def test_for_run_rewires_only_when_robots_drop_out():
    from zenfleet.config.schema import TopologyConfig
    from zenfleet.topologies import build_topology, without_inactive

    topo = build_topology(TopologyConfig(name="ring"), 6)
    assert (topo.for_run([], "preserve") == topo.adjacency).all()
    a = topo.for_run([2], "preserve")
    assert a[3, 1] and a[1, 3] and not a[2].any() and not a[:, 2].any()  # the ring closes over the survivors
    cut = without_inactive(topo.adjacency, np.array([True, True, False, True, True, True]))
    assert not cut[3, 1] and not cut[2].any() and cut[3, 4]  # live faults cut, never rewire
