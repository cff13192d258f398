"""Phase functions: normalisation, and sampling agrees with evaluation (chi-square)."""

import math

import numpy as np
import pytest
from numba import njit

from rpnn.phase import henyey_greenstein, mean_cosine, mie_fit, phase_eval, phase_sample_cos
from rpnn.rng import seed_state

PHASES = [henyey_greenstein(0.0), henyey_greenstein(0.857), henyey_greenstein(-0.5),
          mie_fit(0.05), mie_fit(1.0), mie_fit(3.0), mie_fit(10.0), mie_fit(20.0)]


@njit(cache=True)
def _sample_many(params, n, seed):
    out = np.empty(n)
    for i in range(n):
        out[i], _ = phase_sample_cos(params, seed_state(seed, 0, i))
    return out


def _cos_grid(n):
    """Cosines from -1 to 1, geometrically dense toward 1 where strongly forward lobes peak."""
    return np.concatenate([1.0 - np.geomspace(2.0, 1e-10, n), [1.0]])


def _pdf_cos(params, mu):
    return np.array([2 * math.pi * phase_eval(params, m) for m in mu])


@pytest.mark.parametrize("params", PHASES, ids=lambda p: f"g{p[0]:.2f}-w{p[3]:.2f}")
def test_phase_integrates_to_one(params):
    mu = _cos_grid(200000)
    pdf = _pdf_cos(params, mu)
    assert np.trapz(pdf, mu) == pytest.approx(1.0, abs=2e-3)


@pytest.mark.parametrize("params", PHASES, ids=lambda p: f"g{p[0]:.2f}-w{p[3]:.2f}")
def test_mean_cosine_is_the_integral_of_the_cosine(params):
    # The conditioned network reads a Mie fit as its mean cosine: a wrong one picks the wrong g.
    mu = _cos_grid(200000)
    assert mean_cosine(params) == pytest.approx(float(np.trapz(_pdf_cos(params, mu) * mu, mu)), abs=2e-3)


@pytest.mark.parametrize("params", PHASES, ids=lambda p: f"g{p[0]:.2f}-w{p[3]:.2f}")
def test_sampling_matches_evaluation_chi_square(params):
    n = 200000
    samples = _sample_many(params, n, 11)
    # Bins equal in probability under the evaluated pdf, from its numerical CDF.
    mu = _cos_grid(400000)
    pdf = _pdf_cos(params, mu)
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (pdf[1:] + pdf[:-1]) * np.diff(mu))])
    cdf /= cdf[-1]
    bins = 50
    edges = np.interp(np.linspace(0, 1, bins + 1), cdf, mu)
    edges[0], edges[-1] = -1.0, 1.0
    counts, _ = np.histogram(samples, edges)
    expected = n / bins
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    # 49 degrees of freedom: the 99.9th percentile is about 85.
    assert chi2 < 85.0, chi2
    mean_cos = float(np.trapz(pdf * mu, mu))
    assert samples.mean() == pytest.approx(mean_cos, abs=5 * samples.std() / math.sqrt(n))


def test_mie_fit_matches_cycles_constants_for_cloud_droplets():
    # Jendersie & d'Eon 2023 at d = 20 um, evaluated by hand from the published fit.
    g_hg, g_d, alpha, w_d = mie_fit(20.0)
    assert g_hg == pytest.approx(math.exp(-0.0990567 / (20 - 1.67154)))
    assert g_d == pytest.approx(math.exp(-2.20679 / (20 + 3.91029) - 0.428934))
    assert alpha == pytest.approx(math.exp(3.62489 - 8.29288 / (20 + 5.52825)))
    assert w_d == pytest.approx(math.exp(-0.599085 / (20 - 0.641583) - 0.665888))
    assert 0.98 < g_hg < 1.0 and 0.5 < g_d < 0.7


def test_hg_forward_for_positive_g():
    p = henyey_greenstein(0.8)
    assert phase_eval(p, 1.0) > 100 * phase_eval(p, -1.0)
