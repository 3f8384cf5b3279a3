"""How many torch threads a training run takes, so that runs sharing a machine never oversubscribe its cores.

Two runs side by side that each take every core's threads ran 15x slower per step (OpenMP threads fighting over
the cores). The default therefore counts the cores this process may use (``os.sched_getaffinity``), shares them
between the training processes on this machine (at least ``LOCAL_WORLD_SIZE``, the DDP ranks under torchrun, and
at least the egr_ms training processes running now) and takes no more than the others have left free, at least
1. Runs find each other in a per-machine registry: one small file per process under
``tempfile.gettempdir()/egr_ms_threads/`` holding its thread count, removed at the end of the run; the entry of a
process that is gone (killed, crashed) is ignored. A run on the default re-reads the registry every few seconds
(``ThreadClaim.rebalance``): one that started alone with every core gives threads back when another run starts
(on 2 cores, a 2-thread run beside a 1-thread one measured 0.68 s/step against 0.24 s at 1 + 1), and takes them
again when it ends. ``OMP_NUM_THREADS``, when set, caps the default (``egr_ms.pipeline`` sets it to 1 per run;
torchrun sets 1 per rank unless it is set). ``--threads N`` is taken as given and never rebalanced.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import torch

from egr_ms.choices import env_number

REGISTRY = Path(tempfile.gettempdir()) / "egr_ms_threads"


def default_threads(cores: int, local_world: int = 1, claims: Mapping[int, int] | None = None,
                    alive: Callable[[int], bool] = lambda pid: True, cap: int | None = None) -> int:
    """Threads for one process of ``local_world`` on a machine where it may use ``cores`` cores, while other
    processes hold ``claims`` (pid -> threads; those whose pid is not ``alive`` are ignored): an equal share of
    the cores between it and the live claimants (or its ``local_world``, if more), no more than is free, no more
    than ``cap``, at least 1.

    >>> default_threads(16, 2)
    8
    >>> default_threads(16, claims={101: 1})  # a run that had every core, beside a newcomer: half (it gives back)
    8
    >>> default_threads(2, claims={101: 2, 102: 1}, alive=lambda pid: pid == 102)  # 101 is gone
    1
    >>> default_threads(2, claims={101: 2})  # nothing free: one thread rather than none
    1
    """
    if cores < 1 or local_world < 1:
        raise ValueError(f"need cores >= 1 and local_world >= 1, got cores={cores}, local_world={local_world}")
    live = [n for pid, n in (claims or {}).items() if alive(pid)]
    n = min(cores // max(local_world, 1 + len(live)), cores - sum(live))
    if cap is not None:
        n = min(n, cap)
    return max(1, n)


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity, which a container or ``taskset`` narrows)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def all_threads() -> int:
    """Every core this process may use, capped by ``OMP_NUM_THREADS`` when set: a thread count fixed for a whole
    run (a base's build, ``PretrainConfig.threads``), where the default share would rebalance as other runs come
    and go, and with it the rounding of every sum the threads split."""
    cap = _env_int("OMP_NUM_THREADS")
    return min(usable_cores(), cap) if cap else usable_cores()


def _env_int(name: str) -> int | None:
    n = env_number(name, int)
    if n is None:
        return None
    if n < 1:
        raise ValueError(f"{name} must be >= 1, got {n}")
    return n


def _start_time(pid: int) -> str | None:
    """The process's start time (Linux ``/proc``), so a reused pid is not taken for the run that held it."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]  # field 22; the name in parentheses may hold spaces


def _alive(pid: int, start: str | None) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return start is None or _start_time(pid) in (None, start)


def read_claims(registry: Path | None = None) -> dict[int, tuple[int, str | None]]:
    """{pid: (threads, start time)} of every entry in the registry (default ``REGISTRY``), live or not;
    unreadable entries are skipped."""
    registry, out = registry or REGISTRY, {}
    if not registry.is_dir():
        return out
    for path in registry.glob("*.json"):
        try:
            d = json.loads(path.read_text())
            out[int(path.stem)] = (int(d["threads"]), d.get("start"))
        except (OSError, ValueError, KeyError, TypeError):
            continue  # being written or removed right now, or not ours
    return out


def choose_threads(requested: int | None = None, registry: Path | None = None) -> tuple[int, str]:
    """(threads, why): ``requested`` if given (``--threads``), else ``default_threads`` on this machine now."""
    registry = registry or REGISTRY
    if requested is not None:
        if requested < 1:
            raise ValueError(f"--threads must be >= 1, got {requested}")
        return requested, "--threads"
    cores, world, cap = usable_cores(), _env_int("LOCAL_WORLD_SIZE") or 1, _env_int("OMP_NUM_THREADS")
    claims = {pid: c for pid, c in read_claims(registry).items() if pid != os.getpid()}
    live = {pid for pid, (_, start) in claims.items() if _alive(pid, start)}
    n = default_threads(cores, world, {pid: c[0] for pid, c in claims.items()}, alive=live.__contains__, cap=cap)
    held = sum(claims[pid][0] for pid in live)
    why = (f"default: {cores} cores / {world} local rank{'s' if world > 1 else ''}, {held} held by {len(live)} "
           f"other run{'s' if len(live) != 1 else ''}" + (f", OMP_NUM_THREADS={cap}" if cap else ""))
    for pid in claims.keys() - live:  # tidy the entries of runs that died without removing theirs
        (registry / f"{pid}.json").unlink(missing_ok=True)
    return n, why


@contextlib.contextmanager
def _locked(registry: Path) -> Iterator[None]:
    """Registry-wide lock, so that two runs starting together do not both see the same cores free."""
    registry.mkdir(parents=True, exist_ok=True)
    with open(registry / ".lock", "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


@dataclass
class ThreadClaim:
    """This process's torch threads and its registry entry (``None`` where the registry could not be written)."""

    threads: int
    why: str
    requested: int | None
    registry: Path
    entry: Path | None
    every_s: float = 5.0  # how often ``rebalance`` re-reads the registry
    _next: float = 0.0

    def _write(self) -> None:
        assert self.entry is not None
        tmp = self.entry.with_suffix(".tmp")  # not *.json until complete: readers never see half an entry
        tmp.write_text(json.dumps({"threads": self.threads, "start": _start_time(os.getpid())}))
        os.replace(tmp, self.entry)

    def rebalance(self, force: bool = False) -> bool:
        """On the default, at most every ``every_s`` (any time with ``force``): take this process's share again
        (fewer threads when other runs started, more when they ended) and set torch to it. True when the thread
        count changed."""
        now = time.monotonic()
        if self.requested is not None or self.entry is None or (now < self._next and not force):
            return False
        self._next = now + self.every_s
        try:
            with _locked(self.registry):
                n, why = choose_threads(None, self.registry)
                changed = n != self.threads
                self.threads, self.why = n, why
                if changed:
                    self._write()
        except OSError:  # the registry went away: keep what we have
            return False
        if changed:
            torch.set_num_threads(n)
        return changed


@contextlib.contextmanager
def claim_threads(requested: int | None = None, registry: Path | None = None) -> Iterator[ThreadClaim]:
    """Choose this run's threads (``choose_threads``), set torch to them and hold them in the registry until the
    block ends; torch's previous setting is restored then."""
    pid, before, registry = os.getpid(), torch.get_num_threads(), registry or REGISTRY
    try:
        with _locked(registry):
            n, why = choose_threads(requested, registry)
            claim = ThreadClaim(n, why, requested, registry, registry / f"{pid}.json")
            claim._write()
    except OSError as e:  # a registry we cannot write (another user's /tmp folder): run, but unseen by others
        n, why = choose_threads(requested, Path(os.devnull))
        claim = ThreadClaim(n, f"{why}; not registered: {e}", requested, registry, None)
    claim._next = time.monotonic() + claim.every_s
    torch.set_num_threads(claim.threads)
    try:
        yield claim
    finally:
        torch.set_num_threads(before)
        if claim.entry is not None and os.getpid() == pid:  # a forked child (a loader worker) leaves it alone
            claim.entry.unlink(missing_ok=True)


def one_thread_worker(worker_id: int) -> None:
    """DataLoader ``worker_init_fn``: one torch thread per worker (decoding and collation need no more), so the
    workers do not oversubscribe the cores the run claimed."""
    torch.set_num_threads(1)
