"""Run metrics: map accuracy, union of maps, composite score and its 0-100 normalisation."""

from __future__ import annotations

import numpy as np
import pytest

from zenfleet.config.schema import MappingConfig, ScoreConfig
from zenfleet.metrics import Normalisation, composite_score, map_accuracy, union_classes

# 2 x 3 ground truth: occupied where True
GT = np.array([[True, False, False],
               [False, True, False]])


def test_map_accuracy_exact_fractions():
    classes = np.array([
        [1, -1, -1, -1, 1, -1],    # perfect
        [0, 0, 0, 0, 0, 0],        # all unknown: all wrong
        [-1, 1, 1, 1, -1, 1],      # everything inverted
        [1, -1, 0, 0, 1, 1],       # 3 right, 2 unknown, 1 wrong
        [-1, -1, -1, -1, -1, -1],  # all free: the 4 free cells right
        [1, 1, 1, 1, 1, 1],        # all occupied: the 2 occupied cells right
    ], dtype=np.int8)
    acc = map_accuracy(classes, GT)
    assert acc.shape == (6,)
    np.testing.assert_allclose(acc, [1.0, 0.0, 0.0, 3 / 6, 4 / 6, 2 / 6], rtol=0, atol=1e-12)


def test_map_accuracy_unknown_is_wrong_for_both_classes():
    gt = np.array([True, False, True, False, True])
    assert map_accuracy(np.array([[0, 0, 1, -1, 1]]), gt)[0] == pytest.approx(3 / 5)
    assert map_accuracy(np.array([[1, 0, 0, -1, 0]]), gt)[0] == pytest.approx(2 / 5)
    assert map_accuracy(np.array([[1, -1, 1, -1, 1]]), gt)[0] == 1.0


def test_map_accuracy_accepts_int_ground_truth_and_flat_grid():
    classes = np.array([[1, -1, -1, -1, 1, -1], [1, 1, -1, -1, -1, -1]])
    np.testing.assert_allclose(map_accuracy(classes, GT.astype(np.int64)), [1.0, 4 / 6])
    np.testing.assert_allclose(map_accuracy(classes, GT.reshape(-1)), [1.0, 4 / 6])


def test_union_picks_most_confident_map_per_cell():
    logodds = np.array([
        [0.5, -3.0, 0.1, 0.0, 4.0],
        [-2.0, 1.0, -0.15, 0.25, -3.9],
        [0.1, 0.0, 0.05, -0.1, 0.0],
    ])
    fused = union_classes(logodds, MappingConfig())
    # cell 0: -2.0 free; 1: -3.0 free; 2: -0.15 below 0.2 -> unknown; 3: 0.25 occupied; 4: 4.0 occupied
    np.testing.assert_array_equal(fused, [-1, -1, 0, 1, 1])
    assert fused.dtype == np.int8 and fused.shape == (5,)


def test_union_is_not_a_majority_vote_nor_a_mean():
    # two mildly-free maps lose to one confidently occupied map; their mean (-0.1) would be unknown
    logodds = np.array([[-0.9], [-0.9], [1.5]])
    np.testing.assert_array_equal(union_classes(logodds, MappingConfig()), [1])


def test_union_threshold_is_strict_and_configurable():
    logodds = np.array([[0.2, -0.2, 0.21, -0.21, 1.0]])
    np.testing.assert_array_equal(union_classes(logodds, MappingConfig()), [0, 0, 1, -1, 1])
    np.testing.assert_array_equal(union_classes(logodds, MappingConfig(class_threshold=1.5)), [0, 0, 0, 0, 0])
    np.testing.assert_array_equal(union_classes(logodds, MappingConfig(class_threshold=0.0)), [1, -1, 1, -1, 1])


def test_union_then_accuracy():
    logodds = np.array([[2.0, 0.0, -1.0, 0.0, 0.0, 0.0],
                        [0.0, -0.5, 0.0, 0.0, 3.0, 0.1]])
    fused = union_classes(logodds, MappingConfig())
    np.testing.assert_array_equal(fused, [1, -1, -1, 0, 1, 0])
    assert map_accuracy(fused[None, :], GT)[0] == pytest.approx(4 / 6)


def test_score_config_defaults():
    w = ScoreConfig()
    assert (w.w_trans, w.w_map, w.w_energy) == (10.0, 1.0, 1.0)


@pytest.mark.parametrize("transport,map_pct,energy,expected", [
    (3, 80.0, 25.5, 84.5),
    (0, 0.0, 0.0, 0.0),
    (0, 50.0, 120.0, -70.0),
    (7, 100.0, 0.0, 170.0),
])
def test_composite_score_defaults(transport, map_pct, energy, expected):
    assert composite_score(transport, map_pct, energy, ScoreConfig()) == pytest.approx(expected)


def test_composite_score_custom_weights():
    w = ScoreConfig(w_trans=2.0, w_map=0.5, w_energy=3.0)
    assert composite_score(4, 60.0, 5.0, w) == pytest.approx(4 * 2.0 + 60.0 * 0.5 - 5.0 * 3.0) == 23.0
    assert composite_score(4, 60.0, 5.0, ScoreConfig(w_trans=0.0, w_map=0.0, w_energy=0.0)) == 0.0


def test_normalisation_min_to_0_max_to_100():
    scores = [40.0, 10.0, 20.0, 25.0]
    norm = Normalisation.fit(scores)
    assert (norm.score_min, norm.score_max) == (10.0, 40.0)
    np.testing.assert_allclose(norm.apply(scores), [100.0, 0.0, 100 / 3, 50.0])
    # applied later to other runs with the stored constants: not clipped
    np.testing.assert_allclose(norm.apply([55.0, -5.0]), [150.0, -50.0])
    assert norm.to_dict() == {"score_min": 10.0, "score_max": 40.0}
    assert Normalisation(**norm.to_dict()) == norm


def test_normalisation_negative_scores():
    norm = Normalisation.fit(np.array([-70.0, 170.0, 50.0]))
    np.testing.assert_allclose(norm.apply([-70.0, 170.0, 50.0]), [0.0, 100.0, 50.0])


def test_normalisation_constant_scores_give_50():
    norm = Normalisation.fit([12.5, 12.5, 12.5])
    out = norm.apply([12.5, 12.5, 12.5])
    assert out.shape == (3,)
    np.testing.assert_array_equal(out, [50.0, 50.0, 50.0])
    np.testing.assert_array_equal(Normalisation.fit([3.0]).apply([3.0, 4.0]), [50.0, 50.0])
    np.testing.assert_array_equal(Normalisation.fit([7, 7]).apply(np.array([7, 7])), [50.0, 50.0])
