"""The EGR training objective and its baselines (paper Sec. 3.3-3.4, appendix Tables 1-2 and D). Pure torch.

    w_inv[b,m]  = max(0, (tau_low - E[b,m]) / tau_low),  w_suff[b,m] = max(0, (E[b,m] - tau_high) / (1 - tau_high))
    L_inv  = sum_b G_b sum_m w_inv[b,m]  d(v(o_b), v(o_b with m corrupted))                  (paper Eq. 2)
    L_suff = sum_b G_b sum_m w_suff[b,m] d(v(o_b), v(o_b with every sensor but m corrupted))  (paper Eq. 3)
    L      = L_flow + lambda_inv L_inv + lambda_suff L_suff                                  (paper Eq. 4)

with v the velocity at the clean pass's own x_t and t, and C_m = ``corruption.training_erasure``. The global gate
G multiplies both regularisers (it "disables both regularization losses on search frames"), never L_flow.
Importance sampling (Eq. 5, appendix D): per sample draw m* ~ w[b] / W_b with W_b = sum_m w[b,m] and estimate
G_b W_b d(v(o_b), v(corrupted_b(m*))); when W_b = 0 the draw is uniform and the contribution is 0. Unbiased, and
one corrupted row per sample and regulariser instead of |M| (``tests/test_objective.py`` checks the expectation).

Choices where the paper is not explicit:
- Scale. The paper writes sums and a squared L2 norm; d is the mean squared difference over the chunk's valid
  steps and dims and the batch sum is a batch mean (over all B samples, gated-out ones counting 0), so L_inv
  and L_suff have the scale of L_flow, itself a mean squared error as in openpi, for the lambdas to act on.
- Stop-gradient. The paper does not say whether v(o_b) is detached; we detach it by default (``detach_clean``):
  the clean prediction is the one L_flow fits to the demonstration, and the consistency terms should move the
  corrupted predictions towards it, not pull it towards predictions from corrupted inputs (the usual
  teacher-student reading of consistency regularisation, e.g. UDA / FixMatch).
- ModDrop (the paper gives no rate): each (sample, sensor) is replaced by its mask token with p = 0.25, never
  all sensors of a sample at once (one is restored at random), so the marginal rate is p - p^M / M.
- Ablations: ``gating="uniform"`` sets every hinge weight to 1 (the global gate stays, see ``use_global_gate``),
  which removes the evidence's choice of sensor; ``method="augment"`` applies C_m to each (sample, sensor) with
  probability ``augment_p`` as plain augmentation of the flow loss, without consistency terms; ``gate="contact"``
  (ours) opens the global gate also while the pad touches a task object, so that a touch slide, where phi_task is
  high only on the feature, trains the invariance to its useless cameras.

Each method's loss is its own function (``vanilla_loss``, ``moddrop_loss``, ``augment_loss``, ``egr_loss``) over
the shared clean pass ``flow_pass``; ``method_loss`` adds a loss's terms up, and ``egr_ms.policy.methods`` registers the
losses by name (``methods.training_loss`` dispatches).

Efficiency, none of which changes the value of the loss (tests compare against the unskipped computation):
the clean pass's velocity is both L_flow's prediction and the consistency target; rows whose weight (gate
included) is zero run no corrupted pass; L_inv's and L_suff's corrupted rows are stacked on the batch dimension
and run as one pass (one backbone and one action-expert call instead of two: fewer, larger matrix products); a
corrupted pass re-encodes only the sensors it corrupts and reuses the clean sensor tokens of the others (the
backbone over the prefix re-runs, see ``policy``); corruption is drawn for the whole batch before rows are
chosen, so skipping rows changes no random draw.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import torch

from egr_ms.choices import param
from egr_ms.policy.corruption import TRAINING_OPERATOR, corrupt_sensors, get_operator
from egr_ms.policy.model import FlowPolicy, flow_target, images_to_float, interpolate, masked_mse, randn, sample_time

ESTIMATORS = ("is", "full")
GATINGS = ("evidence", "uniform")
GATES = ("evidence", "contact")


@dataclass(frozen=True)
class ModDropConfig:
    p: float = param(0.25, "per-(sample, sensor) probability of the mask token (the paper gives none: our choice)")

    def __post_init__(self):
        if not 0.0 <= self.p < 1.0:
            raise ValueError(f"ModDrop p must be in [0, 1), got {self.p}")


@dataclass(frozen=True)
class AugmentConfig:
    p: float = param(0.25, "per-(sample, sensor) probability of the corruption (our choice, = ModDrop's p)")
    operator: str = param(TRAINING_OPERATOR, "the corruption: a registered operator or module:function (EGR's C_m)")

    def __post_init__(self):
        if not 0.0 <= self.p < 1.0:
            raise ValueError(f"augment p must be in [0, 1), got {self.p}")
        get_operator(self.operator)


@dataclass(frozen=True)
class EGRConfig:
    # --- EGR (appendix Table 1) ---
    tau_low: float = param(0.2, "knee of the evidence below which w_inv is active")
    tau_high: float = param(0.5, "knee of the evidence above which w_suff is active")
    lambda_inv: float = param(0.2, "weight of L_inv")
    lambda_suff: float = param(0.1, "weight of L_suff (lambda_solo in the released code)")
    # the training corruption C_m (appendix Table 2: noise-filled rectangles), a registered operator or
    # module:function; the evaluation corrupts with another (Table 3), as the paper does
    operator: str = param(TRAINING_OPERATOR, "the training corruption C_m: a registered operator or module:function")
    # --- how the terms are computed ---
    estimator: str = param("is", "importance-sampled, one sensor per sample and term (Eq. 5), or the full sum over "
                           "sensors (Eqs. 2-3)", ESTIMATORS)
    detach_clean: bool = param(True, "stop-gradient on the clean velocity in L_inv / L_suff (the paper is silent)")
    # --- ablations ---
    gating: str = param("evidence", "ablation: 'uniform' weights every sensor 1 (does the evidence matter?)", GATINGS)
    use_global_gate: bool = param(True, "multiply the regularisers by the global gate G (Sec. 3.2)")
    # "contact" (ablation, ours): G is also open while the pad touches a task object. Why: on a touch slide
    # phi_task is high only on the feature, so G is shut on most of the slide's frames and the invariance to the
    # useless cameras is never trained there
    gate: str = param("evidence", "ablation: 'contact' also opens G while the pad touches a task object", GATES)

    def __post_init__(self):
        if not 0.0 < self.tau_low < self.tau_high < 1.0:
            raise ValueError(f"need 0 < tau_low < tau_high < 1, got tau_low={self.tau_low}, tau_high={self.tau_high}")
        if self.lambda_inv < 0 or self.lambda_suff < 0:
            raise ValueError(f"lambdas must be >= 0, got lambda_inv={self.lambda_inv}, lambda_suff={self.lambda_suff}")
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"unknown estimator {self.estimator!r}; choose from {', '.join(ESTIMATORS)}")
        if self.gating not in GATINGS:
            raise ValueError(f"unknown gating {self.gating!r}; choose from {', '.join(GATINGS)}")
        if self.gate not in GATES:
            raise ValueError(f"unknown gate {self.gate!r}; choose from {', '.join(GATES)}")
        get_operator(self.operator)


# --- pure pieces -------------------------------------------------------------------------------------------


def hinge_weights(E: torch.Tensor, tau_low: float = 0.2, tau_high: float = 0.5) -> tuple[torch.Tensor, torch.Tensor]:
    """Paper Eq. 1: (w_inv, w_suff), each the shape of E.

    >>> w_inv, w_suff = hinge_weights(torch.tensor([0.0, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0]))
    >>> w_inv.tolist(), w_suff.tolist()
    ([1.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 1.0])
    """
    w_inv = ((tau_low - E) / tau_low).clamp_min(0.0)
    w_suff = ((E - tau_high) / (1.0 - tau_high)).clamp_min(0.0)
    return w_inv, w_suff


def regulariser_weights(evidence: torch.Tensor, gate: torch.Tensor,
                        cfg: EGRConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-(sample, sensor) weights (B, M) of L_inv and L_suff: hinge weights (or 1 for ``gating="uniform"``)
    times the global gate G (B,)."""
    if cfg.gating == "evidence":
        w_inv, w_suff = hinge_weights(evidence, cfg.tau_low, cfg.tau_high)
    else:
        w_inv = w_suff = torch.ones_like(evidence)
    g = gate.to(evidence.dtype)[:, None] if cfg.use_global_gate else 1.0
    return w_inv * g, w_suff * g


def sample_sensor(w: torch.Tensor, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """One sensor per sample, m* ~ w[b] / W_b (uniform where W_b = 0). w: (B, M) >= 0; returns m* (B,), W (B,)."""
    if (w < 0).any():
        raise ValueError("sensor weights must be >= 0")
    W = w.sum(1)
    probs = torch.where(W[:, None] > 0, w, torch.ones_like(w))  # multinomial normalises each row
    if generator is not None:  # draw where the generator lives
        probs = probs.to(generator.device)
    return torch.multinomial(probs, 1, generator=generator).squeeze(1).to(w.device), W


# (rows (K,), sensors (K,)) -> loss (K,) of sensor sensors[k] on sample rows[k]
PairLoss = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
# (rows (K,), sensors (K,), coefficients (K,)): the (sample, sensor) pairs an estimate evaluates, and their weights
Pairs = tuple[torch.Tensor, torch.Tensor, torch.Tensor]


def sampled_pairs(w: torch.Tensor, generator: torch.Generator | None = None, skip_zero: bool = True) -> Pairs:
    """The IS estimate's pairs (b, m*_b), m*_b ~ w[b] / W_b, with coefficients W_b.

    skip_zero: keep only rows with W_b > 0 (the others contribute 0 either way); the draw is made for every row
    first, so skipping changes no random draw.
    """
    idx, W = sample_sensor(w, generator)
    rows = (W > 0).nonzero().squeeze(1) if skip_zero else torch.arange(w.shape[0], device=w.device)
    return rows, idx[rows], W[rows]


def all_pairs(w: torch.Tensor, skip_zero: bool = True) -> Pairs:
    """The exact sum's pairs: every (b, m) (with w > 0 if skip_zero), with coefficients w[b, m]."""
    rows, sensors = (w > 0 if skip_zero else torch.ones_like(w, dtype=torch.bool)).nonzero(as_tuple=True)
    return rows, sensors, w[rows, sensors]


def pair_sum(b: int, rows: torch.Tensor, coef: torch.Tensor, losses: torch.Tensor) -> torch.Tensor:
    """Per-sample sum (b,) of coef[k] * losses[k] over the pairs k of each sample rows[k] (zeros for no pair)."""
    out = torch.zeros(b, dtype=coef.dtype, device=coef.device)
    if rows.numel() == 0:
        return out
    return out.index_add(0, rows, coef * losses)


def importance_sampled(w: torch.Tensor, pair_loss: PairLoss, generator: torch.Generator | None = None,
                       skip_zero: bool = True) -> torch.Tensor:
    """Per-sample IS estimate (B,) of sum_m w[b,m] loss[b,m], from one pair_loss call on (b, m*_b) pairs.

    skip_zero: evaluate only rows with W_b > 0 (the others contribute 0 either way).
    """
    rows, sensors, coef = sampled_pairs(w, generator, skip_zero)
    return pair_sum(w.shape[0], rows, coef, pair_loss(rows, sensors) if rows.numel() else coef)  # no empty call


def full_sum(w: torch.Tensor, pair_loss: PairLoss, skip_zero: bool = True) -> torch.Tensor:
    """Per-sample exact sum (B,) of w[b,m] loss[b,m], from one pair_loss call on every (b, m) with w > 0."""
    rows, sensors, coef = all_pairs(w, skip_zero)
    return pair_sum(w.shape[0], rows, coef, pair_loss(rows, sensors) if rows.numel() else coef)  # no empty call


def sample_sensor_subset(b: int, m: int, p: float, generator: torch.Generator | None = None,
                         device=None) -> torch.Tensor:
    """(b, m) bool, each True with probability p, never a whole row: one sensor of a full row is restored."""
    gdev = generator.device if generator is not None else device
    pick = torch.rand(b, m, generator=generator, device=gdev) < p
    keep = torch.randint(m, (b,), generator=generator, device=gdev)  # drawn always: a fixed number of draws
    full = pick.all(1)
    pick[full, keep[full]] = False
    return pick.to(device)


# --- with the policy ---------------------------------------------------------------------------------------


def corrupted_velocity(policy: FlowPolicy, batch: Mapping, tokens: Mapping[str, torch.Tensor],
                       corrupted: Mapping[str, torch.Tensor], pattern: torch.Tensor, rows: torch.Tensor,
                       x_t: torch.Tensor, t: torch.Tensor, reencode_all: bool = False,
                       clean: Mapping[str, torch.Tensor] | None = None,
                       source: torch.Tensor | None = None) -> torch.Tensor:
    """Velocity (K, H, A) of samples ``rows`` (K,) with sensor i replaced by ``corrupted[i]`` where pattern[k, i].

    tokens: the clean pass's sensor tokens {sensor: (B, N_m, D)}; corrupted: {sensor: (B', 3, H, W)}, corrupted
    images of which row k takes ``corrupted[s][source[k]]`` (source defaults to rows: B' = B, the whole batch's
    corrupted images); x_t, t: the clean pass's (B, H, A) and (B,). Only the corrupted sensors of each row are
    re-encoded; ``reencode_all`` (with the clean float images ``clean``) re-encodes everything instead, the
    reference the tests compare against.
    """
    source = rows if source is None else source
    new = {}
    for i, s in enumerate(policy.cfg.sensors):
        hit = pattern[:, i]  # (K,)
        if reencode_all:
            imgs = torch.where(hit[:, None, None, None], corrupted[s][source], clean[s][rows])
            new[s] = policy.embed_sensors({s: imgs})[s]
            continue
        sel = hit.nonzero().squeeze(1)
        new[s] = tokens[s][rows]
        if sel.numel():
            new[s] = new[s].index_copy(0, sel, policy.embed_sensors({s: corrupted[s][source[sel]]})[s])
    image_mask = batch.get("image_mask")  # corrupted sensors keep image_mask True (Table 1, set_mask False)
    prefix = policy.embed_prefix(new, None if image_mask is None else image_mask[rows], batch["lang_tokens"][rows],
                                 batch["lang_mask"][rows], batch["state"][rows])
    return policy.velocity(prefix, x_t[rows], t[rows])


def extra_flow_loss(policy: FlowPolicy, prefix, actions: torch.Tensor, amask: torch.Tensor, k: int,
                    g: torch.Generator | None) -> torch.Tensor:
    """The flow loss of ``k`` more (noise, time) draws per sample, against the samples' one prefix."""
    b, dev = actions.shape[0], actions.device
    rows = torch.arange(b, device=dev).repeat(k)
    a = actions[rows]
    noise, t = randn(a.shape, g, dev), sample_time(a.shape[0], g, dev)
    v = policy.velocity(prefix.select(rows), interpolate(a, noise, t), t)
    return masked_mse(v, flow_target(a, noise), amask[rows])


@dataclass
class FlowPass:
    """The clean pass of a training step: L_flow's prediction, which every method's extra terms start from."""

    images: dict[str, torch.Tensor]  # {sensor: float (B, 3, H, W)}, the views encoded (a method may corrupt them)
    tokens: dict[str, torch.Tensor]  # {sensor: (B, N_m, D)} their sensor tokens (before any dropping)
    prefix: object  # policy.embed_prefix's output, reused by extra flow draws
    noise: torch.Tensor  # (B, H, A)
    t: torch.Tensor  # (B,) flow time
    x_t: torch.Tensor  # (B, H, A) the noisy actions
    v: torch.Tensor  # (B, H, A) the predicted velocity
    l_flow: torch.Tensor  # () the flow-matching loss of v


@dataclass
class MethodLoss:
    """What a method's loss returns: its clean pass, the weighted extra terms added to L_flow in order, and metrics
    (e.g. L_inv) that override ``method_loss``'s defaults."""

    flow: FlowPass
    terms: list[torch.Tensor] = field(default_factory=list)  # each a () tensor, already weighted (lambda * L)
    metrics: dict[str, float] = field(default_factory=dict)


def flow_pass(policy: FlowPolicy, batch: Mapping, g: torch.Generator,
              corrupt_images: Callable[[dict[str, torch.Tensor]], dict[str, torch.Tensor]] | None = None,
              drop_tokens: Callable[[dict[str, torch.Tensor]], dict[str, torch.Tensor]] | None = None) -> FlowPass:
    """The flow-matching pass on a batch: draw noise and time (in that order, from ``g``), then optionally corrupt
    the float images (``corrupt_images``) before encoding and replace sensor tokens (``drop_tokens``) before the
    prefix. The hooks run after the noise and time draws, so the methods share those draws for a seed."""
    actions, amask = batch["actions"], batch["action_mask"]
    b, dev = actions.shape[0], actions.device
    noise = randn(actions.shape, g, dev)
    t = sample_time(b, g, dev)
    x_t = interpolate(actions, noise, t)
    images = images_to_float(batch["images"])
    if corrupt_images is not None:
        images = corrupt_images(images)
    tokens = policy.embed_sensors(images)
    prefix_tokens = tokens if drop_tokens is None else drop_tokens(tokens)
    prefix = policy.embed_prefix(prefix_tokens, batch.get("image_mask"), batch["lang_tokens"], batch["lang_mask"],
                                 batch["state"])
    v = policy.velocity(prefix, x_t, t)
    return FlowPass(images, tokens, prefix, noise, t, x_t, v, masked_mse(v, flow_target(actions, noise), amask))


# --- the built-in methods' losses (registered in egr_ms.policy.methods) ---------------------------------------------


def vanilla_loss(policy: FlowPolicy, batch: Mapping, cfg: None, g: torch.Generator, **_) -> MethodLoss:
    """The flow-matching loss alone (vanilla has no settings: ``cfg`` is None)."""
    return MethodLoss(flow_pass(policy, batch, g))


def augment_loss(policy: FlowPolicy, batch: Mapping, cfg: AugmentConfig, g: torch.Generator, **_) -> MethodLoss:
    """The flow loss on inputs where each (sample, sensor) is corrupted by ``cfg.operator`` with probability
    ``cfg.p``."""
    sensors, operator = policy.cfg.sensors, get_operator(cfg.operator)

    def corrupt(images: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        b, dev = batch["actions"].shape[0], batch["actions"].device
        pick = sample_sensor_subset(b, len(sensors), cfg.p, g, dev)
        return corrupt_sensors(images, pick, sensors, operator, g)

    return MethodLoss(flow_pass(policy, batch, g, corrupt_images=corrupt))


def moddrop_loss(policy: FlowPolicy, batch: Mapping, cfg: ModDropConfig, g: torch.Generator, **_) -> MethodLoss:
    """The flow loss with each (sample, sensor)'s tokens replaced by its mask token with probability ``cfg.p``."""
    def drop(tokens: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        b, dev = batch["actions"].shape[0], batch["actions"].device
        return policy.drop_sensor_tokens(tokens, sample_sensor_subset(b, len(policy.cfg.sensors), cfg.p, g, dev))

    return MethodLoss(flow_pass(policy, batch, g, drop_tokens=drop))


def egr_loss(policy: FlowPolicy, batch: Mapping, cfg: EGRConfig, g: torch.Generator, *, skip_zero: bool = True,
             reencode_all: bool = False) -> MethodLoss:
    """L_flow + lambda_inv L_inv + lambda_suff L_suff (module docstring); ``skip_zero`` and ``reencode_all`` as in
    ``method_loss``."""
    sensors, amask = policy.cfg.sensors, batch["action_mask"]
    if batch["evidence"].shape[1] != len(sensors):
        raise ValueError(f"evidence has {batch['evidence'].shape[1]} columns for sensors {sensors}")
    f = flow_pass(policy, batch, g)
    b, dev, operator = amask.shape[0], amask.device, get_operator(cfg.operator)
    target = f.v.detach() if cfg.detach_clean else f.v
    gate = batch["gate"]
    if cfg.gate == "contact":
        if "pad_on_task" not in batch:
            raise ValueError("EGR with gate='contact' needs the batch's pad_on_task (B,) bool (demos.dataset)")
        gate = gate | batch["pad_on_task"]
    w_inv, w_suff = regulariser_weights(batch["evidence"], gate, cfg)
    terms = {"inv": (w_inv, cfg.lambda_inv), "suff": (w_suff, cfg.lambda_suff)}
    pairs, corrupted = {}, []
    for name, (w, _) in terms.items():  # draws in a fixed order: inv's C_m and m*, then suff's
        corrupted.append({s: operator(f.images[s], g) for s in sensors})  # one draw per (sample, sensor)
        pairs[name] = sampled_pairs(w, g, skip_zero) if cfg.estimator == "is" else all_pairs(w, skip_zero)
    metrics = {"corrupted_passes": 0, "corrupted_rows": 0}  # the same columns every step (metrics.csv)
    # One corrupted pass for both terms: their rows stacked, each taking its own term's corrupted images.
    rows = torch.cat([p[0] for p in pairs.values()])
    losses = torch.zeros(0, dtype=f.v.dtype, device=dev)
    if rows.numel():
        patterns = []
        for name, (_, m, _) in pairs.items():
            hit = torch.nn.functional.one_hot(m, len(sensors)).bool()  # (K, M): corrupt m only (inv) ...
            patterns.append(~hit if name == "suff" else hit)  # ... or every sensor but m (suff)
        source = torch.cat([pairs["inv"][0], pairs["suff"][0] + b])
        stacked = {s: torch.cat([c[s] for c in corrupted]) for s in sensors}
        v = corrupted_velocity(policy, batch, f.tokens, stacked, torch.cat(patterns), rows, f.x_t, f.t, reencode_all,
                               f.images, source)
        losses = masked_mse(v, target[rows], amask[rows], per_sample=True)
        metrics["corrupted_passes"], metrics["corrupted_rows"] = 1, rows.numel()
    split = losses.split([p[0].numel() for p in pairs.values()])
    weighted = []
    for (name, (w, lam)), (r, _, coef), part in zip(terms.items(), pairs.values(), split, strict=True):
        term = pair_sum(b, r, coef, part).mean()
        weighted.append(lam * term)
        metrics[f"L_{name}"] = term.item()
        metrics[f"{name}_active"] = (w > 0).float().mean().item()
    metrics["gate_frac"] = gate.float().mean().item()
    return MethodLoss(f, weighted, metrics)


def method_loss(policy: FlowPolicy, batch: Mapping, loss_fn: Callable, cfg=None,
                generator: torch.Generator | None = None, *, skip_zero: bool = True,
                reencode_all: bool = False, flow_samples: int = 1) -> tuple[torch.Tensor, dict[str, float]]:
    """Loss of one collated batch for a method's ``loss_fn`` (``methods.LossFn``); returns (loss, metrics).
    ``methods.training_loss`` is the same by method name.

    batch: images {sensor: uint8 (B, H, W, 3)}, state (B, S), lang_tokens (B, L) long, lang_mask (B, L) bool,
    actions (B, H, A) and state already normalised, action_mask (B, H) bool, evidence (B, M) in sensor order,
    gate (B,) bool; optional image_mask (B, M) bool. metrics: loss, L_flow and the loss's own; EGR's: L_inv,
    L_suff, inv_active / suff_active (fraction of (sample, sensor) pairs with a nonzero gated weight), gate_frac,
    corrupted_passes (velocity calls on corrupted inputs: at most one, both terms' rows stacked in it; "full"
    batches all of a term's active (sample, sensor) pairs into it, the compute of the paper's |M| passes) and
    corrupted_rows (samples in that call).

    ``flow_samples`` K > 1 averages L_flow over K (noise, time) draws per sample against the one prefix (the
    consistency terms use the first draw). The extra draws come after every other draw, so K = 1 is unchanged.
    """
    if generator is None:  # the corruption operators need an explicit generator: seed one from the global RNG
        generator = torch.Generator().manual_seed(int(torch.randint(2**62, ()).item()))
    out = loss_fn(policy, batch, cfg, generator, skip_zero=skip_zero, reencode_all=reencode_all)
    f = out.flow
    metrics = {"L_flow": f.l_flow.item(), **out.metrics}
    loss = f.l_flow
    for term in out.terms:
        loss = loss + term
    if flow_samples > 1:
        extra = extra_flow_loss(policy, f.prefix, batch["actions"], batch["action_mask"], flow_samples - 1, generator)
        l_all = (f.l_flow + (flow_samples - 1) * extra) / flow_samples  # every draw masks the same steps
        loss = loss - f.l_flow + l_all
        metrics["L_flow"] = l_all.item()
    metrics["loss"] = loss.item()
    return loss, metrics
