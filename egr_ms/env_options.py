"""The env options of every egr-ms env beyond ManiSkill's keyword arguments, in one place and without the simulator:
``gym.make(task, base_deadband=0.05)``, ``python -m egr_ms.collect --env-option plain_tables=true``. They are
controls for diagnosis runs, recorded wherever an env's make arguments are (a trajectory file's ``env_kwargs``,
a checkpoint's ``env_options``, every evaluation record), so that a run made with one cannot pass for a normal run.
"""

from __future__ import annotations

from egr_ms.choices import choice_error

# The env's own options beyond ManiSkill's (``gym.make(task, base_deadband=0.05)``), with their defaults: controls
# for diagnosis runs, recorded wherever an env's make arguments are (the demos' ``env_kwargs``, checkpoints, records).
# base_deadband: a base command whose every normalised component is under it is zero, as some base drivers do (the
#   flow policies leak small base commands into touch slides; the experts' base commands are 0 or large, so a small
#   deadband changes no demo: results/diagnosis/README.md, section 14);
# plain_tables: plain table tops instead of the patterned ones (the texture control,
#   scripts/diagnosis/texture_control.sh).
ENV_OPTIONS = {"base_deadband": 0.0, "plain_tables": False}


def check_env_options(options: dict) -> dict:
    """``options`` with every env option filled in from ``ENV_OPTIONS``; an unknown name or a value of another
    type is a clear error.

    >>> check_env_options({"plain_tables": True})
    {'base_deadband': 0.0, 'plain_tables': True}
    >>> check_env_options({"deadband": 0.1})
    Traceback (most recent call last):
    ...
    ValueError: unknown env option 'deadband' (did you mean 'base_deadband'?); choose from base_deadband, plain_tables
    """
    for k, v in options.items():
        if k not in ENV_OPTIONS:
            raise choice_error("env option", k, ENV_OPTIONS)
        default = ENV_OPTIONS[k]
        number = isinstance(v, int | float) and not isinstance(v, bool)
        if not (isinstance(v, bool) if isinstance(default, bool) else number):
            raise ValueError(f"env option {k}={v!r} must be a {type(default).__name__}")
    return {k: type(d)(options.get(k, d)) for k, d in ENV_OPTIONS.items()}


def parse_env_options(pairs: list[str] | None) -> dict:
    """``["plain_tables=true", "base_deadband=0.05"]`` (the CLI's ``--env-option``) as checked env options.

    >>> parse_env_options(["plain_tables=true", "base_deadband=0.05"])
    {'base_deadband': 0.05, 'plain_tables': True}
    """
    out = {}
    for pair in pairs or []:
        name, sep, raw = pair.partition("=")
        if not sep:
            raise ValueError(f"--env-option {pair!r}: give NAME=VALUE (options: {', '.join(ENV_OPTIONS)})")
        if name in ENV_OPTIONS and isinstance(ENV_OPTIONS[name], bool):
            if raw.lower() not in ("true", "false", "1", "0"):
                raise ValueError(f"env option {name}={raw!r} must be true or false")
            out[name] = raw.lower() in ("true", "1")
        else:
            try:
                out[name] = float(raw)
            except ValueError:
                out[name] = raw  # check_env_options names the option and the type it wants
    return check_env_options(out)


def add_env_option_argument(parser) -> None:
    parser.add_argument("--env-option", action="append", metavar="NAME=VALUE",
                        help="an env option for every env this run makes, recorded with its outputs: "
                             + ", ".join(f"{k} (default {v})" for k, v in ENV_OPTIONS.items()))


def recorded_env_options(meta: dict) -> dict:
    """The env options a trajectory file's JSON ``meta`` was recorded with (files from before they were recorded:
    the defaults)."""
    kwargs = meta["env_info"].get("env_kwargs", {})
    return check_env_options({k: kwargs[k] for k in ENV_OPTIONS if k in kwargs})
