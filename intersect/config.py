"""Typed, frozen configuration with the paper's values as defaults.

Every recording carries the whole `EpisodeConfig` (as `to_dict`), so an episode can be re-run or
re-planned from its recording alone. Overrides use dotted keys: `planner.queries=500`.
"""

from __future__ import annotations

import dataclasses
import json
import re
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

from intersect.limits import MAX_NESTING, nesting_problem, problems
from intersect.schema import Range, setting
from intersect.sections import KINDS as KINDS  # the sections, importable from here as before
from intersect.sections import BeliefConfig as BeliefConfig
from intersect.sections import DriverKindsConfig as DriverKindsConfig
from intersect.sections import DriverModel as DriverModel
from intersect.sections import DriverModelConfig as DriverModelConfig
from intersect.sections import IDMConfig as IDMConfig
from intersect.sections import OcclusionConfig as OcclusionConfig
from intersect.sections import PlannerConfig as PlannerConfig
from intersect.sections import PomcpowConfig as PomcpowConfig
from intersect.sections import RandomConfig as RandomConfig
from intersect.sections import RewardConfig as RewardConfig
from intersect.sections import SensorConfig as SensorConfig
from intersect.sections import TTCConfig as TTCConfig
from intersect.sections import WorldConfig as WorldConfig

Scenario = Literal["right", "left"]

SCENARIOS: tuple[str, ...] = ("right", "left")


@dataclass(frozen=True)
class BuiltInPolicy:
    """A policy of the toolkit's own: its class, its settings' section, its decision period's key."""

    target: str  # `module:Name`, imported only when the policy is built (intersect.policies.make_policy)
    section: str | None  # the EpisodeConfig field holding its settings (None: it has none)
    period: str  # the dotted key of its decision period


# The one table of the built-in policies. Any other policy is named `package.module:Name` or by an
# installed `intersect.policies` entry point (intersect.policies.registry), configured by `policy_config`.
BUILT_IN: dict[str, BuiltInPolicy] = {
    "ttc": BuiltInPolicy("intersect.policies.ttc:TTCPolicy", "ttc", "ttc.period"),
    "random": BuiltInPolicy("intersect.policies.simple:RandomPolicy", "random", "random.period"),
    "pomcp": BuiltInPolicy("intersect.policies.pomcp:PomcpPolicy", "planner", "planner.period"),
    "go": BuiltInPolicy("intersect.policies.simple:GoPolicy", None, "ttc.period"),
    "pomcpow": BuiltInPolicy("intersect.policies.pomcpow:PomcpowPolicy", "pomcpow", "planner.period"),
    "creep": BuiltInPolicy("intersect.policies.creep:CreepPolicy", "occlusion", "ttc.period"),
}
POLICIES: tuple[str, ...] = tuple(BUILT_IN)
POLICY_NAME = re.compile(r"^[A-Za-z_][\w.-]*(:[A-Za-z_][\w.]*)?$")


class ConfigError(ValueError):
    """A configuration value or override is invalid; the message says which and how to fix it."""


@dataclass(frozen=True)
class EpisodeConfig:
    """Everything that determines an episode, given its seed."""

    scenario: Scenario = "right"
    policy: str = "ttc"  # one of POLICIES, an installed policy's name, or package.module:Name
    actions: tuple[float, ...] = setting((-4.0, -2.0, 0.0, 2.0), Range(-20.0, 20.0, unit="m/s^2"))
    world: WorldConfig = field(default_factory=WorldConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    belief: BeliefConfig = field(default_factory=BeliefConfig)
    ttc: TTCConfig = field(default_factory=TTCConfig)
    random: RandomConfig = field(default_factory=RandomConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    pomcpow: PomcpowConfig = field(default_factory=PomcpowConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    occlusion: OcclusionConfig = field(default_factory=OcclusionConfig)
    # An external policy's settings (docs/policies.md), `period` among them; empty for the built-in
    # policies, and then left out of `to_dict`, so their recordings are as before.
    policy_config: dict[str, Any] = field(default_factory=dict)

    def decision_period(self) -> float:
        """Seconds between the active policy's decisions (and sensor measurements)."""
        if self.policy in BUILT_IN:
            section, key = BUILT_IN[self.policy].period.split(".")
            return getattr(getattr(self, section), key)
        if "period" not in self.policy_config:
            raise ConfigError(f"policy {self.policy!r} has no policy_config.period: settle the config first "
                              "(intersect.policies.registry.settle)")
        return float(self.policy_config["period"])

    def validate(self) -> EpisodeConfig:
        """Check every field, without importing an external policy (recordings are read where their
        policy is not installed): `intersect.policies.registry.settle` checks the policy itself."""
        if self.scenario not in SCENARIOS:
            raise ConfigError(f"unknown scenario {self.scenario!r}: use one of {', '.join(SCENARIOS)}")
        if not isinstance(self.policy, str) or not POLICY_NAME.match(self.policy):
            raise ConfigError(f"unknown policy {self.policy!r}: use one of {', '.join(POLICIES)}, an installed "
                              "policy's name (`intersect policies`), or package.module:Name")
        if not isinstance(self.policy_config, dict):
            raise ConfigError(f"policy_config must be a table of fields, got {self.policy_config!r}")
        if self.policy in POLICIES and self.policy_config:
            raise ConfigError(f"policy_config.{sorted(self.policy_config)[0]} is set, but policy {self.policy} takes "
                              f"no policy_config: its settings are `intersect config`'s {self.policy} keys")
        problem = next(problems(self), None)
        if problem is not None:
            raise ConfigError(problem)
        return self


def to_dict(config: Any, full: bool = False) -> dict[str, Any]:
    """The config as plain JSON-able data (tuples become lists); an empty policy_config left out,
    and the occlusion keys while they hold the open junction's defaults (unless `full`)."""
    data = json.loads(json.dumps(dataclasses.asdict(config)))
    if isinstance(config, EpisodeConfig) and not config.policy_config:
        del data["policy_config"]
    if full:
        return data
    if isinstance(config, EpisodeConfig) and config.world.occlusion == "none" and config.occlusion == OcclusionConfig():
        del data["world"]["occlusion"], data["occlusion"]  # the open junction's recordings are as before
    return data


def _coerce(value: Any, hint: Any, key: str) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a table of fields, got {value!r}")
        return from_mapping(hint, value, key)
    if origin is Literal:
        if value not in typing.get_args(hint):
            allowed = ", ".join(map(str, typing.get_args(hint)))
            raise ConfigError(f"unknown {key.split('.')[-1]} {value!r}: use one of {allowed}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            if Ellipsis not in typing.get_args(hint):
                raise ConfigError(f"{key}={value!r} is not an interval: give two numbers [low, high], for example "
                                  f"{key}=[5, 20]")
            raise ConfigError(f"{key} must be a list, got {value!r}")
        (item,) = typing.get_args(hint)[:1]
        return tuple(_coerce(v, item, key) for v in value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key} must be a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {value!r}")
        return value
    if hint is str:
        return str(value)
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a table of fields, got {value!r}")
        return value
    if isinstance(hint, types.UnionType):
        return value
    return value


def from_mapping(cls: type, data: dict[str, Any], prefix: str = "") -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in fields(cls)}
    unknown = set(data) - names
    if unknown:
        key = f"{prefix}.{sorted(unknown)[0]}" if prefix else sorted(unknown)[0]
        raise ConfigError(f"unknown config key {key!r}: known keys here are {', '.join(sorted(names))}")
    kwargs = {k: _coerce(v, hints[k], f"{prefix}.{k}" if prefix else k) for k, v in data.items()}
    return cls(**kwargs)


def from_dict(data: dict[str, Any]) -> EpisodeConfig:
    """Rebuild a config from `to_dict` output (for example, from a recording)."""
    return from_mapping(EpisodeConfig, data).validate()


# Keys older recordings carry that the config no longer has: variants that were measured, shipped
# switched off and then removed (docs/pomcpow.md, docs/planner.md), and planner.rollout, which had
# one choice. Each with the value whose behaviour is today's (ANY: a setting of a retired switch,
# which acts only with the switch on): a recording is read without them, and one that set another
# value is a retired variant, which cannot be re-run (`retired_variants`).
ANY = object()
RETIRED: dict[str, Any] = {
    "planner.rollout": "ttc",
    "pomcpow.braking_threshold": 1.0, "pomcpow.rollout_politeness": 1.0, "pomcpow.leaf_value": "progress",
    "pomcpow.drivers.commit_offset": 0.0, "pomcpow.drivers.reaction_steps": 1,
    "pomcpow.drivers.surprise_prob": 0.0, "pomcpow.drivers.surprise_noise": 0.0,
    "planner.lateral_noise": 0.0, "planner.yielding": False, "planner.yield_min_gap": ANY,
    "planner.yield_max_decel": ANY, "planner.junction_commit": False, "belief.no_reversing": False,
    "planner.crossing_at": "exit", "world.idm.sigma": 0.0,
    # folded into constants, into the world's IDM, or into the whole driver model (`DriverModel`)
    "ttc.idm_accel": 2.0, "ttc.idm_decel": 4.0, "ttc.idm_tau": 1.0, "ttc.idm_min_gap": 2.0,
    "belief.mu0_cv": 0.5, "belief.prior_sigma_a": 2.0, "belief.sigma_v_cross": 0.05,
    "pomcpow.drivers.accel": 2.6, "pomcpow.drivers.decel": 4.5, "pomcpow.drivers.tau": 1.0,
    "pomcpow.drivers.min_gap": 2.5, "pomcpow.drivers.delta": 4.0,
    "pomcpow.drivers.conflict_offset": 0.0, "pomcpow.drivers.desired_cap": 0.0,
    "pomcpow.drivers.cruise_desired": "own", "pomcpow.drivers.standing_desired": "equilibrium",
    "pomcpow.drivers.yield_rule": "margin", "pomcpow.drivers.clear_offset": ANY, "pomcpow.drivers.merge_offset": ANY,
    "pomcpow.drivers.yield_prob": 1.0, "pomcpow.drivers.yield_spread": 0.0, "pomcpow.drivers.yield_decel_limit": ANY,
    # the obstacles' distribution, now the presets' alone (they acted only with world.occlusion "custom",
    # itself retired: RETIRED_CHOICES), the older [min, max] pairs among them; what cars hid (no car did)
    **{f"occlusion.{name}": ANY for name in (
        "building_prob", "building_width", "building_depth", "setback_main", "setback_minor", "width_fractions",
        "far_side", "parked_prob", "parked_bays", "building_width_min", "building_width_max", "building_depth_min",
        "building_depth_max", "setback_main_min", "setback_main_max", "setback_minor_min", "setback_minor_max",
        "parked_from", "parked_to")},
    "occlusion.rays": 180, "occlusion.vehicles_occlude": False, "pomcpow.substeps": 5,
    "belief.kind_reaction": 0.5, "world.ego_max_speed": 13.88,
}
# Choices a kept key no longer offers, and what a recording that made one is.
RETIRED_CHOICES: dict[str, tuple[Any, str]] = {
    "world.occlusion": ("custom", "obstacles drawn from the occlusion section's own distribution"),
}
_STRUCTURE = ("the whole driver model's structure, which `intersect fit-model` searches over and writes in its "
              "file's \"drivers\" (the planner keeps its default: docs/pomcpow.md)")
# What took the place of each removed key, for the one line that refuses it (`removed_key`).
REPLACED: dict[str, str] = {
    **{f"ttc.idm_{name}": "the TTC rule's IDM is a constant (intersect.policies.ttc.EGO_IDM)"
       for name in ("accel", "decel", "tau", "min_gap")},
    **{f"belief.{name}": f"a constant of the IMM's new tracks (intersect.belief.{name.upper()})"
       for name in ("mu0_cv", "prior_sigma_a", "sigma_v_cross")},
    **{f"pomcpow.drivers.{name}": f"the planner's drivers follow the world's IDM: world.idm.{name}"
       for name in ("accel", "decel", "tau", "min_gap", "delta")},
    **{f"pomcpow.drivers.{name}": _STRUCTURE
       for name in ("conflict_offset", "desired_cap", "cruise_desired", "standing_desired", "yield_rule",
                    "clear_offset", "merge_offset", "yield_prob", "yield_spread", "yield_decel_limit")},
    **{key: "the obstacles are drawn from a preset's distribution: world.occlusion=icra2018|urban|urban_traffic "
            "(intersect.occlusion.PRESETS)" for key, kept in RETIRED.items()
       if key.startswith("occlusion.") and kept is ANY},
    "occlusion.rays": "a constant of the recorded visibility polygon (intersect.sight.RAYS)",
    "pomcpow.substeps": "one collision test per world step: planner.period / world.step_length",
    "belief.kind_reaction": "a driver reacts to the ego on its next look: world.idm.reaction_time",
    "world.ego_max_speed": "the ego drives at most at the speed limit: world.speed_limit",
    "occlusion.vehicles_occlude": "other cars hide what is behind them in a preset: world.occlusion=urban_traffic",
}


def removed_key(key: str) -> str | None:
    """Why a key the config once had is refused, naming what replaced it; None for any other key."""
    if key in REPLACED:
        return f"config key {key!r} was removed: {REPLACED[key]}"
    if key in RETIRED:
        return f"config key {key!r} was removed: a variant measured and not kept (docs/pomcpow.md, docs/planner.md)"
    return None


def from_recorded(data: dict[str, Any]) -> EpisodeConfig:
    """A recording's config as the typed EpisodeConfig: fields it lacks at their defaults (the
    ones that keep the behaviour from before they existed), RETIRED keys left out. One that made a
    RETIRED_CHOICES choice is refused in one line: no config of today's describes it."""
    recorded = dotted({k: v for k, v in data.items() if k != "policy_config"})
    for key, (choice, what) in RETIRED_CHOICES.items():
        if recorded.get(key) == choice:
            raise ConfigError(f"the recording's config has {key}={json.dumps(choice)} ({what}), a variant since "
                              "removed: it cannot be read as a config of today's")
    return from_dict(_without(data, RETIRED))


def retired_variants(data: dict[str, Any]) -> list[str]:
    """`key=value` of each RETIRED key a recording's config sets to another value than today's
    behaviour: a variant whose code is gone, so the episode cannot be re-run as it was recorded."""
    recorded = dotted({k: v for k, v in data.items() if k != "policy_config"})
    return [f"{key}={json.dumps(recorded[key])}" for key, kept in RETIRED.items()
            if key in recorded and kept is not ANY and recorded[key] != kept]


def _without(data: dict[str, Any], retired: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    return {key: _without(value, retired, f"{prefix}{key}.") if isinstance(value, dict) and key != "policy_config"
            else value for key, value in data.items() if f"{prefix}{key}" not in retired}


def parse_value(text: str) -> Any:
    """A `--set` value: TOML scalar or array syntax, else a bare string."""
    problem = nesting_problem(text, keys=False)
    if problem is not None:
        raise ConfigError(f"--set value {text[:40]!r}... nests too deeply ({problem}; at most {MAX_NESTING} levels)")
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def with_overrides(config: EpisodeConfig, overrides: dict[str, Any]) -> EpisodeConfig:
    """Apply dotted-key overrides (`{"planner.queries": 500}`), checking keys and types. An external
    policy is not imported here: `intersect.policies.registry.settle` checks its policy_config
    against the policy and completes it with the policy's defaults."""
    data = to_dict(config, full=True)
    data.setdefault("policy_config", {})
    if "policy" in overrides and overrides["policy"] != data["policy"]:
        data["policy_config"] = {}  # another policy: the previous one's settings do not carry over
    for key, value in overrides.items():
        if key.startswith("policy_config."):
            _policy_config_table(data["policy_config"], key)[key.split(".")[-1]] = value
            continue
        if (removed := removed_key(key)) is not None:
            raise ConfigError(removed)
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                raise ConfigError(f"unknown config key {key!r}: see `intersect config` for all keys")
            node = node[part]
        if parts[-1] not in node or isinstance(node[parts[-1]], dict):
            raise ConfigError(f"unknown config key {key!r}: see `intersect config` for all keys")
        node[parts[-1]] = value
    return from_dict(data)


def _policy_config_table(table: dict[str, Any], key: str) -> dict[str, Any]:
    """The (nested) table of policy_config a dotted key's value goes in, made if missing (the
    policy checks the keys themselves)."""
    node = table
    for part in key.split(".")[1:-1]:
        if not isinstance(node.setdefault(part, {}), dict):
            raise ConfigError(f"config key {key!r}: {part} is a value, not a table")
        node = node[part]
    return node


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """`["planner.queries=500"]` -> `{"planner.queries": 500}`."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set {item!r} is not key=value: write for example --set planner.queries=500")
        out[key.strip()] = parse_value(text.strip())
    return out


def read_text(path: Path, what: str) -> str:
    """A user-given text file's contents, or a one-line ConfigError naming it and what is wrong."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{what} {path} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"{what} {path} is a directory: give a .toml file") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"{what} {path} is not UTF-8 text (byte {err.start}): give a .toml file") from None
    except OSError as err:
        raise ConfigError(f"{what} {path} cannot be read: {err.strerror}") from None
    problem = nesting_problem(text)
    if problem is not None:
        raise ConfigError(f"{what} {path} nests too deeply ({problem}; at most {MAX_NESTING} levels): a config "
                          "is a few tables of keys")
    return text


def load_toml(path: Path) -> dict[str, Any]:
    """A TOML config file as dotted overrides; or a JSON file whose "overrides" are dotted overrides
    (what `intersect fit-model` writes)."""
    text = read_text(path, "config file")
    if path.suffix == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise ConfigError(f"config file {path} is not valid JSON: {err}") from None
        if not isinstance(data, dict) or not isinstance(data.get("overrides"), dict):
            raise ConfigError(f"config file {path} has no \"overrides\" table: give a file `intersect fit-model` wrote")
        return dict(data["overrides"])
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"config file {path} is not valid TOML: {err}") from None
    return dotted(data)


def dotted(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested mapping as dotted keys: {"planner": {"queries": 5}} -> {"planner.queries": 5}."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out.update(dotted(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out
