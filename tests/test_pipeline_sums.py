"""The kernels' sums give numpy's float64 bits (so that moving numpy calls into a kernel changes no output)."""

import numpy as np

from faithpilot.pipeline.sums import mean_std, median, pairwise_sum


def arrays(rng, count):
    for trial in range(count):
        n = int(rng.integers(1, 40_000)) if trial % 10 == 0 else int(rng.integers(1, 1500))
        yield rng.standard_normal(n) * 10.0 ** rng.uniform(-3, 3) + rng.uniform(-5, 5)


def test_sum_mean_and_std_are_numpy_s():
    for a in arrays(np.random.default_rng(0), 600):
        mean, std = mean_std(a, np.empty_like(a))
        assert 0.0 + pairwise_sum(a, 0, a.size) == a.sum()
        assert (mean, std) == (a.mean(), a.std())


def test_a_segment_sum_is_add_reduceat_s():
    # add.reduceat starts from a segment's first value and adds the pairwise sum of the rest.
    for a in arrays(np.random.default_rng(1), 300):
        starts = np.unique(np.r_[0, np.random.default_rng(a.size).integers(0, a.size, 5)])
        ends = np.r_[starts[1:], a.size]
        got = [a[s] + pairwise_sum(a, s + 1, e - s - 1) for s, e in zip(starts, ends)]
        assert np.array_equal(got, np.add.reduceat(a, starts))


def test_the_median_is_numpy_s_with_ties_signed_zeros_and_nans():
    rng = np.random.default_rng(2)
    for trial, a in enumerate(arrays(rng, 600)):
        a = np.round(a, 1) if trial % 3 == 0 else a
        a[rng.random(a.size) < (0.3 if trial % 5 == 0 else 0.0)] = -0.0
        if trial % 50 == 0:
            a[0] = np.nan
        assert np.array(median(a)).tobytes() == np.array(np.median(a)).tobytes()
