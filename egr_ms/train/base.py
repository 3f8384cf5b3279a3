"""The pretrained base: one vanilla policy per profile that every method fine-tunes, as the paper fine-tunes pi0.5.

pi0.5's makers pay for its base once, and the paper's vanilla, ModDrop and EGR all start from those weights. Ours
is trained by ``python -m egr_ms.train --pretrain`` (the flow loss alone: the base knows nothing of EGR) on a
pretraining set disjoint from the fine-tuning demos and from the benchmark (``profiles.PretrainConfig``), and
fine-tuned by ``python -m egr_ms.train --init BASE`` (the default: the profile's base).

**Provenance** is what makes a base what it is: the profile's pretraining recipe and data, and the code that turns
them into weights (the environments and their assets, the experts, collection, the dataset, the policy and the
training loop; hashed from their syntax trees, so comments and docstrings do not count). A published base
(``egr_ms/bases/<profile>.pt``, its provenance beside it as ``<profile>.json``) is used only while its provenance
equals what this checkout would build; otherwise the pipeline rebuilds it, and ``--init`` refuses it naming what
differs. A base's **identity** is the hash of its weights: a fine-tuned checkpoint records it, and resuming
from another base is refused.
"""

from __future__ import annotations

import ast
import hashlib
import os
import subprocess
from dataclasses import asdict
from pathlib import Path

import torch

from egr_ms.train.checkpoint import CheckpointError, load_checkpoint

PACKAGE = Path(__file__).resolve().parents[1]
PUBLISHED = PACKAGE / "bases"  # committed bases, one per profile: <profile>.pt and <profile>.json

# The code a base's weights depend on, relative to the package: what renders and scripts the demonstrations and
# what trains on them. Evaluation, reports and the interop tools are left out (changing them changes no weight)
SOURCES = ("envs", "env_options.py", "demos/collect.py", "demos/dagger.py", "demos/trajectory.py", "demos/experts",
           "demos/dataset.py",
           "policy/config.py", "policy/model.py", "policy/normalize.py", "policy/objective.py", "policy/methods.py",
           "layout.py", "sensors.py", "evidence.py", "train/trainer.py")


def _canonical(node) -> str:
    """A syntax tree as text, stable across Python versions: fields that are empty or None are left out (3.12
    added ``type_params=[]`` to every def, 3.13's ``ast.dump`` omits empty fields)."""
    if isinstance(node, ast.AST):
        fields = [f"{f}={_canonical(v)}" for f in node._fields
                  if (v := getattr(node, f, None)) is not None and v != []]
        return f"{type(node).__name__}({','.join(fields)})"
    if isinstance(node, list):
        return f"[{','.join(_canonical(v) for v in node)}]"
    return repr(node)


def _code_of(source: str) -> str:
    """Python source without its comments and docstrings: what it computes, not how it is explained."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef) and body
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return _canonical(tree)


def source_hash(root: Path = PACKAGE, sources: tuple[str, ...] = SOURCES) -> str:
    """Hash of the code (and the assets) of ``sources`` under ``root``."""
    files = []
    for rel in sources:
        p = root / rel
        files += sorted(f for f in p.rglob("*") if f.is_file() and "__pycache__" not in f.parts) if p.is_dir() \
            else [p]
    h = hashlib.sha256()
    for f in files:
        h.update(f.relative_to(root).as_posix().encode() + b"\0")
        h.update(_code_of(f.read_text()).encode() if f.suffix == ".py" else f.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:16]


def weights_id(state_dict: dict) -> str:
    """The base's identity: a hash of its weights (names, shapes, values)."""
    h = hashlib.sha256()
    for k in sorted(state_dict):
        t = state_dict[k].detach().cpu().contiguous()
        h.update(f"{k}:{tuple(t.shape)}:{t.dtype}".encode())
        h.update(t.numpy().tobytes() if t.dtype != torch.bfloat16 else t.float().numpy().tobytes())
    return h.hexdigest()[:16]


def build_threads(profile) -> int:
    """Torch threads of ``profile``'s base build, one count for all of it (``PretrainConfig.threads``)."""
    from egr_ms.train.threads import all_threads

    return profile.pretrain.threads or all_threads()


def provenance(profile) -> dict:
    """What ``profile``'s base is made of in this checkout: its recipe, its data and the code that builds it."""
    from egr_ms.train.checkpoint import FORMAT

    p = profile.pretrain
    return dict(format=FORMAT, profile=profile.name,  # the tasks are in the sources (envs/tasks)
                data=dict(episodes=p.episodes, seed=p.seed, noise=asdict(p.noise)),
                recipe=recipe(p.train), sources=source_hash())


# TrainConfig fields that change no weight (how often to log and checkpoint, loader processes, the image cache)
# or that vanilla does not read (the other methods' settings; "egr": where they were kept before methods owned them)
NOT_RECIPE = ("num_workers", "log_every", "ckpt_every", "cache_images", "method_config", "egr")


def recipe(cfg) -> dict:
    """The fields of a base's TrainConfig that decide its weights, JSON-ready."""
    return {k: v for k, v in _jsonable(asdict(cfg)).items() if k not in NOT_RECIPE}


def _jsonable(obj):
    """Tuples as lists, so a recipe compares equal to its JSON round trip."""
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    return obj


# recorded for people, not compared: which checkout built it; and, for a base whose sources changed without a change
# of what they compute, the evidence that they compute the same (``attested``: results/base/README.md)
INFO_KEYS = ("commit", "attested")


def provenance_diff(recorded: dict, expected: dict, prefix: str = "") -> list[str]:
    """Where two provenances differ, one ``key: recorded -> expected`` line each (nested keys dotted)."""
    lines = []
    for k in sorted((recorded.keys() | expected.keys()) - set(INFO_KEYS)):
        a, b = recorded.get(k), expected.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            lines += provenance_diff(a, b, f"{prefix}{k}.")
        elif a != b:
            lines.append(f"{prefix}{k}: {a!r} -> {b!r}")
    return lines


def git_commit(root: Path = PACKAGE) -> str | None:
    """The checkout's commit (``+dirty`` with uncommitted changes), recorded for people; None outside git."""
    try:
        rev = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=root, capture_output=True, text=True,
                             timeout=10, check=True).stdout
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return (rev.strip() + ("+dirty" if (dirty or "").strip() else "")) if rev else None


def published_path(profile_name: str) -> Path:
    return PUBLISHED / f"{profile_name}.pt"


def check_provenance(path: str | os.PathLike, profile) -> dict:
    """Load the base at ``path`` and refuse it, naming every difference, unless its provenance is what this
    checkout would build for ``profile``. Returns the checkpoint."""
    ckpt = load_base(path)
    recorded = ckpt.get("provenance")
    if recorded is None:
        raise CheckpointError(f"{path} records no provenance (it was not built by `python -m egr_ms.train "
                              "--pretrain`): pass it with --init to fine-tune it anyway")
    diff = provenance_diff(recorded, provenance(profile))
    if diff:
        raise CheckpointError(f"the base {path} is not what this checkout builds for profile {profile.name!r} "
                              f"(recorded -> now): {'; '.join(diff)}. Rebuild it: python -m egr_ms.pipeline "
                              f"--profile {profile.name} --stages pretrain --force")
    return ckpt


def load_base(path: str | os.PathLike) -> dict:
    """A base checkpoint (any finished ``policy.pt``) with its identity; clear errors for what is not one."""
    ckpt = load_checkpoint(path)
    if "model" not in ckpt or "tokenizer" not in ckpt:
        raise CheckpointError(f"{path} holds no policy weights to start from")
    ckpt.setdefault("weights_id", weights_id(ckpt["model"]))
    return ckpt


def identity(ckpt: dict, path: str | os.PathLike) -> dict:
    """What a fine-tuned checkpoint records of its base."""
    return dict(weights=ckpt["weights_id"], path=str(path), steps=ckpt.get("step"),
                data_fingerprint=ckpt.get("data_fingerprint"), provenance=ckpt.get("provenance"))


def usable_base(profile, candidates: list[Path]) -> tuple[Path | None, list[str]]:
    """The first of ``candidates`` that exists with this checkout's provenance for ``profile``, and why each
    earlier one was passed over."""
    why = []
    for path in candidates:
        if not path.exists():
            continue
        try:
            check_provenance(path, profile)
        except CheckpointError as e:
            why.append(str(e))
            continue
        return path, why
    return None, why


def attested(ckpt: dict, profile, why: str) -> dict:
    """The provenance of the base ``ckpt`` attested as this checkout's: for a base whose recorded source hash is
    another checkout's while the code computes the same (``why``: the evidence, e.g. byte-identical demos or
    identical smoke weights before and after). It takes this checkout's hash and keeps the one it was built from
    under ``attested`` (a chain of earlier attestations under ``previous``); any other difference (recipe, data)
    is still refused."""
    recorded, expected = dict(ckpt.get("provenance") or {}), provenance(profile)
    if not recorded:
        raise CheckpointError("the base records no provenance to attest")
    other = [line for line in provenance_diff(recorded, expected) if not line.startswith("sources:")]
    if other:
        raise CheckpointError(f"only a source hash can be attested; the base also differs in: {'; '.join(other)}")
    if recorded["sources"] != expected["sources"]:
        earlier = recorded.get("attested")
        recorded["attested"] = dict(built_from_sources=recorded["sources"], why=why, commit=git_commit(),
                                    **({"previous": earlier} if earlier else {}))
        recorded["sources"] = expected["sources"]
    return recorded


def publish_base(path: str | os.PathLike, profile_name: str, dest: Path = PUBLISHED,
                 record: dict | None = None) -> Path:
    """Copy the base at ``path`` (weights, normalisers, tokenizer, provenance; no optimizer) to
    ``dest/<profile>.pt``, with its provenance readable as ``<profile>.json``; ``record`` replaces the recorded
    provenance (``attested``)."""
    import json

    from egr_ms.fileio import write_json
    from egr_ms.train.checkpoint import save_checkpoint

    ckpt = load_base(path)
    if record is not None:
        ckpt["provenance"] = record
    ckpt.pop("optimizer", None)
    ckpt.pop("format", None)
    out = save_checkpoint(dest / f"{profile_name}.pt", **ckpt)
    write_json(dest / f"{profile_name}.json", dict(weights=ckpt["weights_id"], steps=ckpt.get("step"),
                                                    data_fingerprint=ckpt.get("data_fingerprint"),
                                                    **json.loads(json.dumps(ckpt.get("provenance")))))
    return out


def data_differences(data: str | os.PathLike, pretrain) -> list[str]:
    """Why the demo folder ``data`` is not the pretraining set ``pretrain`` describes (empty: it is): every task
    of the benchmark, ``pretrain.episodes`` each from its seeds, with its action noise."""
    from egr_ms.demos import trajectory as tj
    from egr_ms.demos.benchmark import benchmark_seeds

    data, why = Path(data), []
    noise = asdict(pretrain.noise) if pretrain.noise.active else None
    for task in sorted(benchmark_seeds()):
        seeds = tj.list_episodes(data / task) if (data / task).is_dir() else []
        if len(seeds) != pretrain.episodes:
            why.append(f"{task}: {len(seeds)} episodes, the recipe has {pretrain.episodes}")
        if any(s not in pretrain.seeds for s in seeds):
            why.append(f"{task}: seeds outside {pretrain.seeds.start}..{pretrain.seeds.stop - 1}")
        had = {str(tj.read_meta(tj.episode_paths(data / task, s)[1])["episodes"][0].get("action_noise"))
               for s in seeds}
        if seeds and had != {str(noise)}:
            why.append(f"{task}: action noise {sorted(had)}, the recipe has {noise}")
    return why


def build_provenance(profile, cfg, data: str | os.PathLike) -> dict:
    """The provenance a base trained with ``cfg`` on ``data`` records: the profile's, with the run's own recipe,
    and its data marked custom (matching no profile) unless it is the profile's pretraining set."""
    prov = provenance(profile) | dict(recipe=recipe(cfg), commit=git_commit())
    why = data_differences(data, profile.pretrain)
    if why:
        prov["data"] = dict(custom=str(data), differences=why[:4])
    return prov
