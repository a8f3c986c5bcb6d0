"""Policies: TTC threshold, random, always-go, creep-and-go, POMCP and POMCPOW, all behind one interface; any
other by `package.module:Name` or an installed entry point (intersect.policies.registry)."""

from __future__ import annotations

from intersect.config import BUILT_IN, EpisodeConfig
from intersect.policies.base import Decision, Policy

__all__ = ["Decision", "Policy", "make_policy"]


def make_policy(config: EpisodeConfig) -> Policy:
    """The config's policy, built: a built-in one from its class in `intersect.config.BUILT_IN`."""
    if config.policy not in BUILT_IN:
        from intersect.policies.registry import build_external

        return build_external(config)
    from intersect.policies.registry import builtin_class

    return builtin_class(config.policy)(config)
