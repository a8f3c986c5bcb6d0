"""The paper planner's random numbers: xoshiro256++ uniforms and ziggurat normals, compiled.

Written out by hand because this is what must be fast: a POMCP decision draws about half a million
normals, and numba's own generator (np.random: MT19937 in thread-local state, polar normals) costs
about 28 ns per normal on the project's machine, most of a decision. These cost a few ns.

* Uniforms: xoshiro256++ (Blackman and Vigna, "Scrambled linear pseudorandom number generators",
  2021), 256 bits of state seeded through splitmix64, the top 53 bits of each output as a double
  in [0, 1).
* Normals: the ziggurat of Marsaglia and Tsang (2000, "The ziggurat method for generating random
  variables") with 256 layers of equal area under f(x) = exp(-x^2 / 2): one 64-bit draw picks the
  layer (low 8 bits), the sign (bit 8) and the abscissa (top 53 bits); about 99% of draws are
  accepted with one comparison. The rest fall in a layer's wedge (accepted by f) or beyond the
  base layer's edge r, the tail, sampled exactly by Marsaglia's (1964) exponential method.

The generator's state is a value, a tuple of four uint64 (`RngState`, from `seeded`): each draw
returns the next state beside its number, `x, state = normal(state)`. A value, not an array,
because numba reference-counts an array at every inlined call it is handed to whose body has a
loop (the ziggurat's retry), which made a draw through an array state cost 29 ns instead of 4.
The tables are module constants, which numba freezes into the compiled code.
tests/test_planner_rng.py checks the bits against a pure-Python twin of xoshiro256++ and splitmix64,
the uniforms against U[0, 1) and the normals' moments, tail masses and histogram against N(0, 1).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, uint64

LAYERS = 256
_TO_UNIT = 1.0 / 9007199254740992.0  # 2^-53


def _density(x: float) -> float:
    return math.exp(-0.5 * x * x)


def _layer_edges(tail_start: float, layers: int) -> tuple[np.ndarray, float]:
    """Right edges x_0 > x_1 = r > x_2 > ... > x_layers = 0 of equal-area layers under f, and how
    far the top layer overshoots the mode (0 when `tail_start` is the right r).

    The base layer is the rectangle [0, r] x [0, f(r)] with the tail beyond r, of area
    v = r f(r) + sqrt(pi / 2) erfc(r / sqrt(2)); it is drawn as a rectangle of width x_0 = v / f(r).
    Layer i >= 1 spans [0, x_i] x [f(x_i), f(x_{i+1})] with f(x_{i+1}) = f(x_i) + v / x_i.
    """
    area = tail_start * _density(tail_start) + math.sqrt(math.pi / 2) * math.erfc(tail_start / math.sqrt(2))
    edges = np.zeros(layers + 1)
    edges[0], edges[1] = area / _density(tail_start), tail_start
    for i in range(1, layers - 1):
        height = _density(edges[i]) + area / edges[i]
        if height >= 1.0:
            return edges, height - 1.0 + (layers - 1 - i)  # closed too early: r is too small
        edges[i + 1] = math.sqrt(-2.0 * math.log(height))
    return edges, _density(edges[layers - 1]) + area / edges[layers - 1] - 1.0


def ziggurat_tables(layers: int = LAYERS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(edges, inner, heights): layer i's width x_i, the fraction x_{i+1} / x_i of it that lies
    under f whatever the height, and f(x_i); r (edges[1]) solved by bisection so the top layer
    closes at the mode."""
    low, high = 2.0, 6.0
    for _ in range(200):
        middle = 0.5 * (low + high)
        if _layer_edges(middle, layers)[1] > 0.0:
            low = middle
        else:
            high = middle
    edges, overshoot = _layer_edges(high, layers)
    assert abs(overshoot) < 1e-9, overshoot
    heights = np.array([_density(x) for x in edges])
    heights[layers] = 1.0
    inner = edges[1:] / edges[:-1]
    return edges, inner, heights


EDGES, INNER, HEIGHTS = ziggurat_tables()
TAIL_START = float(EDGES[1])  # r: 3.6541528853610088 for 256 layers


RngState = tuple[np.uint64, np.uint64, np.uint64, np.uint64]  # xoshiro256++'s 256 bits, as a value


def as_state(words: tuple[int, int, int, int]) -> RngState:
    """A state handed back to Python (as four ints) made a state again: numba would read ints
    below 2^63 as int64, and the mixed tuple is no state."""
    return tuple(np.uint64(w) for w in words)  # type: ignore[return-value]


@njit(cache=True)
def seeded(seed: int) -> RngState:
    """The state for a seed in [0, 2^64): four outputs of Vigna's splitmix64 from it."""
    value = uint64(seed)
    words = [uint64(0)] * 4
    for k in range(4):
        value += uint64(0x9E3779B97F4A7C15)
        z = value
        z = (z ^ (z >> uint64(30))) * uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> uint64(27))) * uint64(0x94D049BB133111EB)
        words[k] = z ^ (z >> uint64(31))
    return words[0], words[1], words[2], words[3]


@njit(cache=True, inline="always")
def _rotate_left(x: np.uint64, k: int) -> np.uint64:
    return (x << uint64(k)) | (x >> uint64(64 - k))


@njit(cache=True, inline="always")
def next_bits(state: RngState) -> tuple[np.uint64, RngState]:
    """The next 64 random bits (xoshiro256++) and the state after them."""
    s0, s1, s2, s3 = state
    out = _rotate_left(s0 + s3, 23) + s0
    shifted = s1 << uint64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= shifted
    s3 = _rotate_left(s3, 45)
    return out, (s0, s1, s2, s3)


@njit(cache=True, inline="always")
def uniform(state: RngState) -> tuple[float, RngState]:
    """U[0, 1) from the top 53 bits of the next draw."""
    bits, state = next_bits(state)
    return float(bits >> uint64(11)) * _TO_UNIT, state


@njit(cache=True, inline="always")
def _tail(state: RngState) -> tuple[float, RngState]:
    """|x| of a normal conditioned on |x| > r (Marsaglia 1964: r + a with a exponential of rate r,
    accepted with probability exp(-a^2 / 2))."""
    while True:
        u, state = uniform(state)
        a = -math.log1p(-u) / TAIL_START
        u, state = uniform(state)
        b = -math.log1p(-u)
        if b + b > a * a:
            return TAIL_START + a, state


@njit(cache=True, inline="always")
def _signed(x: float, bits: np.uint64) -> float:
    return -x if (bits >> uint64(8)) & uint64(1) else x


@njit(cache=True, inline="always")
def normal(state: RngState) -> tuple[float, RngState]:
    """N(0, 1) by the ziggurat (see the module docstring), and the state after it."""
    while True:
        bits, state = next_bits(state)
        layer = int(bits & uint64(LAYERS - 1))
        u = float(bits >> uint64(11)) * _TO_UNIT
        x = u * EDGES[layer]
        if u < INNER[layer]:  # inside the layer's inner rectangle, under f whatever the height
            return _signed(x, bits), state
        if layer == 0:
            tail, state = _tail(state)
            return _signed(tail, bits), state
        height, state = uniform(state)
        if HEIGHTS[layer] + height * (HEIGHTS[layer + 1] - HEIGHTS[layer]) < math.exp(-0.5 * x * x):
            return _signed(x, bits), state  # in the wedge, under f
