"""Link faults: loss statistics, bursts, determinism, cuts, partitions, delay (pure)."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from zenfleet.fault_injection.links import LinkFaults, uniform
from zenfleet.fault_injection.state import FaultError, FaultState, FaultTimeline, apply, parse_groups, parse_links


def faults(seed: int = 7, **state) -> LinkFaults:
    return LinkFaults(seed, FaultTimeline([0], [FaultState(**state)]))


def test_bernoulli_loss_within_3_sigma_and_uncorrelated():
    lf = faults(loss=0.3)
    n = 60_000
    drops = np.array([lf.lost(j, i, t) for t in range(n // 20) for j in range(5) for i in range(5) if i != j])
    assert len(drops) >= 50_000
    p = drops.mean()
    sigma = math.sqrt(0.3 * 0.7 / len(drops))
    assert abs(p - 0.3) < 3 * sigma, (p, sigma)
    per_link = np.array([lf.lost(2, 3, t) for t in range(50_000)], dtype=float)
    x = per_link - per_link.mean()
    lag1 = (x[1:] * x[:-1]).mean() / x.var()
    assert abs(lag1) < 3 / math.sqrt(len(x)), lag1  # independent messages: near zero


@pytest.mark.parametrize("mean,length", [(0.2, 5.0), (0.3, 2.0), (0.1, 10.0)])
def test_gilbert_elliott_mean_loss_and_burst_length(mean, length):
    lf = faults(burst_loss=mean, burst_length=length)
    seq = np.array([lf.lost(1, 4, t) for t in range(100_000)])
    bursts, run = [], 0
    for d in seq:
        if d:
            run += 1
        elif run:
            bursts.append(run)
            run = 0
    assert seq.mean() == pytest.approx(mean, abs=0.02)
    assert np.mean(bursts) == pytest.approx(length, rel=0.1)
    x = seq - seq.mean()
    r = 1 / length
    p = mean * r / (1 - mean)
    assert (x[1:] * x[:-1]).mean() / x.var() == pytest.approx(1 - p - r, abs=0.02)  # the chain's lag-1 memory


def test_same_seed_same_pattern_in_any_order_and_another_seed_differs():
    a, b = faults(seed=3, loss=0.4), faults(seed=3, loss=0.4)
    keys = [(j, i, t) for t in range(200) for j in range(4) for i in range(4) if i != j]
    first = {k: a.lost(*k) for k in keys}
    shuffled = keys[:]
    random.Random(0).shuffle(shuffled)
    assert {k: b.lost(*k) for k in shuffled} == first
    ge1, ge2 = faults(seed=3, burst_loss=0.3, burst_length=4), faults(seed=3, burst_loss=0.3, burst_length=4)
    assert [ge1.lost(0, 1, t) for t in range(500)] == [ge2.lost(0, 1, t) for t in reversed(range(500))][::-1]
    c = faults(seed=4, loss=0.4)
    assert {k: c.lost(*k) for k in keys} != first
    assert uniform(1, 2, 3, 4, 5) == uniform(1, 2, 3, 4, 5) != uniform(1, 2, 3, 4, 6)


def test_cut_partition_and_override_hit_only_their_links():
    n = 10
    state = apply(FaultState(), "cut", "3-8", (), n)
    lf = LinkFaults(0, FaultTimeline([0], [state]))
    assert lf.lost(3, 8, 5) and lf.lost(8, 3, 5) and not lf.lost(3, 4, 5) and not lf.lost(2, 8, 5)
    one_way = LinkFaults(0, FaultTimeline([0], [apply(FaultState(), "cut", "3>8", (), n)]))
    assert one_way.lost(3, 8, 0) and not one_way.lost(8, 3, 0)
    split = LinkFaults(0, FaultTimeline([0], [apply(FaultState(), "partition", "0-4/5-9", (), n)]))
    assert split.lost(1, 7, 0) and split.lost(9, 0, 0) and not split.lost(1, 3, 0) and not split.lost(5, 9, 0)
    healed = apply(apply(state, "partition", "0-4/5-9", (), n), "heal", "", (), n)
    assert healed.cuts == frozenset() and healed.partition == ()
    over = LinkFaults(0, FaultTimeline([0], [apply(FaultState(loss=0.0), "loss", "2-5", (1.0,), n)]))
    assert over.lost(2, 5, 1) and over.lost(5, 2, 1) and not over.lost(2, 6, 1)


def test_timeline_changes_apply_from_their_tick():
    timeline = FaultTimeline()
    timeline.change(10, FaultState(loss=1.0))
    timeline.change(20, FaultState(cuts=frozenset({(1, 2)})))
    lf = LinkFaults(0, timeline)
    assert not lf.lost(0, 1, 9) and lf.lost(0, 1, 10) and lf.lost(0, 1, 19)
    assert not lf.lost(0, 1, 20) and lf.lost(1, 2, 25)
    restored = FaultTimeline.from_list(timeline.to_list())
    assert restored.ticks == timeline.ticks and restored.states == timeline.states


def test_burst_chain_is_recomputed_after_a_live_change():
    lf = faults(seed=1, burst_loss=0.5, burst_length=3)
    before = [lf.lost(0, 1, t) for t in range(100)]
    timeline = FaultTimeline([0], [FaultState(burst_loss=0.5, burst_length=3)])
    timeline.change(50, FaultState())
    lf.set_timeline(timeline)
    after = [lf.lost(0, 1, t) for t in range(100)]
    assert after[:50] == before[:50] and not any(after[50:])


def test_delay_and_jitter():
    lf = faults(delay=2, jitter=3)
    delays = [lf.delay(0, 1, t) for t in range(4000)]
    assert min(delays) == 2 and max(delays) == 5
    assert np.bincount(delays)[2:].min() > 800  # uniform over 2..5
    assert faults(delay=4).delay(3, 1, 9) == 4


def test_due_tick_is_the_next_tick_plus_the_delay():
    assert faults().due_tick(0, 1, 7) == 8
    lf = faults(delay=2, jitter=3)
    assert all(lf.due_tick(0, 1, t) == t + 1 + lf.delay(0, 1, t) for t in range(50))


@pytest.mark.parametrize("bad", ["3", "3-3", "3-12", "a-b", ""])
def test_bad_links_are_refused(bad):
    with pytest.raises(FaultError):
        parse_links(bad, 10)


@pytest.mark.parametrize("bad", ["0-4", "0-4/3-9", "0-4/5-12", "0-4//5"])
def test_bad_partitions_are_refused(bad):
    with pytest.raises(FaultError):
        parse_groups(bad, 10)


def test_apply_rejects_bad_arguments():
    for action, target, args in [("loss", "", (1.5,)), ("loss", "", ()), ("burst", "", (0.2, 0.5)),
                                 ("delay", "", (-1,)), ("kill", "11", ()), ("frobnicate", "", ())]:
        with pytest.raises(FaultError):
            apply(FaultState(), action, target, args, 10)
