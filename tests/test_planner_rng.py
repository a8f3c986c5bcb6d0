"""The paper planner's generator (intersect.planner.rng): xoshiro256++ bit for bit against a
pure-Python twin, its uniforms and its ziggurat normals against U[0, 1) and N(0, 1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit, uint64

from intersect.planner import rng

MASK = (1 << 64) - 1
DRAWS = 4_000_000


def rotate_left(x: int, k: int) -> int:
    return ((x << k) | (x >> (64 - k))) & MASK


def xoshiro_twin(state: list[int], count: int) -> list[int]:
    """xoshiro256++ in Python integers, from Blackman and Vigna's reference C."""
    s0, s1, s2, s3 = state
    out = []
    for _ in range(count):
        out.append((rotate_left((s0 + s3) & MASK, 23) + s0) & MASK)
        t = (s1 << 17) & MASK
        s2 ^= s0
        s3 ^= s1
        s1 ^= s2
        s0 ^= s3
        s2 ^= t
        s3 = rotate_left(s3, 45)
    return out


def splitmix_twin(seed: int) -> list[int]:
    words, value = [], seed
    for _ in range(4):
        value = (value + 0x9E3779B97F4A7C15) & MASK
        z = value
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
        words.append(z ^ (z >> 31))
    return words


def first_draws(draw):  # noqa: ANN001, ANN201 - a compiled draw in, a compiled sampler out
    """A compiled function (seed, count) -> the first `count` values of `draw` from that seed."""

    @njit
    def sample(seed: int, count: int, out: np.ndarray) -> np.ndarray:
        state = rng.seeded(seed)
        for k in range(count):
            out[k], state = draw(state)
        return out

    return sample


raw_bits, uniforms, normals = first_draws(rng.next_bits), first_draws(rng.uniform), first_draws(rng.normal)


@njit
def first_bits_from(s0: np.uint64, s1: np.uint64, s2: np.uint64, s3: np.uint64) -> np.uint64:
    bits, _ = rng.next_bits((s0, s1, s2, s3))
    return bits


def test_xoshiro_and_its_seeding_match_the_reference_algorithms() -> None:
    # the reference implementation's first output from the state (1, 2, 3, 4): rotl(5, 23) + 1
    assert int(first_bits_from(uint64(1), uint64(2), uint64(3), uint64(4))) == 41943041
    assert splitmix_twin(0)[0] == 0xE220A8397B1DCDAF  # splitmix64's published first output from 0
    for seed in (0, 1, 2**32 - 1, 123456789):
        assert [int(w) for w in rng.seeded(seed)] == splitmix_twin(seed)
        bits = raw_bits(seed, 1000, np.empty(1000, dtype=np.uint64))
        assert [int(b) for b in bits] == xoshiro_twin(splitmix_twin(seed), 1000)


def test_uniforms_are_uniform_on_the_unit_interval() -> None:
    u = uniforms(11, DRAWS, np.empty(DRAWS))
    assert u.min() >= 0.0 and u.max() < 1.0
    assert abs(u.mean() - 0.5) < 5 * math.sqrt(1 / 12 / DRAWS)
    assert abs(u.var() - 1 / 12) < 5 * math.sqrt(1 / 180 / DRAWS)  # Var of (U - 1/2)^2 is 1/180
    counts = np.bincount((u * 64).astype(int), minlength=64)
    chi2 = ((counts - DRAWS / 64) ** 2 / (DRAWS / 64)).sum()
    assert chi2 < 63 + 5 * math.sqrt(2 * 63)  # chi-square with 63 degrees of freedom


def test_ziggurat_normals_have_the_moments_and_tails_of_a_standard_normal() -> None:
    x = normals(7, DRAWS, np.empty(DRAWS))
    n = x.size
    mean, var = x.mean(), x.var()
    skew = np.mean((x - mean) ** 3) / var**1.5
    kurtosis = np.mean((x - mean) ** 4) / var**2
    assert abs(mean) < 5 * math.sqrt(1 / n)
    assert abs(var - 1.0) < 5 * math.sqrt(2 / n)
    assert abs(skew) < 5 * math.sqrt(6 / n)
    assert abs(kurtosis - 3.0) < 5 * math.sqrt(24 / n)
    # two-sided tail masses, the tail sampler's start r among them, and a deep one beyond it
    for t in (0.5, 1.0, 2.0, 3.0, rng.TAIL_START, 4.5):
        expected = math.erfc(t / math.sqrt(2))
        observed = np.mean(np.abs(x) > t)
        assert abs(observed - expected) < 5 * math.sqrt(expected * (1 - expected) / n), t
    assert abs(np.mean(x > 0) - 0.5) < 5 * math.sqrt(0.25 / n)  # the sign bit
    # the layer edges: a fine histogram against the normal's mass in each bin
    edges = np.linspace(-4.0, 4.0, 161)
    counts, _ = np.histogram(x, edges)
    cdf = 0.5 * (1 + np.array([math.erf(e / math.sqrt(2)) for e in edges]))
    expected = n * np.diff(cdf)
    chi2 = ((counts - expected) ** 2 / expected).sum()
    assert chi2 < 160 + 5 * math.sqrt(2 * 160)


def test_the_ziggurat_layers_have_equal_area() -> None:
    """Each layer i >= 1 (width x_i, from f(x_i) to f(x_{i+1})) holds the base layer's area v."""
    edges, heights = rng.EDGES, rng.HEIGHTS
    base = edges[0] * heights[1]  # the base drawn as a rectangle x_0 wide and f(r) high
    layers = edges[1:-1] * (heights[2:] - heights[1:-1])
    np.testing.assert_allclose(layers, base, rtol=1e-9)
    assert rng.TAIL_START == pytest.approx(3.6541528853610088, rel=1e-12)  # Marsaglia and Tsang's r
