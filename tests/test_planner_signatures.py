"""No function in intersect/planner (its sub-packages model/ and traffic/ included), compiled or not,
nested or a method, takes more than ten parameters: the kernels read their many parameters from
structs (model.Model, traffic.Scene, budget.Budget, the trees), not from long positional lists."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import types
from collections.abc import Iterator

from numba.core.registry import CPUDispatcher

import intersect.planner

MAX_PARAMETERS = 10


def parameters(code: types.CodeType) -> int:
    return (code.co_argcount + code.co_kwonlyargcount + bool(code.co_flags & inspect.CO_VARARGS)
            + bool(code.co_flags & inspect.CO_VARKEYWORDS))


def nested(code: types.CodeType) -> Iterator[types.CodeType]:
    """The code object and every function (or lambda) defined inside it."""
    yield code
    for constant in code.co_consts:
        if isinstance(constant, types.CodeType):
            yield from nested(constant)


def defined_in(obj: object, module: types.ModuleType) -> Iterator[types.CodeType]:
    """The code of every function `obj` is or holds (a class's methods), if written in `module`."""
    if isinstance(obj, CPUDispatcher):
        obj = obj.py_func
    if isinstance(obj, staticmethod | classmethod):
        obj = obj.__func__
    if isinstance(obj, property):
        for accessor in (obj.fget, obj.fset, obj.fdel):
            yield from defined_in(accessor, module)
    elif inspect.isclass(obj) and obj.__module__ == module.__name__:
        for member in vars(obj).values():
            yield from defined_in(member, module)
    elif inspect.isfunction(obj) and obj.__code__.co_filename == module.__file__:  # not a NamedTuple's __new__
        yield from nested(obj.__code__)


def planner_code() -> dict[str, types.CodeType]:
    found = {}
    for info in pkgutil.walk_packages(intersect.planner.__path__, "intersect.planner."):
        module = importlib.import_module(info.name)
        name = info.name.removeprefix("intersect.planner.")
        for obj in vars(module).values():
            for code in defined_in(obj, module):
                found[f"{name}.{code.co_qualname}"] = code
    for code in defined_in(intersect.planner.numba_cache_dir, intersect.planner):
        found[f"__init__.{code.co_qualname}"] = code
    return found


def test_no_planner_function_takes_more_than_ten_parameters() -> None:
    found = planner_code()
    # the search and its kernels are found (numba dispatchers, nested helpers and methods too)
    assert {"pomcp_search.search", "pomcpow_search.search", "tree.ucb_best", "tree.back_up", "model.step.step_world",
            "model.step.rollout", "traffic.drivers.step", "model.setup.root_belief_of.<locals>.stacked",
            "traffic.scene.scene_of", "pomcp_search.SearchTree.best_action"} <= set(found)
    too_long = {name: parameters(code) for name, code in found.items() if parameters(code) > MAX_PARAMETERS}
    assert not too_long, too_long
