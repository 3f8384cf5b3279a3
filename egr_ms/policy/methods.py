"""The training methods, each declared once: name -> loss, display name, report order, ``python -m egr_ms.train`` flags.

Everything that names a method reads this registry: ``training_loss`` calls the method's loss,
``TrainConfig`` checks its name, the training CLI offers one flag per method, ``profiles.STUDY_METHODS`` lists the
study's runs, evaluation names a checkpoint with ``run_name`` and the report orders its rows with ``method_order``.

A method owns its settings: ``Method.config`` is a frozen dataclass whose fields (declared with
``choices.param(default, help)``) are the method's settings. ``TrainConfig.method_config`` holds an instance (the
defaults unless set), checkpoints store it, the loss receives it, and ``python -m egr_ms.train`` offers one flag per
field, ``--<method>.<field>`` (``--egr.lambda_inv 2.0``, ``--moddrop.p 0.5``; ``config_flags``).

A *variant* is a registered method trained with some of its config's fields changed (``egr_uniform``: EGR with
``gating="uniform"``). Its checkpoints store the method it trains (``TrainConfig.method == "egr"``) and the changed
fields, and ``run_name`` gives them back the variant's name, as checkpoints always have.

Adding a method: write its loss with the signature of ``LossFn`` (``objective.flow_pass`` is the clean
flow-matching pass every built-in starts from; ``objective.vanilla_loss`` is the shortest example), give it a config
if it has settings, and register it:

    @dataclass(frozen=True)
    class L1Config:
        weight: float = param(0.5, "weight of the L1 term")

    register_method(Method("l1", loss=l1_loss, display="L1 flow", flags=("--l1",), config=L1Config))

Then ``TrainConfig(method="l1")`` trains it in any process that imported the registering module, and so does
``python -m egr_ms.train --import mypkg.methods --l1 --l1.weight 0.3``; the metrics its loss returns are columns
of ``metrics.csv``. The built-ins name their losses and configs by ``module:attribute`` reference
(``plugins.load_reference``), loaded on first use: this module imports no torch, and the report can order methods
without it.

>>> method_order(["egr", "zeta", "vanilla", "augment"])  # registered order, unknown names after, EGR last
['vanilla', 'augment', 'zeta', 'egr']
>>> run_name("egr", {"gating": "uniform", "tau_low": 0.2}), run_name("egr", {"gating": "evidence"})
('egr_uniform', 'egr')
>>> trainable("egr_uniform")
Traceback (most recent call last):
...
ValueError: egr_uniform is a variant of egr; train it with --egr --egr.gating uniform
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import typing
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from egr_ms.choices import check_choice
from egr_ms.plugins import load_reference

if TYPE_CHECKING:  # annotations only: importing them would import torch
    import torch

    from egr_ms.policy.model import FlowPolicy
    from egr_ms.policy.objective import MethodLoss

# loss(policy, batch, cfg, generator, **options) -> MethodLoss: the method's clean pass and its extra loss terms.
# batch: a collated training batch (``objective.method_loss`` lists its keys); cfg: the method's config instance
# (``Method.config``; None for a method without one); generator: the step's generator, the source of every random
# draw; options: test switches of the EGR loss (skip_zero, reencode_all), which another loss may ignore.
LossFn = Callable[["FlowPolicy", Mapping, Any, "torch.Generator"], "MethodLoss"]

BASELINE = "vanilla"  # the default of ``python -m egr_ms.train``, and the study's reference policy
PROPOSED = "egr"  # the paper's method: last in every table, compared against each other method
PAPER_METHODS = ("vanilla", "moddrop", "egr")  # the methods of the paper's Tables 1 and 2
_NAME = re.compile(r"^[A-Za-z0-9_.+-]+$")  # what ``--ckpt NAME=PATH`` accepts (eval.policies)
_UNKNOWN_ORDER = 1_000  # names no registered method has (``--ckpt NAME=PATH``) come after the registered ones


@dataclass(frozen=True)
class Method:
    """One training method (or variant) of the study."""

    name: str  # TrainConfig.method, and the name in checkpoints, records, tables, runs/<profile>/train/<name>
    loss: LossFn | str | None  # the loss, or a "module:function" reference to it; None for a variant
    display: str  # the name in prose (study headline, --help)
    flags: tuple[str, ...] = ()  # python -m egr_ms.train flags selecting it; () for none (vanilla: the default)
    help: str = ""  # the flag's --help line
    order: int = 50  # rank in report tables, lower first (PROPOSED always last)
    trains: str | None = None  # a variant: the registered method it trains
    sets: tuple[tuple[str, Any], ...] = ()  # a variant: the config fields it sets, as (field, value) pairs
    # the method's settings: a frozen dataclass (fields made with ``choices.param``) or a "module:Class" reference;
    # None for a method without settings (vanilla). A variant has the config of the method it trains
    config: type | str | None = None
    study: bool = False  # one of the runs ``python -m egr_ms.pipeline`` trains and evaluates
    # optimizer-step time relative to vanilla's at the same batch (``python -m egr_ms.bench train``; a variant
    # costs what the method it trains costs): the pipeline starts the longest runs first, so that a run that
    # starts last is a short one
    step_cost: float = 1.0

    def __post_init__(self):
        if not _NAME.match(self.name):
            raise ValueError(f"method name {self.name!r} may use only letters, digits and _ . + -")
        if self.flags and not self.flags[0].startswith("--"):
            raise ValueError(f"method {self.name}: flags must start with a --flag, got {self.flags}")
        if self.is_variant:
            if self.loss is not None or not self.sets or self.config is not None:
                raise ValueError(f"variant {self.name} of {self.trains}: give the config fields it sets (sets=...), "
                                 "no loss or config")
        else:
            if self.loss is None or self.sets:
                raise ValueError(f"method {self.name}: give a loss (a callable or 'module:function'); sets= is for "
                                 "variants (trains=...)")
            if len(self.flags) > 1:
                raise ValueError(f"method {self.name}: one selecting flag, got {self.flags}")

    @property
    def is_variant(self) -> bool:
        return self.trains is not None

    def resolve_loss(self) -> LossFn:
        """The loss callable; a ``module:function`` reference is imported here (on first use)."""
        loss = load_reference(self.loss, f"method {self.name}'s loss") if isinstance(self.loss, str) else self.loss
        if not callable(loss):
            raise ValueError(f"method {self.name}'s loss {self.loss!r} is not callable")
        return loss

    def resolve_config(self) -> type | None:
        """The config dataclass (of the method a variant trains); a ``module:Class`` reference is imported here."""
        if self.is_variant:
            return get_method(self.trains).resolve_config()
        cls = load_reference(self.config, f"method {self.name}'s config") if isinstance(self.config, str) \
            else self.config
        if cls is not None and not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
            raise ValueError(f"method {self.name}'s config {self.config!r} is not a dataclass")
        return cls


METHODS: dict[str, Method] = {}  # name -> Method, in registration order (the study's order of runs)


def register_method(method: Method, *, replace: bool = False) -> Method:
    """Add ``method`` to the registry (``replace=True`` to overwrite one of the same name); returns it."""
    if method.name in METHODS and not replace:
        raise ValueError(f"a method called {method.name!r} is registered already (replace=True overwrites it)")
    if method.is_variant:  # its fields are checked when its config is made (make_config): that imports torch
        trainable(method.trains)
    elif method.flags:
        taken = {m.flags[0]: m.name for m in METHODS.values() if not m.is_variant and m.flags and m.name != method.name}
        if method.flags[0] in taken:
            raise ValueError(f"flag {method.flags[0]} of method {method.name} already selects {taken[method.flags[0]]}")
    METHODS[method.name] = method
    return method


def unregister_method(name: str) -> Method:
    """Remove and return a registered method (and nothing else: variants of it stay registered)."""
    return METHODS.pop(get_method(name).name)


def get_method(name: str) -> Method:
    """The method or variant called ``name``; a did-you-mean error naming the choices otherwise."""
    return METHODS[check_choice("method", name, METHODS)]


def trainable(name: str) -> Method:
    """The method ``TrainConfig.method`` may name: a registered method that is not a variant."""
    m = METHODS.get(name)
    if m is not None and m.is_variant:
        raise ValueError(f"{name} is a variant of {m.trains}; train it with {' '.join(m.flags)}")
    return METHODS[check_choice("method", name, trainable_names())]


def trainable_names() -> tuple[str, ...]:
    return tuple(n for n, m in METHODS.items() if not m.is_variant)


def study_flags() -> dict[str, tuple[str, ...]]:
    """The study's runs: name -> ``python -m egr_ms.train`` flags, in registration order."""
    return {n: m.flags for n, m in METHODS.items() if m.study}


def runnable_flags() -> dict[str, tuple[str, ...]]:
    """Every registered method and variant the pipeline can run when asked (``--methods``): name -> its
    ``python -m egr_ms.train`` flags, in registration order; the study's runs (``study_flags``) are the default."""
    return {n: m.flags for n, m in METHODS.items()}


def step_cost(name: str) -> float:
    """A registered method's (or variant's) optimizer-step time relative to vanilla's (``Method.step_cost``)."""
    m = get_method(name)
    return get_method(m.trains).step_cost if m.is_variant else m.step_cost


def run_name(method: str, config: Mapping[str, Any] | None) -> str:
    """The name a run of ``method`` with config fields ``config`` (a dict; missing fields match nothing) goes by:
    the variant of ``method`` whose fields it has, else ``method``."""
    config = config or {}
    for m in METHODS.values():
        if m.trains == method and all(k in config and config[k] == v for k, v in m.sets):
            return m.name
    return method


def make_config(method: str, config: Any = None):
    """``config`` as the trainable ``method``'s config instance: None gives the defaults, a dict (a checkpoint's
    ``train_config["method_config"]``) is built into the dataclass; another type is a clear error."""
    cls = trainable(method).resolve_config()
    if cls is None:
        if config not in (None, {}):
            raise ValueError(f"method {method} has no settings, got method_config={config!r}")
        return None
    if config is None:
        return cls()
    if isinstance(config, Mapping):
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(config) - names)
        if unknown:
            raise ValueError(f"{method}'s config {cls.__name__} has no fields {unknown}; it has {', '.join(names)}")
        return cls(**config)
    if not isinstance(config, cls):
        raise ValueError(f"method {method} takes a {cls.__name__}, got {type(config).__name__}")
    return config


def _parse_bool(text: str) -> bool:
    if text.lower() in ("true", "1", "yes"):
        return True
    if text.lower() in ("false", "0", "no"):
        return False
    raise argparse.ArgumentTypeError(f"{text!r} is not true or false")


def config_flags(parser: argparse.ArgumentParser) -> dict[str, tuple[str, str]]:
    """Add ``--<method>.<field>`` for every field of every registered method's config (type, default, help and
    choices from the field); returns {argparse dest: (method, field)}."""
    dests = {}
    for m in METHODS.values():
        cls = None if m.is_variant else m.resolve_config()
        if cls is None:
            continue
        group = parser.add_argument_group(f"{m.display} settings (with {m.flags[0] if m.flags else m.name})")
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            kind = hints[f.name]
            if kind not in (bool, int, float, str):
                raise ValueError(f"method {m.name}: config field {f.name} is a {kind}; flags take bool, int, float "
                                 "or str")
            dest = f"{m.name}__{f.name}"
            group.add_argument(f"--{m.name}.{f.name}", dest=dest, type=_parse_bool if kind is bool else kind,
                               default=None, choices=f.metadata.get("choices"),
                               metavar=None if f.metadata.get("choices") else kind.__name__.upper(),
                               help=f"{f.metadata.get('help', '')} (default {f.default})")
            dests[dest] = (m.name, f.name)
    return dests


def method_order(names: Iterable[str]) -> list[str]:
    """Distinct ``names`` in report order: registered methods by ``order``, unknown names after them (by name),
    the proposed method last."""
    def key(n: str):
        m = METHODS.get(n)
        return n == PROPOSED, m.order if m is not None else _UNKNOWN_ORDER, n

    return sorted(set(names), key=key)


def training_loss(policy: FlowPolicy, batch: Mapping, method: str, cfg: Any = None,
                  generator: torch.Generator | None = None, **options) -> tuple[torch.Tensor, dict[str, float]]:
    """Loss of one collated batch for the trainable ``method``: ``objective.method_loss`` with its loss function and
    its config (``cfg``: an instance, a dict of fields, or None for the defaults; ``options``: skip_zero,
    reencode_all, flow_samples). The dispatch lives here, not in ``objective``, so that the objective's maths
    never imports the registry that names them (no import cycle)."""
    from egr_ms.policy.objective import method_loss

    return method_loss(policy, batch, trainable(method).resolve_loss(), make_config(method, cfg), generator,
                       **options)


# --- the study's methods: the paper's three, then the ablations a reviewer asks for (is EGR just augmentation? does
# the evidence matter? is the touch slides' shut gate what holds EGR back there?). Losses and configs in
# egr_ms.policy.objective, where they are documented. EGR's step_cost: measured by python -m egr_ms.bench train
_OBJ = "egr_ms.policy.objective"
register_method(Method("vanilla", f"{_OBJ}:vanilla_loss", "vanilla", order=0, study=True))
register_method(Method("moddrop", f"{_OBJ}:moddrop_loss", "ModDrop", ("--moddrop",), order=1, study=True,
                       help="ModDrop: replace each sensor's tokens by its mask token with probability p",
                       config=f"{_OBJ}:ModDropConfig"))
register_method(Method("egr", f"{_OBJ}:egr_loss", "EGR", ("--egr",), order=4, study=True, step_cost=2.8,
                       help="EGR: the flow loss plus the evidence-gated invariance and sufficiency terms",
                       config=f"{_OBJ}:EGRConfig"))
register_method(Method("augment", f"{_OBJ}:augment_loss", "augment", ("--augment",), order=2, study=True,
                       help="ablation: EGR's corruption as plain augmentation, no consistency losses",
                       config=f"{_OBJ}:AugmentConfig"))
register_method(Method("egr_uniform", None, "EGR uniform", ("--egr", "--egr.gating", "uniform"), order=3,
                       trains="egr", sets=(("gating", "uniform"),), study=True))
register_method(Method("egr_contact", None, "EGR contact gate", ("--egr", "--egr.gate", "contact"), order=4,
                       trains="egr", sets=(("gate", "contact"),), study=True))
# not a default run: the lambda sweep's 10x point (results/base/lambda_sweep), which halves EGR's Suite 1 Ratio on
# MAN; the study runs it on request (--methods egr_x10) beside the paper's lambdas, which stay the headline
register_method(Method("egr_x10", None, "EGR 10x lambdas", ("--egr", "--egr.lambda_inv", "2.0", "--egr.lambda_suff",
                                                            "1.0"), order=4, trains="egr",
                       sets=(("lambda_inv", 2.0), ("lambda_suff", 1.0))))
