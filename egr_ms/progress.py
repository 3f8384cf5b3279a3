"""Progress bars that a parent process can follow: one live line per run of the main job.

Every long loop of the package (collection, training, Suite 1, Suite 2) makes its bar with ``progress_bar``, a
tqdm. When the environment variable ``EGR_MS_PROGRESS`` names a file, the bar also writes its state there
(``{"desc", "n", "total"}``, atomically, at most once a second and at close), even when the bar itself is
silenced (``--quiet``). ``egr_ms.pipeline`` runs training and evaluation in subprocesses that log to files; it
gives each a progress file and ``follow`` draws one tqdm line per run from them, with the run's own ETA.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path

from tqdm import tqdm

from egr_ms.fileio import atomic_path

ENV_VAR = "EGR_MS_PROGRESS"
REPORT_EVERY_S = 1.0


def quiet() -> bool:
    """Whether bars are off for this process: ``TQDM_DISABLE`` set (``--quiet`` of the main job sets it, and its
    subprocesses inherit it). tqdm itself reads the variable once, when it is imported, so it is checked here at
    each bar."""
    return os.environ.get("TQDM_DISABLE", "").lower() in ("1", "true", "yes")


class ReportingBar(tqdm):
    """A tqdm that also writes its count to ``report_to`` (see the module docstring)."""

    def __init__(self, *args, report_to: str | os.PathLike, **kwargs):
        # tqdm keeps no count or description while disabled: hold our own
        self._report_path, self._reported_at, self._closed_report = Path(report_to), 0.0, False
        self._desc, self._total, self._count = kwargs.get("desc", ""), kwargs.get("total"), kwargs.get("initial", 0)
        super().__init__(*args, **kwargs)
        self._report(force=True)

    def update(self, n: float | None = 1):
        self._count += 1 if n is None else n
        self._report()
        return super().update(n)

    def close(self):
        if not self._closed_report:
            self._closed_report = True
            self._report(force=True)
        super().close()

    def _report(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._reported_at < REPORT_EVERY_S:
            return
        self._reported_at = now
        with atomic_path(self._report_path) as tmp:
            tmp.write_text(json.dumps({"desc": self._desc, "n": self._count, "total": self._total}))


def progress_bar(total: int | None = None, desc: str = "", unit: str = "it", disable: bool = False,
                 initial: int = 0) -> tqdm:
    """A tqdm (silent when ``quiet()``); a ``ReportingBar`` when ``EGR_MS_PROGRESS`` names a file."""
    disable = disable or quiet()
    path = os.environ.get(ENV_VAR)
    if path:
        return ReportingBar(total=total, desc=desc, unit=unit, disable=disable, initial=initial, report_to=path)
    return tqdm(total=total, desc=desc, unit=unit, disable=disable, initial=initial)


def read_progress(path: str | os.PathLike) -> dict | None:
    """The last state a ``ReportingBar`` wrote to ``path``; None before the first (or for a torn file)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def follow(files: dict[str, Path], running: Callable[[], bool], poll_s: float = 1.0) -> None:
    """Draw one tqdm line per name in ``files`` (name -> progress file) until ``running()`` is False.

    A line appears when its run writes its first state and follows it: a new bar in the run (say Suite 1, then
    Suite 2) restarts the line with that bar's description and total. When ``quiet()``: no lines, only waiting.
    """
    silent = quiet()
    bars: dict[str, tqdm] = {}
    seen: dict[str, tuple] = {}
    try:
        while True:
            alive = running()
            if not silent:
                for name, path in list(files.items()):  # runs add themselves as they start
                    state = read_progress(path)
                    if state is None:
                        continue
                    key = (state["desc"], state["total"])
                    if name not in bars:
                        bars[name] = tqdm(total=state["total"], desc=f"{name}: {state['desc']}", position=len(bars),
                                          leave=True, dynamic_ncols=True)
                    elif seen[name] != key:
                        bars[name].reset(total=state["total"])
                        bars[name].set_description(f"{name}: {state['desc']}")
                    seen[name] = key
                    bars[name].update(state["n"] - bars[name].n)
            if not alive:
                return
            time.sleep(poll_s)
    finally:
        for bar in bars.values():
            bar.close()
