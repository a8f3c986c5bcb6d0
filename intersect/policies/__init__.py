"""Policies: TTC threshold, random, always-go, creep-and-go, POMCP and POMCPOW, all behind one interface; any
other by `package.module:Name` or an installed entry point (intersect.policies.registry)."""

from __future__ import annotations

from intersect.config import POLICIES, EpisodeConfig
from intersect.policies.base import Decision, Policy

__all__ = ["Decision", "Policy", "make_policy"]


def make_policy(config: EpisodeConfig) -> Policy:
    if config.policy not in POLICIES:
        from intersect.policies.registry import build_external

        return build_external(config)
    if config.policy == "ttc":
        from intersect.policies.ttc import TTCPolicy

        return TTCPolicy(config)
    if config.policy == "random":
        from intersect.policies.simple import RandomPolicy

        return RandomPolicy(config)
    if config.policy == "go":
        from intersect.policies.simple import GoPolicy

        return GoPolicy(config)
    if config.policy == "creep":
        from intersect.policies.creep import CreepPolicy

        return CreepPolicy(config)
    if config.policy == "pomcpow":
        from intersect.policies.pomcpow import PomcpowPolicy

        return PomcpowPolicy(config)
    from intersect.policies.pomcp import PomcpPolicy

    return PomcpPolicy(config)
