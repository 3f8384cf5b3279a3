"""One "unknown X (did you mean Y?); choose from ..." error for every named choice (tasks, regimes, profiles ...)."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


def choice_error(kind: str, value, choices: Iterable) -> ValueError:
    """The error for ``value`` not in ``choices``, with the closest choice as a hint.

    >>> str(choice_error("regime", "Claen", ["Clean", "NoUseless"]))
    "unknown regime 'Claen' (did you mean 'Clean'?); choose from Clean, NoUseless"
    """
    choices = [str(c) for c in choices]
    close = difflib.get_close_matches(str(value), choices, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return ValueError(f"unknown {kind} {value!r}{hint}; choose from {', '.join(choices)}")


def check_choice(kind: str, value, choices: Iterable):
    """``value`` if it is one of ``choices``, else ``choice_error``."""
    choices = list(choices)
    if value not in choices:
        raise choice_error(kind, value, choices)
    return value
