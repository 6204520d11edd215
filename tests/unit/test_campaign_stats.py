"""The campaign's statistics (``bench.campaign_stats``), no flights: percentiles against
numpy's (and failed flights, inf, ranked last), the pairing of a draw's two flights, the
paired ratio's bootstrap interval on data whose bootstrap distribution is known, and the
streams' agreement."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from scipy import stats as sps

from bench import campaign_stats as st


def test_percentiles_median_p95_worst() -> None:
    v = [float(x) for x in range(1, 101)] + [math.nan]
    d = st.describe(v)
    assert d["n"] == 100 and d["median"] == pytest.approx(50.5)
    assert d["p95"] == pytest.approx(95.05)         # linear between order statistics
    assert d["worst"] == 100.0
    assert math.isnan(st.describe([math.nan])["median"])
    # failed flights (inf) rank above every number
    f = st.describe([1.0, 2.0, 3.0, math.inf])
    assert f["median"] == pytest.approx(2.5) and f["p95"] == math.inf
    assert f["worst"] == math.inf and st.percentile([1.0, 2.0, 3.0, math.inf], 50) == 2.5


def test_pairs_match_draws_and_drop_the_incomplete() -> None:
    rows: list[dict[str, Any]] = [{"index": 0, "controller": "ibsmc", "rms_3d_m": 1.0},
            {"index": 0, "controller": "px4", "rms_3d_m": 2.0},
            {"index": 1, "controller": "px4", "rms_3d_m": 3.0},         # no IB-SMC flight
            {"index": 2, "controller": "px4", "rms_3d_m": 4.0},
            {"index": 2, "controller": "ibsmc", "rms_3d_m": "nan"},     # no figure
            {"index": 3, "controller": "px4", "rms_3d_m": "8"},         # a CSV's strings
            {"index": "3", "controller": "ibsmc", "rms_3d_m": "2"}]
    assert st.pairs(rows, "rms_3d_m") == [(0, 1.0, 2.0), (3, 2.0, 8.0)]


def test_paired_ratio_and_its_bootstrap_interval() -> None:
    # every draw has the ratio 0.5: the geometric mean and every resample say 0.5
    g, lo, hi = st.ratio_ci([1.0, 2.0, 4.0], [2.0, 4.0, 8.0])
    assert g == pytest.approx(0.5) and lo == pytest.approx(0.5) and hi == pytest.approx(0.5)
    # ratios 0.5 and 2: geometric mean 1; the interval holds it and lies within the extremes
    rng = np.random.default_rng(3)
    a = rng.lognormal(0.0, 0.3, 200)
    b = a * np.where(np.arange(200) % 2 == 0, 2.0, 0.5)
    g, lo, hi = st.ratio_ci(a, b, seed=1)
    assert g == pytest.approx(1.0)
    assert 0.5 < lo < 1.0 < hi < 2.0
    # the interval narrows with more pairs and is fixed by the seed
    assert st.ratio_ci(a, b, seed=1) == (g, lo, hi)
    _, lo20, hi20 = st.ratio_ci(a[:20], b[:20], seed=1)
    assert hi20 - lo20 > hi - lo
    with pytest.raises(ValueError):
        st.ratio_ci([1.0, 2.0], [1.0])


def test_percentiles_are_numpys_linear_ones() -> None:
    rng = np.random.default_rng(25)
    for n in (1, 2, 3, 7, 50, 401):
        v = rng.lognormal(0.0, 1.0, n)
        for q in (0.0, 5.0, 25.0, 50.0, 62.5, 95.0, 99.0, 100.0):
            assert st.percentile(list(v), q) == pytest.approx(float(np.percentile(v, q)),
                                                              rel=1e-12)
        # NaN (no figure) is left out, as numpy's nanpercentile does
        w = np.concatenate([v, [math.nan] * 3])
        rng.shuffle(w)
        assert st.percentile(list(w), 95.0) == pytest.approx(float(np.nanpercentile(w, 95.0)),
                                                             rel=1e-12)
    assert math.isnan(st.percentile([], 50.0))


def test_the_bootstrap_interval_on_data_whose_bootstrap_is_known() -> None:
    """Half the draws at ratio 4, half at 1: a resample's mean log-ratio is ln 4 * K / 100
    with K ~ Binomial(100, 1/2), so the interval's ends are 4 ** (K's 2.5 % and 97.5 %
    quantiles / 100), and the geometric mean is 2."""
    a, b = [4.0] * 50 + [1.0] * 50, [1.0] * 100
    k_lo, k_hi = sps.binom.ppf([0.025, 0.975], 100, 0.5)
    assert (k_lo, k_hi) == (40.0, 60.0)
    g, lo, hi = st.ratio_ci(a, b, n_boot=20000, seed=3)
    assert g == pytest.approx(2.0, rel=1e-12)
    assert lo == pytest.approx(4.0 ** (k_lo / 100), rel=1e-9)
    assert hi == pytest.approx(4.0 ** (k_hi / 100), rel=1e-9)


def test_the_bootstrap_interval_is_the_normal_one_for_many_pairs() -> None:
    """400 log-ratios drawn from N(0.2, 0.5): the bootstrap interval of their mean is the
    normal one, mean -+ 1.96 s / sqrt(n), within a tenth of its half-width."""
    d = np.random.default_rng(7).normal(0.2, 0.5, 400)
    g, lo, hi = st.ratio_ci(np.exp(d), np.ones(400), n_boot=20000, seed=1)
    half = 1.96 * d.std(ddof=1) / math.sqrt(d.size)
    assert math.log(g) == pytest.approx(d.mean(), rel=1e-12)
    assert math.log(lo) == pytest.approx(d.mean() - half, abs=0.1 * half)
    assert math.log(hi) == pytest.approx(d.mean() + half, abs=0.1 * half)
    # a lower level, a narrower interval; no pairs, no figure
    _, lo50, hi50 = st.ratio_ci(np.exp(d), np.ones(400), n_boot=20000, seed=1, level=0.5)
    assert lo < lo50 < g < hi50 < hi
    assert all(math.isnan(x) for x in st.ratio_ci([], []))


def test_pairs_keep_positive_finite_figures_in_draw_order_for_the_named_controllers() -> None:
    rows = [{"index": 5, "controller": "px4", "rms_3d_m": 2.0},
            {"index": 5, "controller": "ibsmc", "rms_3d_m": 1.0},
            {"index": 1, "controller": "ibsmc", "rms_3d_m": 0.0},       # not a ratio
            {"index": 1, "controller": "px4", "rms_3d_m": 1.0},
            {"index": 2, "controller": "ibsmc", "rms_3d_m": "inf"},     # a failed figure
            {"index": 2, "controller": "px4", "rms_3d_m": 1.0},
            {"index": 3, "controller": "ibsmc", "rms_3d_m": 3.0},
            {"index": 3, "controller": "px4", "rms_3d_m": 6.0},
            {"index": 3, "controller": "other", "rms_3d_m": 9.0},
            {"index": 4, "controller": "ibsmc"}]                        # no such column
    assert st.pairs(rows, "rms_3d_m") == [(3, 3.0, 6.0), (5, 1.0, 2.0)]
    assert st.pairs(rows, "rms_3d_m", "other", "px4") == [(3, 9.0, 6.0)]
    assert st.pairs(rows, "max_3d_m") == []


def test_streams_agree_compares_the_times_both_reached() -> None:
    assert st.streams_agree("10:aa 20:bb 30:cc", "10:aa 20:bb")
    assert st.streams_agree("10:aa 20:bb", "10:aa 20:bx") is False
    assert st.streams_agree("", "10:aa") is None


def test_result_cells_read_as_numbers_and_flags() -> None:
    assert st.as_float("2.5") == 2.5 and st.as_float(3) == 3.0
    assert math.isnan(st.as_float("")) and math.isnan(st.as_float(None))
    assert st.as_bool(True) and st.as_bool("True") and st.as_bool("1")
    assert not st.as_bool("False") and not st.as_bool("") and not st.as_bool(None)
