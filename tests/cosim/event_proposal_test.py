"""The proposal over the traffic's events: its mark densities and the likelihood ratio's unbiasedness.

The ratio of a boosted marked Poisson process is checked against the nominal process it replaces
by simulation, with the window ended at a fixed time and at a stopping time, against exact answers.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, stats

from cosim.event_proposal import BoostedProcess, TiltedUniform, TruncatedLognormal, boost_episodes, episodes_process


@pytest.mark.parametrize("tilt", [-3.0, -0.2, 0.0, 0.7, 5.0])
def test_tilted_uniform_is_a_density_with_its_mean_and_quantiles(tilt):
    d = TiltedUniform(2.0, 6.0, tilt)
    total, _ = integrate.quad(lambda x: math.exp(d.logpdf(x)), 2.0, 6.0)
    assert total == pytest.approx(1.0, abs=1e-9)
    mean, _ = integrate.quad(lambda x: x * math.exp(d.logpdf(x)), 2.0, 6.0)
    assert d.mean() == pytest.approx(mean, rel=1e-7)
    for u in (0.01, 0.3, 0.5, 0.9, 0.999):  # ppf inverts the CDF
        cdf, _ = integrate.quad(lambda x: math.exp(d.logpdf(x)), 2.0, d.ppf(u))
        assert cdf == pytest.approx(u, abs=1e-8)
    assert d.logpdf(1.9) == -math.inf and d.logpdf(6.1) == -math.inf
    assert TiltedUniform.fit(2.0, 6.0, d.mean()).tilt == pytest.approx(tilt, abs=1e-6)


def test_a_point_mass_mark_has_log_density_zero():
    assert TiltedUniform(3.0, 3.0, 2.0).logpdf(3.0) == 0.0
    assert TiltedUniform(3.0, 3.0, 2.0).sample(np.random.default_rng(0)) == 3.0
    assert TruncatedLognormal(9.6, 0.0, 2.0, 40.0).logpdf(9.6) == 0.0


def test_truncated_lognormal_matches_the_bridges_rejection_sampler():
    d = TruncatedLognormal(9.6, 0.6, 2.0, 40.0)
    total, _ = integrate.quad(lambda x: math.exp(d.logpdf(x)), 2.0, 40.0, points=[9.6])
    assert total == pytest.approx(1.0, abs=1e-8)
    rng = np.random.default_rng(3)
    drawn = []
    while len(drawn) < 4000:  # the nominal cut-in gap as cosim.bridge.EgoBridge._cut_ins draws it
        g = 9.6 * math.exp(0.6 * rng.standard_normal())
        if 2.0 <= g <= 40.0:
            drawn.append(g)
    by_inverse = [d.sample(rng) for _ in range(4000)]

    def cdf(x):
        return np.array([integrate.quad(lambda y: math.exp(d.logpdf(y)), 2.0, v)[0] for v in np.atleast_1d(x)])

    grid = np.linspace(2.0, 40.0, 400)
    table = cdf(grid)

    def fast_cdf(x):
        return np.interp(x, grid, table)

    assert stats.kstest(drawn, fast_cdf).pvalue > 1e-3
    assert stats.kstest(by_inverse, fast_cdf).pvalue > 1e-3


def _run_process(rng, lam, beta, f, g, horizon, stop_mark=None):
    """One window of the boosted process as the bridge makes it (nominal events of rate lam with
    marks from f, boost events of rate beta with marks from g); ended at ``horizon`` or, with
    ``stop_mark``, at the first event whose mark exceeds it. Returns (log weight, marks seen)."""
    p = BoostedProcess(lam, beta, f, g)
    times = []
    t = rng.exponential(1 / lam)
    while t < horizon:
        times.append((t, f.sample(rng)))
        t += rng.exponential(1 / lam)
    if beta > 0:
        t = rng.exponential(1 / beta)
        while t < horizon:
            times.append((t, g.sample(rng)))
            t += rng.exponential(1 / beta)
    end = horizon
    marks = []
    for t, m in sorted(times):
        p.event(m)
        marks.append(m)
        if stop_mark is not None and m > stop_mark:
            end = t
            break
    p.observe(end)
    return p.log_weight, marks


@pytest.mark.parametrize("stopped", [False, True])
def test_the_weighted_rate_of_a_rare_mark_is_unbiased_and_cheaper(stopped):
    """P(an event with mark > 5.9 in [0, 4]) = 1 - exp(-lam 4 P(m > 5.9)) under the nominal; the
    proposal adds 60 % to the rate and leans the marks to the top. The window also ends at a
    stopping time (the first mark > 5), which the ratio must take in its stride."""
    lam, beta, horizon = 0.5, 0.3, 4.0
    f, g = TiltedUniform(2.0, 6.0), TiltedUniform(2.0, 6.0, 4.0)
    if stopped:  # the window ends at the first mark above 5: a hit is that mark above 5.9
        p_true = (1.0 - math.exp(-lam * horizon * 1.0 / 4.0)) * 0.1
    else:
        p_true = 1.0 - math.exp(-lam * horizon * 0.1 / 4.0)
    rng = np.random.default_rng(11)
    n = 20000
    w = np.empty(n)
    hit = np.empty(n, bool)
    for i in range(n):
        lw, marks = _run_process(rng, lam, beta, f, g, horizon, 5.0 if stopped else None)
        w[i], hit[i] = math.exp(lw), any(m > 5.9 for m in marks)
    assert w.max() <= math.exp(beta * horizon) + 1e-9  # every event's factor is at most 1
    se_w = w.std() / math.sqrt(n)
    assert abs(w.mean() - 1.0) < 4 * se_w  # E_q[w] = 1: the ratio is a density ratio
    y = w * hit
    est, se = y.mean(), y.std() / math.sqrt(n)
    assert abs(est - p_true) < 4 * se, (est, se, p_true)
    if not stopped:  # the estimate's variance is well below plain Monte Carlo's p (1 - p) / n
        assert se**2 < 0.5 * p_true * (1 - p_true) / n


def test_no_boost_is_weight_one_and_episodes_weigh_as_a_process():
    f = TiltedUniform(1.0, 3.0)
    p = BoostedProcess(0.2, 0.0, f, f)
    p.observe(100.0)
    for m in (1.5, 2.5):
        p.event(m)
    assert p.log_weight == 0.0
    # two episodes, one begun after the window's end: only the first and the window's 30 s count
    episodes = np.array([[5.0, 7.0], [40.0, 41.0]])
    lw = episodes_process(episodes, 36.0, 360.0, f, TiltedUniform(1.0, 3.0, 1.0), 30.0).log_weight
    lam, beta = 36.0 / 3600, 360.0 / 3600
    g = TiltedUniform(1.0, 3.0, 1.0)
    expected = beta * 30.0 + math.log(lam * 0.5) - math.log(lam * 0.5 + beta * math.exp(g.logpdf(2.0)))
    assert lw == pytest.approx(expected, rel=1e-12)
    eps = boost_episodes(360.0, g, 3600.0, np.random.default_rng(0))
    assert 300 < len(eps) < 420 and ((eps[:, 1] - eps[:, 0] >= 1.0) & (eps[:, 1] - eps[:, 0] <= 3.0)).all()


def test_an_unmarked_event_counts_its_rate_ratio():
    f = TiltedUniform(1.0, 3.0)
    p = BoostedProcess(0.1, 0.3, f, TiltedUniform(1.0, 3.0, 4.0))
    p.event(None)
    assert p.log_weight == pytest.approx(math.log(0.1 / 0.4))
    with pytest.raises(ValueError, match="nominal rate"):
        BoostedProcess(0.0, 0.3)
