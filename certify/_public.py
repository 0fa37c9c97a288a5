"""Argument checks for the public functions, and calling a module as its main function.

Errors name the argument and echo the bad value, ``f"{name}={value!r} must be ..."``, as
:class:`~certify.errors.UsageError` (a ``ValueError``): a bad call fails at the boundary with
a message saying what to pass, never deep inside a checker.
"""

from __future__ import annotations

import sys
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

from certify.errors import UsageError

__all__ = ["callable_module", "need_bool", "need_instance", "need_optional_positive_int",
           "need_optional_str", "need_path", "need_positive_int"]


def need_positive_int(name: str, value: object) -> int:
    """``value`` itself when it is an ``int`` ≥ 1 (not a bool)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise UsageError(f"{name}={value!r} must be a positive integer")
    return value


def need_optional_positive_int(name: str, value: object) -> int | None:
    """``None`` or a positive integer."""
    return None if value is None else need_positive_int(name, value)


def need_optional_str(name: str, value: object) -> str | None:
    """``None`` or a non-empty string."""
    if value is not None and (not isinstance(value, str) or not value):
        raise UsageError(f"{name}={value!r} must be None or a non-empty string")
    return value


def need_bool(name: str, value: object) -> bool:
    """``True`` or ``False`` (no truthy stand-ins: ``prove="no"`` is an error, not a yes)."""
    if not isinstance(value, bool):
        raise UsageError(f"{name}={value!r} must be True or False")
    return value


def need_instance(name: str, value: object, cls: type, what: str) -> Any:
    """``value`` when it is a ``cls``; ``what`` says in words what to pass instead."""
    if not isinstance(value, cls):
        raise UsageError(f"{name}={value!r} must be {what}")
    return value


def need_path(name: str, value: object) -> Path:
    """A ``str`` or ``os.PathLike`` as a :class:`~pathlib.Path`."""
    if isinstance(value, Path):
        return value
    if isinstance(value, str) and value:
        return Path(value)
    if hasattr(value, "__fspath__"):
        return Path(value)  # type: ignore[arg-type]
    raise UsageError(f"{name}={value!r} must be a path (str or os.PathLike)")


def callable_module(module_name: str, function: Callable[..., Any]) -> None:
    """Let ``module_name`` be called as ``function`` (``certify.prove(model)``).

    The public names ``certify.prove`` and ``certify.simulate`` are also a package and a
    module of the library.  Binding a function over them in ``certify/__init__`` would break
    ``import certify.prove.sos as sos`` (which looks the attribute up); giving the module a
    ``__call__`` (the module ``__class__`` assignment of the Python data model) keeps every
    import form working and makes the call do what the public name promises.
    """
    module = sys.modules[module_name]

    class _CallableModule(types.ModuleType):
        def __call__(self, *args: Any, **kwargs: Any) -> Any:
            return function(*args, **kwargs)

    _CallableModule.__call__.__doc__ = function.__doc__
    module.__class__ = _CallableModule
