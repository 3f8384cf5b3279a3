"""``module:attribute`` references: how a registry entry or a CLI flag names code that lives outside the package.

``python -m egr_ms.eval --operator mypkg.ops:salt_pepper`` imports ``mypkg.ops`` and takes its ``salt_pepper``;
the method registry (``egr_ms.policy.methods``) names its built-in losses the same way, so that it imports no torch.
Every failure is a ``ValueError`` that says which part of the reference is wrong. ``--import MODULE``
(``import_plugins``) imports a module that registers things (a method, a regime, an operator) before a command
line's parser is built from the registries.

>>> load_reference("egr_ms.choices:check_choice", "function").__name__
'check_choice'
>>> reference_of(load_reference("egr_ms.choices:check_choice", "function"))
'egr_ms.choices:check_choice'
>>> load_reference("egr_ms.choices:nope", "function")
Traceback (most recent call last):
...
ValueError: function reference 'egr_ms.choices:nope': module egr_ms.choices has no attribute 'nope'
"""

from __future__ import annotations

import argparse
import importlib
import re
from collections.abc import Sequence

_REF = re.compile(r"^([A-Za-z_][\w]*(?:\.[A-Za-z_][\w]*)*):([A-Za-z_][\w]*(?:\.[A-Za-z_][\w]*)*)$")


def is_reference(text: str) -> bool:
    """True if ``text`` has the ``module:attribute`` form (dotted names on both sides)."""
    return bool(_REF.match(text))


def load_reference(ref: str, what: str = "object") -> object:
    """The object ``ref`` = ``"package.module:name"`` names (``name`` may be dotted: ``module:Class.attr``).

    ``what`` names the expected kind in the error messages (e.g. "corruption operator").
    """
    m = _REF.match(ref)
    if not m:
        raise ValueError(f"{what} reference {ref!r} is not of the form package.module:attribute")
    module_name, attr = m.groups()
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as e:
        missing = e.name is not None and (module_name == e.name or module_name.startswith(e.name + "."))
        if missing:  # the module itself (or its package), not something it imports
            raise ValueError(f"{what} reference {ref!r}: no module named {e.name!r} on the Python path") from None
        raise ValueError(f"{what} reference {ref!r}: importing {module_name} failed: {e}") from e
    obj = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"{what} reference {ref!r}: module {module_name} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj


def reference_of(obj: object) -> str:
    """``module:qualname`` of a function or class; for another object, its class's, with the object's own
    ``repr`` when its class defines one (a dataclass ``DropOut(k=5)``), so that differently configured
    instances get different references."""
    if hasattr(obj, "__qualname__") and hasattr(obj, "__module__"):
        return f"{obj.__module__}:{obj.__qualname__}"
    cls = type(obj)
    if cls.__repr__ is not object.__repr__:
        return f"{cls.__module__}:{obj!r}"
    return f"{cls.__module__}:{cls.__qualname__}"


def add_import_argument(parser: argparse.ArgumentParser, example: str) -> None:
    """The ``--import MODULE`` option (repeatable) of a command that ``import_plugins`` ran on; ``example`` says
    what such a module registers."""
    parser.add_argument("--import", action="append", dest="modules", default=[], metavar="MODULE",
                        help=f"import MODULE first, e.g. one that registers {example}")


def import_plugins(argv: Sequence[str]) -> None:
    """Import every ``--import MODULE`` of the command line ``argv`` first, so that what the modules register is in
    the registries its parser and checks read; a module that fails to import exits with an error naming it."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--import", action="append", dest="modules", default=[])
    for name in pre.parse_known_args(list(argv))[0].modules:
        try:
            importlib.import_module(name)
        except ImportError as e:
            raise SystemExit(f"error: --import {name}: {e}") from None
