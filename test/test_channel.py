"""Impairment model: reproducible per seed, statistics match the configuration within sampling error."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tcsc_control.channel import ImpairedChannel, ImpairmentConfig, ImpairmentConfigError

H = 1 / 60


def _run(cfg: ImpairmentConfig, n: int, seed: int = 7, values: bool = False):
    """Lockstep use: submit one message per sample at t_k = k h, poll at every sample."""
    ch = ImpairedChannel(cfg, H, seed=seed, record_trace=True)
    out = []
    for k in range(n):
        ch.submit(k, k * H, values=np.zeros(3) if values else None)
        out.extend((k, d) for d in ch.poll(k * H))
    tail = n + 10 * max(1, cfg.delay_samples + int(cfg.jitter_samples) + 2)
    for k in range(n, tail):
        out.extend((k, d) for d in ch.poll(k * H))
    return ch, out


def test_same_seed_same_sequence_different_seed_differs():
    cfg = ImpairmentConfig(delay_samples=2, jitter_samples=2, loss=0.1, ge_p_good_to_bad=0.05,
                           ge_p_bad_to_good=0.3, duplicate=0.05, reorder=0.05, noise_std=0.01)
    a, out_a = _run(cfg, 2000, seed=3, values=True)
    b, out_b = _run(cfg, 2000, seed=3, values=True)
    c, out_c = _run(cfg, 2000, seed=4, values=True)
    assert a.trace == b.trace
    assert [(k, d.seq, d.duplicate) for k, d in out_a] == [(k, d.seq, d.duplicate) for k, d in out_b]
    assert all(np.array_equal(da.values, db.values) for (_, da), (_, db) in zip(out_a, out_b))
    assert a.trace != c.trace
    # reset() replays the same sequence too
    a.reset()
    for k in range(2000):
        a.submit(k, k * H, values=np.zeros(3))
    assert a.trace == b.trace


def test_constant_delay_in_samples_is_exact_and_ms_rounds_up_to_the_next_sample():
    ch, out = _run(ImpairmentConfig(delay_samples=3), 500)
    assert [d.seq for _, d in out] == list(range(500))
    assert all(k - d.seq == 3 for k, d in out)
    assert ch.stats()['latency_samples_mean'] == pytest.approx(3.0, abs=1e-9)
    # 20 ms at h = 16.67 ms: delivered at the first sample >= 20 ms, i.e. 2 samples late
    _, out = _run(ImpairmentConfig(delay_ms=20.0), 100)
    assert all(k - d.seq == 2 for k, d in out)
    # delay_samples + delay_ms add: 1 sample + 16.67 ms = 2 samples exactly
    _, out = _run(ImpairmentConfig(delay_samples=1, delay_ms=1e3 * H), 100)
    assert all(k - d.seq == 2 for k, d in out)


def test_bernoulli_loss_fraction_within_four_sigma():
    n, p = 20000, 0.2
    ch, out = _run(ImpairmentConfig(loss=p), n)
    sigma = math.sqrt(p * (1 - p) / n)
    assert abs(ch.loss_fraction() - p) < 4 * sigma
    assert ch.delivered == len(out) == n - ch.dropped
    assert ch.stats()['loss_burst_mean'] == pytest.approx(1 / (1 - p), rel=0.05)


def test_gilbert_elliott_loss_fraction_and_burst_length():
    pgb, pbg = 0.02, 0.25          # stationary bad fraction 0.0741, mean burst 4 messages
    cfg = ImpairmentConfig(ge_p_good_to_bad=pgb, ge_p_bad_to_good=pbg)
    n = 40000
    ch, _ = _run(cfg, n)
    p = cfg.expected_loss_fraction()
    assert p == pytest.approx(pgb / (pgb + pbg))
    # losses are correlated: variance inflation (1 + r) / (1 - r), r = 1 - pgb - pbg
    r = 1 - pgb - pbg
    sigma = math.sqrt(p * (1 - p) / n * (1 + r) / (1 - r))
    assert abs(ch.loss_fraction() - p) < 4 * sigma
    st = ch.stats()
    assert st['loss_burst_mean'] == pytest.approx(1 / pbg, rel=0.15)   # ~740 bursts
    assert st['loss_burst_max'] > 8        # bursts, not isolated losses


def test_uniform_jitter_statistics():
    cfg = ImpairmentConfig(delay_ms=50.0, jitter_ms=40.0)
    ch = ImpairedChannel(cfg, H, seed=1)
    n = 20000
    # real-time use: poll exactly at the due time to read the raw delay distribution
    lat = []
    for i in range(n):
        ch.submit(i, 0.0)
        (d,) = ch.poll(ch.next_due_s())
        lat.append(d.due_s - d.submitted_s)
    lat = np.array(lat) * 1e3
    assert lat.min() >= 50.0 - 1e-9 and lat.max() <= 90.0 + 1e-9
    assert abs(lat.mean() - 70.0) < 4 * (40 / math.sqrt(12)) / math.sqrt(n)
    assert lat.std() == pytest.approx(40 / math.sqrt(12), rel=0.03)


def test_duplication_and_reordering_are_counted():
    n = 20000
    ch, out = _run(ImpairmentConfig(duplicate=0.1, reorder=0.1, reorder_delay_samples=2), n)
    sigma = math.sqrt(0.1 * 0.9 / n)
    assert abs(ch.duplicated / n - 0.1) < 4 * sigma
    assert abs(ch.held_back / n - 0.1) < 4 * sigma
    assert ch.delivered == n + ch.duplicated
    seqs = [d.seq for _, d in out if not d.duplicate]
    assert sorted(seqs) == list(range(n)) and seqs != list(range(n))
    # A message counts as reordered when a later-submitted one was delivered before it; a held-back
    # message escapes that only when its successor is held back too (probability 0.1).
    assert 0.85 * ch.held_back <= ch.reordered <= ch.held_back
    small, out_small = _run(ImpairmentConfig(duplicate=0.1, reorder=0.1, reorder_delay_samples=2), 2000)
    running_max, overtaken = -1, 0
    for _, d in out_small:
        overtaken += (d.seq < running_max) and not d.duplicate
        running_max = max(running_max, d.seq)
    assert small.reordered == overtaken


def test_noise_statistics_and_header_untouched():
    std = np.array([0.01, 0.0, 0.5])
    ch = ImpairedChannel(ImpairmentConfig(), H, seed=2)
    n = 20000
    vals = []
    for k in range(n):
        ch.submit((k * H, k), k * H, values=[1.0, 2.0, 3.0], noise_std=std)
        (d,) = ch.poll(k * H)
        assert d.payload == (k * H, k)     # the header travels untouched
        vals.append(d.values)
    vals = np.array(vals)
    assert np.all(vals[:, 1] == 2.0)
    assert np.allclose(vals.mean(axis=0), [1.0, 2.0, 3.0], atol=4 * std.max() / math.sqrt(n))
    assert vals[:, 0].std() == pytest.approx(0.01, rel=0.03)
    assert vals[:, 2].std() == pytest.approx(0.5, rel=0.03)


def test_identity_channel_passes_everything_immediately():
    ch, out = _run(ImpairmentConfig(), 100)
    assert [(k, d.seq) for k, d in out] == [(k, k) for k in range(100)]
    assert ch.stats()['dropped'] == 0 and ch.stats()['reordered'] == 0


@pytest.mark.parametrize('kwargs,match', [
    ({'loss': 1.5}, 'loss'), ({'delay_samples': -1}, 'delay_samples'), ({'delay_samples': 1.5}, 'delay_samples'),
    ({'jitter_ms': float('nan')}, 'jitter_ms'), ({'ge_p_good_to_bad': 0.1, 'ge_p_bad_to_good': 0.0}, 'bad state'),
    ({'noise_std': -0.1}, 'noise_std')])
def test_invalid_config_rejected(kwargs, match):
    with pytest.raises(ImpairmentConfigError, match=match):
        ImpairmentConfig(**kwargs)
    with pytest.raises(ImpairmentConfigError, match='unknown'):
        ImpairmentConfig.from_dict({'delay': 1})
    with pytest.raises(ImpairmentConfigError, match='h_s'):
        ImpairedChannel(ImpairmentConfig(), 0.0)
