"""The settings of one tree search, as the compiled searches (pomcp_search, pomcpow_search) read them."""

from __future__ import annotations

from typing import NamedTuple

NO_NODE = -1  # a tree's "no such node" (a child not yet created, the root's parent), in both searches


class Budget(NamedTuple):
    """How much to search, and how: a namedtuple numba compiles as a struct."""

    queries: int  # simulations from the root
    depth: int  # steps of the planner's period below the root
    exploration: float  # UCB1's constant c
    obs_k: float  # observation widening: a new child of (h, a) while children <= obs_k N(h, a)^obs_alpha
    obs_alpha: float
    seed: int  # of the search's generator (pomcp: planner.rng's; pomcpow: numba's), seeded before its first draw
