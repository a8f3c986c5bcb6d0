"""Policies from outside the toolkit: `package.module:Name`, or an installed package's entry point in
the group `intersect.policies` (by its name), and their settings, `policy_config`.

A policy is a class built as `Name(config: EpisodeConfig)` with `period` (seconds between decisions),
`reset(path, rng)` and `decide(belief, observation) -> Decision` (intersect.policies.base). It may
declare its settings as a dataclass `Name.Config` (ranges in `Name.limits`, keyed by field): `settle`
checks `policy_config` against it and completes it with the defaults, so that every recording
carries every setting the policy ran with. docs/policies.md is the contract.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import json
import math
import numbers
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from importlib.metadata import entry_points
from types import FrameType
from typing import Any, TypeVar

import numpy as np

from intersect import interrupts
from intersect.config import BUILT_IN, POLICIES, ConfigError, EpisodeConfig, dotted, from_mapping, to_dict
from intersect.geometry import EgoPath
from intersect.limits import Range, field_problem
from intersect.policies.base import Decision, Policy
from intersect.state import Belief, Observation

ENTRY_POINT_GROUP = "intersect.policies"
# Names this toolkit itself gives to policies it resolves like external ones (they have a policy_config).
BUNDLED = {"agent": "intersect.policies.agent:AgentPolicy"}
CONTRACT = "see docs/policies.md"
TIMEOUT_KEY = "decide_timeout"  # policy_config's reserved key: seconds one decide() may take (absent: no limit)
TIMEOUT_RANGE = Range(0.0, 3600.0, low_open=True, unit="s")
T = TypeVar("T")


class PolicyError(ConfigError):
    """A policy cannot be found, imported, built or used; the message names it and says why."""


def installed() -> dict[str, str]:
    """Name -> `module:attr` of every installed `intersect.policies` entry point."""
    return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}


def shadowed() -> dict[str, str]:
    """The installed entry points whose name is a built-in policy's: ignored, the built-in runs."""
    return {name: target for name, target in installed().items() if name in POLICIES or name in BUNDLED}


def _failure(err: BaseException) -> bool:
    """Whether a BaseException out of a plugin is the plugin's failure to report (a sys.exit, its own
    KeyboardInterrupt, any other BaseException), rather than the user's Ctrl-C or SIGTERM, which
    must stop the run as everywhere else."""
    return not (isinstance(err, KeyboardInterrupt) and interrupts.signalled())


def _what(err: BaseException) -> str:
    if isinstance(err, SystemExit):
        return f"called sys.exit({err.code!r})"
    return f"raised {type(err).__name__}" + (f": {err}" if str(err) else "")


@contextlib.contextmanager
def plugin_code() -> Iterator[None]:
    """The plugin's own code runs with its prints sent to stderr: stdout carries the command's output
    (`reproduce --format json`) and nothing else."""
    with contextlib.redirect_stdout(sys.stderr):
        yield


def _cwd_importable() -> None:
    """`module:Name` resolves from the working directory too, as `python -m` would (the
    `intersect` script's own directory is what Python puts first on its path)."""
    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:
        sys.path.insert(0, cwd)


def _import(target: str, name: str) -> Any:
    module_name, _, attr = target.partition(":")
    _cwd_importable()
    try:
        with plugin_code():
            module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name is not None and (module_name + ".").startswith(err.name + "."):
            raise PolicyError(f"policy {name!r}: no module named {err.name!r} (run from the directory that holds "
                              "it, or install its package)") from None
        raise PolicyError(f"policy {name!r}: importing {module_name} failed: {err}") from None
    except BaseException as err:  # noqa: BLE001 - whatever the plugin's module raised, as one line naming it
        if not _failure(err):
            raise
        raise PolicyError(f"policy {name!r}: importing {module_name} {_what(err)}") from None
    obj: Any = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise PolicyError(f"policy {name!r}: module {module_name} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj


def _target(name: str) -> str:
    if ":" in name:
        return name
    if name in BUNDLED:
        return BUNDLED[name]
    found = installed()
    if name not in found:
        plugins = ", ".join(sorted(found)) or "none installed"
        raise PolicyError(f"unknown policy {name!r}: use one of {', '.join(POLICIES)}, an installed policy "
                          f"({plugins}), or package.module:Name")
    return found[name]


_CLASSES: dict[str, type] = {}


def builtin_class(name: str) -> type:
    """The class of a built-in policy, as `intersect.config.BUILT_IN` names it."""
    module_name, _, attr = BUILT_IN[name].target.partition(":")
    return getattr(importlib.import_module(module_name), attr)


def policy_class(name: str) -> type:
    """The class an external policy's name stands for, checked for the methods a policy needs."""
    if name in _CLASSES:
        return _CLASSES[name]
    target = _target(name)
    cls = _import(target, name)
    if not isinstance(cls, type):
        raise PolicyError(f"policy {name!r}: {target} is a {type(cls).__name__}, not a class ({CONTRACT})")
    for method in ("reset", "decide"):
        if not callable(getattr(cls, method, None)):
            raise PolicyError(f"policy {name!r}: {cls.__name__} has no {method}() method, so it is not a policy "
                              f"({CONTRACT})")
    config_class = getattr(cls, "Config", None)
    if config_class is not None and not dataclasses.is_dataclass(config_class):
        raise PolicyError(f"policy {name!r}: {cls.__name__}.Config is not a dataclass ({CONTRACT})")
    _CLASSES[name] = cls
    return cls


def _settings_table(cls: type, given: dict[str, Any], name: str) -> dict[str, Any]:
    """policy_config completed with the policy's defaults, `period` always among them."""
    config_class = getattr(cls, "Config", None)
    fields = {f.name for f in dataclasses.fields(config_class)} if config_class is not None else set()
    own = {k: v for k, v in given.items() if k not in ("period", TIMEOUT_KEY) or k in fields}
    if config_class is None and own:
        raise PolicyError(f"policy {name!r} takes no policy_config.{sorted(own)[0]}: {cls.__name__} declares no "
                          f"Config, so only policy_config.period ({CONTRACT})")
    try:
        table = to_dict(from_mapping(config_class, own, "policy_config")) if config_class is not None else {}
    except ConfigError as err:
        raise PolicyError(f"policy {name!r}: {err}") from None
    if "period" not in table:
        period = given.get("period", getattr(cls, "period", None))
        if isinstance(period, bool) or not isinstance(period, (int, float)):
            raise PolicyError(f"policy {name!r}: {cls.__name__} has no period: give it a class attribute `period` "
                              f"(seconds between decisions) or a Config field `period` ({CONTRACT})")
        table = {"period": float(period), **table}
    if TIMEOUT_KEY in given and TIMEOUT_KEY not in fields:
        table[TIMEOUT_KEY] = given[TIMEOUT_KEY]
    limits: dict[str, Range] = {f"policy_config.{k}": r for k, r in getattr(cls, "limits", {}).items()}
    limits[f"policy_config.{TIMEOUT_KEY}"] = TIMEOUT_RANGE
    for key, value in dotted(table).items():
        problem = field_problem(f"policy_config.{key}", tuple(value) if isinstance(value, list) else value, limits)
        if problem is not None:
            raise PolicyError(f"policy {name!r}: {problem}")
    return table


def settle(config: EpisodeConfig) -> EpisodeConfig:
    """The config with an external policy resolved and its policy_config checked and completed
    (a built-in policy's config as it is). Raises PolicyError, one line naming the policy."""
    if config.policy in POLICIES:
        return config
    table = _settings_table(policy_class(config.policy), dict(config.policy_config), config.policy)
    if table == config.policy_config:
        return config
    return dataclasses.replace(config, policy_config=table).validate()


def policy_settings(config: EpisodeConfig) -> Any:
    """The policy's `Config` instance for this (settled) config: what a policy reads its settings from."""
    cls = policy_class(config.policy)
    config_class = getattr(cls, "Config", None)
    if config_class is None:
        raise PolicyError(f"policy {config.policy!r}: {cls.__name__} declares no Config")
    names = {f.name for f in dataclasses.fields(config_class)}
    return from_mapping(config_class, {k: v for k, v in config.policy_config.items() if k in names})


def checked_decision(name: str, decision: Any) -> Decision:
    """The decision, if it is one a recording can hold; else a PolicyError naming the policy."""
    if not isinstance(decision, Decision):
        raise PolicyError(f"policy {name!r}: decide() returned {type(decision).__name__}, not "
                          f"intersect.policies.Decision ({CONTRACT})")
    accel = decision.accel
    if isinstance(accel, bool) or not isinstance(accel, numbers.Real) or not math.isfinite(accel):
        raise PolicyError(f"policy {name!r}: decide() returned accel={accel!r}, not a finite number of m/s^2")
    if not isinstance(decision.info, dict):
        raise PolicyError(f"policy {name!r}: decide() returned info of type {type(decision.info).__name__}, "
                          "not a dict")
    problem = json_problem(decision.info)
    if problem is not None:
        raise PolicyError(f"policy {name!r}: decide() returned info that a recording cannot hold ({problem}): "
                          "give JSON values (numbers, strings, lists, dicts, numpy arrays)")
    return decision if type(accel) is float else Decision(float(accel), decision.info)


def _numpy(value: Any) -> Any:
    if isinstance(value, (np.ndarray, np.generic)):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON")


def json_problem(info: dict[str, Any]) -> str | None:
    """Why `info` cannot be recorded as JSON, or None."""
    try:
        json.dumps(info, default=_numpy)
    except (TypeError, ValueError, RecursionError) as err:
        return str(err)
    return None


class DecideTimeout(Exception):
    pass


def _on_alarm(signum: int, frame: FrameType | None) -> None:
    raise DecideTimeout


@contextlib.contextmanager
def time_limit(seconds: float | None) -> Iterator[None]:
    """The body ends with DecideTimeout after `seconds` of wall time (None: no limit). A real-time
    timer and SIGALRM: the body must run Python code now and then (a call stuck inside C code that
    never returns to Python is not interrupted)."""
    if seconds is None:
        yield
        return
    previous = signal.signal(signal.SIGALRM, _on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


class ExternalPolicy:
    """An external policy behind the one interface: what it raises, or returns wrongly, becomes a
    PolicyError naming it (one line for the user, not a traceback from inside the plugin). Its
    prints go to stderr; with `policy_config.decide_timeout`, a decide() that takes longer fails
    the episode, naming the policy."""

    def __init__(self, name: str, policy: Any, timeout: float | None = None) -> None:
        self.name, self.policy, self.timeout = name, policy, timeout
        self.period = float(policy.period)

    def _call(self, method: str, *args: Any) -> Any:
        return guarded_call(self.name, f"{method}()", lambda: getattr(self.policy, method)(*args), self.timeout)

    def reset(self, path: EgoPath, rng: np.random.Generator) -> None:
        self._call("reset", path, rng)

    def decide(self, belief: Belief, observation: Observation) -> Decision:
        return checked_decision(self.name, self._call("decide", belief, observation))


def guarded_call(name: str, what: str, call: Callable[[], T], timeout: float | None = None) -> T:
    """Run the plugin's code: its prints to stderr, its failures (any BaseException but the user's
    interrupt) as one PolicyError naming it, and at most `timeout` seconds when given."""
    try:
        with plugin_code(), time_limit(timeout):
            return call()
    except PolicyError:
        raise
    except DecideTimeout:
        raise PolicyError(f"policy {name!r}: {what} took longer than policy_config.{TIMEOUT_KEY} = {timeout:g} s") \
            from None
    except BaseException as err:  # noqa: BLE001 - the plugin's bug, reported as one line naming it
        if not _failure(err):
            raise
        raise PolicyError(f"policy {name!r}: {what} {_what(err)}") from err


def build_external(config: EpisodeConfig) -> Policy:
    """An external policy built for this (settled) config, its period checked against the config's."""
    name = config.policy
    cls = policy_class(name)
    timeout = config.policy_config.get(TIMEOUT_KEY)
    if timeout is not None and threading.current_thread() is not threading.main_thread():
        raise PolicyError(f"policy {name!r}: policy_config.{TIMEOUT_KEY} needs the episode to run in a main thread "
                          "(a timer signal ends a decide() that takes too long)")
    policy = guarded_call(name, f"{cls.__name__}(config)", lambda: cls(config))
    period = getattr(policy, "period", None)
    if isinstance(period, bool) or not isinstance(period, (int, float)) or not math.isclose(
            period, config.decision_period(), rel_tol=1e-9):
        raise PolicyError(f"policy {name!r}: its period is {period!r}, but policy_config.period is "
                          f"{config.decision_period()}: set self.period from config.policy_config['period']")
    return ExternalPolicy(name, policy, None if timeout is None else float(timeout))
