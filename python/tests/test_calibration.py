"""posemble.calibration against closed forms computed here with the standard library: the Gaussian NLL and CRPS,
the sharpness (RMS of σ), and the quantile reliability diagram p̂_j = |{t : Φ((y_t − μ_t)/σ_t) ≤ p_j}| / T."""

import math

import numpy as np
import posemble
import pytest


def phi(z):
    return 0.5 * math.erfc(-z / math.sqrt(2.0))


@pytest.fixture(scope="module")
def triples():
    rng = np.random.default_rng(20261218)
    mu = rng.normal(0.0, 2.0, 500)
    sd = rng.uniform(0.5, 1.5, 500)
    y = mu + sd * rng.normal(0.0, 1.3, 500)  # a little overconfident
    return mu, sd, y


def test_metrics_match_closed_forms(triples):
    mu, sd, y = triples
    m = posemble.calibration.metrics(mu, sd, y)
    z = (y - mu) / sd
    nll = np.mean(0.5 * np.log(2 * np.pi * sd**2) + 0.5 * z**2)
    pdf = np.exp(-0.5 * z**2) / math.sqrt(2 * math.pi)
    cdf = np.array([phi(v) for v in z])
    crps = np.mean(sd * (z * (2 * cdf - 1) + 2 * pdf - 1 / math.sqrt(math.pi)))
    assert m["count"] == 500
    assert m["nll"] == pytest.approx(nll, rel=1e-12)
    assert m["crps"] == pytest.approx(crps, rel=1e-10)
    assert m["sharpness"] == pytest.approx(math.sqrt(np.mean(sd**2)), rel=1e-12)
    assert 0.0 < m["ucs"] < 1.0 and m["rms_cal"] > 0.0
    assert set(m) == {"count", "ucs", "ucs_area", "rms_cal", "ma_cal", "miscal_area", "sharpness", "nll", "crps",
                      "check", "interval", "kuleshov_cal"}


def test_reliability_is_the_count_of_cdf_values(triples):
    mu, sd, y = triples
    d = posemble.calibration.reliability(mu, sd, y, step=0.1)
    f = np.array([phi(v) for v in (y - mu) / sd])
    expected = np.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose(d["expected"], expected, atol=1e-15)
    np.testing.assert_array_equal(d["observed"], [np.count_nonzero(f <= p) / len(f) for p in d["expected"]])
    assert d["count"] == 500 and d["kind"] == "quantile"
    # Lists and float32 convert; explicit levels are used as given.
    e = posemble.calibration.reliability(list(mu), sd.astype(np.float32).astype(np.float64), y, levels=[0.25, 0.5])
    np.testing.assert_array_equal(e["expected"], [0.25, 0.5])


def test_bad_triples_name_array_and_index(triples):
    mu, sd, y = triples
    bad = sd.copy()
    bad[7] = 0.0
    with pytest.raises(ValueError, match=r"y_std\[7\]"):
        posemble.calibration.metrics(mu, bad, y)
    with pytest.raises(ValueError, match=r"y_true: expected shape \(n,\)"):
        posemble.calibration.metrics(mu, sd, y.reshape(50, 10))
    with pytest.raises(ValueError, match=r"y_std.*\[500\].*\[499\]|y_std"):
        posemble.calibration.reliability(mu, sd[:-1], y)
    with pytest.raises(ValueError, match="prop_type"):
        posemble.calibration.metrics(mu, sd, y, prop_type="both")
