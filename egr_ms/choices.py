"""One "unknown X (did you mean Y?); choose from ..." error for every named choice (tasks, regimes, profiles ...),
one "NAME='x' is not a number" error for every number read from an environment variable, and ``param``, a config
field with its help."""

from __future__ import annotations

import difflib
import os
from collections.abc import Iterable


def choice_error(kind: str, value, choices: Iterable) -> ValueError:
    """The error for ``value`` not in ``choices``, with the closest choice as a hint.

    >>> str(choice_error("profile", "quik", ["quick", "smoke"]))
    "unknown profile 'quik' (did you mean 'quick'?); choose from quick, smoke"
    """
    choices = [str(c) for c in choices]
    close = difflib.get_close_matches(str(value), choices, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return ValueError(f"unknown {kind} {value!r}{hint}; choose from {', '.join(choices)}")


def param(default, help: str, choices: Iterable | None = None):
    """A config dataclass field with its ``--help`` line (and choices): what a method's config declares, so that
    ``python -m egr_ms.train`` builds the method's flags from it (``methods.config_flags``)."""
    from dataclasses import field

    return field(default=default, metadata={"help": help, **({"choices": tuple(choices)} if choices else {})})


def check_choice(kind: str, value, choices: Iterable):
    """``value`` if it is one of ``choices``, else ``choice_error``."""
    choices = list(choices)
    if value not in choices:
        raise choice_error(kind, value, choices)
    return value


def env_number(name: str, kind: type = float, default=None):
    """The number (``kind``: ``int`` or ``float``) in environment variable ``name``; ``default`` when it is unset or
    blank, an error naming the variable when it is not such a number.

    >>> os.environ["EGR_DOCTEST_N"] = "two"
    >>> env_number("EGR_DOCTEST_N", int)
    Traceback (most recent call last):
    ...
    ValueError: environment variable EGR_DOCTEST_N='two' is not a whole number
    >>> del os.environ["EGR_DOCTEST_N"]
    """
    raw = os.environ.get(name, "").strip()
    if not raw:
        return default
    try:
        return kind(raw)
    except ValueError:
        what = "a whole number" if kind is int else "a number"
        raise ValueError(f"environment variable {name}={raw!r} is not {what}") from None
