"""A calibrated policy file (`"cov_scale"`, docs/derivation.md §8.6) read by Python acts
with the scaled covariance: `load_policy` applies the factor, JSON and .npz alike."""

import subprocess

import numpy as np
import pytest

import apcd


@pytest.mark.parametrize("ext", ["json", "npz"])
@pytest.mark.parametrize("method", ["natural", "vanilla"])
def test_load_policy_applies_cov_scale(apcd_bin, point_mass, tmp_path, ext, method):
    c = 37.5
    demos = tmp_path / "demos.npy"
    np.save(demos, point_mass["demos"])
    paths = {}
    for tag, extra in [("plain", []), ("scaled", ["--cov-scale", str(c)])]:
        paths[tag] = tmp_path / f"{tag}.{ext}"
        subprocess.run([apcd_bin, "learn", "--model", point_mass["model_path"], "--demos", demos,
                        "--method", method, "--out", paths[tag], *extra], check=True,
                       capture_output=True)
    m = point_mass["model"]
    plain = apcd.load_policy(paths["plain"], m)
    scaled = apcd.load_policy(paths["scaled"], m)
    pairs = [(plain, scaled)] if method == "natural" else list(zip(plain.components, scaled.components))
    for p, s in pairs:
        assert np.array_equal(s.cov, c * p.cov)
        assert np.array_equal(s.gain, p.gain)
        assert np.array_equal(s.offset, p.offset)
    x = np.zeros((3, m.state_dim))
    assert np.array_equal(scaled.mean_action(5, x), plain.mean_action(5, x))
    # The log-density of an action is that of N(K x + k, c Σ).
    u = np.ones((3, m.action_dim))
    if method == "natural":
        d = u - plain.mean_action(5, x)
        cov = c * plain.cov[5]
        want = -0.5 * (np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d)
                       + np.linalg.slogdet(2 * np.pi * cov)[1])
        assert np.allclose(scaled.log_prob(5, x, u), want, rtol=1e-12, atol=1e-12)
    # A file refusing a bad factor names the field.
    if ext == "json" and method == "natural":
        bad = tmp_path / "bad.json"
        bad.write_text(paths["scaled"].read_text().replace(f'"cov_scale":{c}', '"cov_scale":-1'))
        with pytest.raises(apcd.ModelError) as e:
            apcd.load_policy(bad, m)
        assert "cov_scale" in str(e.value)
