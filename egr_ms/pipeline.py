"""The main job: run the pipeline's stages in order, resumably, and summarise them.

Usage:
    python -m egr_ms.pipeline [--profile quick|smoke|paper] [--out runs/<profile>] [--force] [--stages a,b]
                              [--results results/<profile>] [--quiet] [--train-seed K] [--methods a,b]
                              [--with-published]

Seeds as shards: ``--train-seed K`` trains and evaluates every run (``--methods``: a subset of the study's methods)
with training seed K (initialisation, batch and noise draws; the same demos and benchmark) in
``train/<method>_seed<K>``, ``eval/...`` and ``probe/...`` (K = 0: ``<method>``), reports it in ``report/seed<K>``
and publishes its small files beside the other seeds'. Shards run one after another in one folder, side by side
as jobs of ``python -m egr_ms.launch`` (SLURM, or submitit's local executor) in one shared folder, or on machines of
their own that each publish into one results folder (publishing merges; ``--stages report --with-published`` then
reports every published seed with the run folder's own).

Stages, in order:
- ``sensors``: the contact sheet of every sensor (``sensors.png``);
- ``evidence``: one evidence strip per benchmark task (``evidence/<task>.png``);
- ``bench_env``: the env step-rate benchmark against ManiSkill's stock two-Panda env (``bench_env.json``);
- ``bench_tasks``: steps/s of every task with all sensors (``bench_tasks.json``);
- ``demos_train``: the profile's training demonstrations (``demos/train/``, summary ``demos_train.json``);
- ``benchmark``: evaluation demonstrations (``demos/eval/``) curated into a benchmark (``benchmark/``), with the
  filter funnel (``funnel.md``); the package ships the same benchmark (``egr_ms/benchmark/``);
- ``pretrain``: the base every method fine-tunes (``base.json`` names it): the published one
  (``egr_ms/bases/<profile>.pt``) when its provenance is this checkout's, else built here from its own demos
  (``demos/pretrain/``, ``base/policy.pt``; ``egr_ms.train.base``). It always checks, and rebuilds a stale base;
- ``train``: vanilla, ModDrop, EGR and the two ablations fine-tuned from the base (``train/<method>/policy.pt``,
  ``metrics.csv``);
- ``eval``: Suite 1 and Suite 2 of each (``eval/<method>/suite1.jsonl``, ``suite2.jsonl``), and of the base
  itself (``eval/base/``, method ``base``, once for every seed);
- ``probe``: Suite 1 of each method under Gaussian blur, a corruption none trains with (``probe/<method>/``);
- ``bench_train``: training-step and inference-time ratios of the methods (``bench_train.json``);
- ``report``: the paper's tables and bar charts over all methods (``report/report.md``, ``.tex``, PNGs), the
  headline beside the paper's numbers with a verdict on each claim (``report/study.md``), and the training curves
  of every method (``report/training_curves.png``: L_flow, L_inv, L_suff and lr against the step);
- ``publish``: merges the run's small files (tables, records, logs of numbers, plots; no demos, checkpoints or
  snapshots) into ``results/<profile>/`` (``--results``), the folder the repository commits: it adds and updates,
  never deletes another shard's runs, and refuses a run published before with other content unless ``--force``
  (``egr_ms.publish``; ``published.json`` lists every run with its profile and commit). It always runs.
``train``, ``eval`` and ``probe`` work per run; those of them that are due run as one queue of
``profile.parallel_runs`` processes, each run's evaluation as soon as its own training ends (the cheap trainings'
evaluations fill the core EGR's longer training leaves free; ``stages.json`` times them together, as
``train+eval+probe``).
A stage whose outputs exist is skipped unless ``--force``; outputs are written atomically. Progress: a line as
each stage starts and ends, and a live tqdm line per stage loop or training / evaluation run (their subprocesses
report through ``egr_ms.progress``); ``--quiet`` keeps only the start and end lines.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path

from egr_ms.choices import check_choice
from egr_ms.fileio import file_lock, write_json
from egr_ms.policy.methods import step_cost
from egr_ms.profiles import RUNNABLE_METHODS, STUDY_METHODS, Profile, get_profile
from egr_ms.publish import PROGRESS_FILE, RUN_FOLDERS, PublishConflict, publish


def stage_sensors(out: Path, profile: Profile) -> Path:
    from egr_ms.envs.contact_sheet import make_contact_sheet

    return Path(make_contact_sheet(str(out / "sensors.png")))


def stage_evidence(out: Path, profile: Profile) -> Path:
    from egr_ms.envs.evidence_strip import main as strips

    strips(["--out", str(out / "evidence")])
    return out / "evidence"


def stage_bench_env(out: Path, profile: Profile) -> Path:
    from egr_ms.bench import bench_env

    path = out / "bench_env.json"
    write_json(path, bench_env())
    return path


def stage_bench_tasks(out: Path, profile: Profile) -> Path:
    from egr_ms.bench import bench_tasks

    path = out / "bench_tasks.json"
    write_json(path, bench_tasks())
    return path


def stage_demos_train(out: Path, profile: Profile) -> Path:
    from egr_ms.demos.collect import collect, print_summary
    from egr_ms.envs import TASK_IDS

    d = profile.demos
    summary = collect(list(TASK_IDS), d.train_episodes, d.train_seed, out / "demos" / "train", d.num_workers)
    print_summary(summary)
    return write_json(out / "demos_train.json", summary)


def stage_benchmark(out: Path, profile: Profile) -> Path:
    from egr_ms.demos import curate
    from egr_ms.demos.collect import collect, print_summary
    from egr_ms.envs import TASK_IDS
    from egr_ms.fileio import atomic_path

    d = profile.demos
    print_summary(collect(list(TASK_IDS), d.eval_episodes, d.eval_seed, out / "demos" / "eval", d.num_workers))
    bench = curate.build(out / "demos" / "eval", out / "benchmark")
    table = curate.funnel_markdown(bench["funnel"], bench["vision_tasks"])
    print(table)
    with atomic_path(out / "funnel.md") as tmp:
        tmp.write_text(f"# Benchmark funnel ({bench['episodes']} evaluation episodes, seeds {d.eval_seed}..)\n\n"
                       f"{table}\n")
    return out / "funnel.md"


def stage_pretrain(out: Path, profile: Profile, rebuild: bool = False) -> Path:
    """The profile's base (``egr_ms.train.base``): the published one when its provenance is what this checkout
    builds, else the run folder's own (``base/policy.pt``), built now if missing or stale: its demonstrations
    (``demos/pretrain/``, resumable), then ``python -m egr_ms.train --pretrain`` (resumable). ``base.json`` says
    which base the fine-tuning runs start from. ``rebuild`` (``--force``) builds the run folder's anyway."""
    from egr_ms.demos.collect import collect, print_summary
    from egr_ms.envs import TASK_IDS
    from egr_ms.train import base
    from egr_ms.train.trainer import train

    built = out / "base" / "policy.pt"
    if rebuild:
        for f in (built, out / "base" / "checkpoint.pt"):
            f.unlink(missing_ok=True)
    found, why = base.usable_base(profile, [] if rebuild else [base.published_path(profile.name), built])
    for reason in why:
        print(f"base passed over: {reason}")
    if found is None:
        p, data = profile.pretrain, out / "demos" / "pretrain"
        summary = collect(list(TASK_IDS), p.episodes, p.seed, data, profile.demos.num_workers, noise=p.noise)
        print_summary(summary)
        write_json(out / "demos_pretrain.json", summary)
        why = base.data_differences(data, p)
        if why:
            raise RuntimeError(f"{data} is not the profile's pretraining set ({'; '.join(why)}): move it away")
        if built.exists():  # a base of another recipe or code: its run folder is rebuilt
            built.unlink()
            (out / "base" / "checkpoint.pt").unlink(missing_ok=True)
        cfg = profile.pretrain.train
        # eight snapshots on the way (base/policy_step<N>.pt): the curve of base steps against success
        train(cfg, data, out / "base", resume=(out / "base" / "checkpoint.pt").exists(),
              provenance=base.build_provenance(profile, cfg, data), keep_every=max(1, cfg.steps // 8),
              threads=base.build_threads(profile))
        found = built
    ckpt = base.check_provenance(found, profile)
    source = "published" if found == base.published_path(profile.name) else "built"
    return write_json(out / "base.json", dict(path=str(found), source=source, weights=ckpt["weights_id"],
                                              steps=ckpt.get("step")))


def base_of(out: Path) -> dict:
    """The base the run folder's fine-tuning starts from (``stage_pretrain``'s ``base.json``)."""
    path = out / "base.json"
    if not path.exists():
        raise RuntimeError(f"{path} is missing: run the pretrain stage first (--stages pretrain)")
    return json.loads(path.read_text())


# The base evaluated beside the study's runs, under every regime (how entangled a vanilla base is before any method
# fine-tunes it): run and method name "base", in eval/base/ and probe/base/, once for every training seed
BASE_RUN = "base"


RUN_LOCKS = ".locks"  # out/.locks/<stage>.<run>.lock: held while a job works on that run

# a stage's work per run: command(run) -> argv of ``python`` (None: the run is done), and finish(run), called once
# the run's process has succeeded (say, to write its done.json)
Command = Callable[[str], "list[str] | None"]
Finish = Callable[[str], None] | None


class _Processes:
    """The run processes of one ``_run_stages`` call, so that stopping it ends them. A KeyboardInterrupt (Ctrl-C,
    or the launcher cancelling its job) reaches only the main thread: without this, each worker thread's process
    would run on, and the pool would then start every run still queued."""

    def __init__(self) -> None:
        import threading

        self.stopping = False
        self._running: set = set()
        self._lock = threading.Lock()

    def run(self, command: list[str], **popen_kwargs) -> int | None:
        """Run ``command`` to its end and return its exit code; None, starting nothing, once stopping."""
        import subprocess

        with self._lock:
            if self.stopping:
                return None
            process = subprocess.Popen(command, **popen_kwargs)
            self._running.add(process)
        try:
            return process.wait()
        finally:
            with self._lock:
                self._running.discard(process)

    def stop(self) -> None:
        """Start no more processes, and end the running ones (SIGTERM; a run's files are written atomically, and a
        training resumes from its last checkpoint)."""
        with self._lock:
            self.stopping = True
            for process in self._running:
                process.terminate()


def _run_stages(out: Path, profile: Profile, jobs: dict[str, tuple[Command, Finish]]) -> None:
    """Run every stage of ``jobs`` (in its order: a run's training before its evaluation) for every run of the
    profile (``Profile.runs``: a study method at the training seed), ``profile.parallel_runs`` processes at a time
    (one thread each), logging to ``out/<stage>/<run>/<stage>.log``.

    The queue is first come, first served: every run's first stage, the costliest methods first
    (``methods.step_cost``), then each run's next stage as soon as its previous one has ended. So with training and
    evaluation in one call, a core that the cheap trainings leave free evaluates them while EGR still trains,
    instead of idling until the last training ends. A run whose stage fails runs none of its later stages.

    Each process reports its progress bar to ``out/<stage>/<run>/progress.json`` (``egr_ms.progress``), and this
    process draws one live line per (stage, run) from them; a line is also printed as each starts and ends.
    Interrupted (KeyboardInterrupt, SystemExit), it ends its runs' processes, starts no more and re-raises."""
    import sys
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from tqdm import tqdm

    from egr_ms.progress import ENV_VAR, follow

    stages = list(jobs)
    progress_files: dict[str, Path] = {}
    futures: list = []

    def run(i: int, name: str) -> tuple[str, str, int]:
        stage = stages[i]
        folder = out / stage / name
        # a shard beside this one (another job of the launcher) may be doing this very run (the base's evaluation):
        # wait for it, then find it done
        with file_lock(out / RUN_LOCKS / f"{stage}.{name}.lock"):
            return work(i, stage, name, folder)

    def work(i: int, stage: str, name: str, folder: Path) -> tuple[str, str, int]:
        command, finish = jobs[stage]
        argv, code = command(name), 0
        if argv is not None:
            folder.mkdir(parents=True, exist_ok=True)
            label = name if len(stages) == 1 else f"{stage} {name}"
            progress_files[label] = folder / PROGRESS_FILE
            progress_files[label].unlink(missing_ok=True)
            tqdm.write(f"{stage} {name}: started (log {folder / f'{stage}.log'})")
            t0 = time.perf_counter()
            with open(folder / f"{stage}.log", "a") as log:
                env = dict(os.environ, OMP_NUM_THREADS="1", **{ENV_VAR: str(progress_files[label])})
                code = processes.run([sys.executable, *argv], stdout=log, stderr=log, env=env)
            if code is None:  # stopping: not started
                return stage, name, -1
            tqdm.write(f"{stage} {name}: {'done' if code == 0 else f'FAILED (exit {code})'} in "
                       f"{(time.perf_counter() - t0) / 60:.1f} min")
        if code == 0:
            if finish is not None and argv is not None:  # a run found done was finished when it was done
                finish(name)
            # queued before this future ends, so "all done" below cannot come early
            if i + 1 < len(stages) and not processes.stopping:
                # behind every run's first stage: a run whose training is done (skipped at once) must not put its
                # evaluation ahead of another run's training still waiting to start
                first_stages_queued.wait()
                futures.append(pool.submit(run, i + 1, name))
        return stage, name, code

    names = list(profile.runs) + ([BASE_RUN] if (out / "base.json").exists() else [])
    # stable: ties keep their order; the base trains in the pretrain stage and only evaluates here, so it goes last
    longest_first = sorted(names, key=lambda n: -step_cost(profile.runs[n]) if n in profile.runs else 0.0)
    first_stages_queued = threading.Event()
    processes = _Processes()
    with ThreadPoolExecutor(profile.parallel_runs) as pool:
        try:
            futures.extend(pool.submit(run, 0, name) for name in longest_first)
            first_stages_queued.set()
            follow(progress_files, lambda: not all(f.done() for f in list(futures)))
            results = [f.result() for f in list(futures)]
        except BaseException:
            processes.stop()
            first_stages_queued.set()
            pool.shutdown(wait=False, cancel_futures=True)  # the queued runs: dropped; leaving, the pool waits for
            raise                                           # the running ones, which end on SIGTERM
    for stage in stages:
        failed = [name for s, name, code in results if s == stage and code != 0]
        if failed:
            raise RuntimeError(f"{stage} failed for {failed}; see {out / stage}/<method>/{stage}.log")


def _run_methods(out: Path, profile: Profile, stage: str, command: Command, finish: Finish = None) -> None:
    """One stage of ``_run_stages``: ``command(run)`` for every run of the profile, then ``finish(run)``."""
    _run_stages(out, profile, {stage: (command, finish)})


def _train_job(out: Path, profile: Profile) -> tuple[Command, Finish]:
    """Every run (study method) at the profile's training seed; a run whose ``checkpoint.pt`` exists resumes, a
    finished one (``policy.pt``) is skipped."""
    base = base_of(out)

    def command(name: str):
        if name == BASE_RUN:  # trained by the pretrain stage
            return None
        run_dir = out / "train" / name
        if (run_dir / "policy.pt").exists():
            from egr_ms.train.checkpoint import load_checkpoint

            had = (load_checkpoint(run_dir / "policy.pt").get("base") or {}).get("weights")
            if had != base["weights"]:
                raise RuntimeError(f"{run_dir}/policy.pt was fine-tuned from base {had}, this run folder's base is "
                                   f"{base['weights']} ({base['path']}): move the run away to fine-tune it again")
            return None
        argv = ["-m", "egr_ms.train", *RUNNABLE_METHODS[profile.runs[name]], "--profile", profile.name,
                "--init", base["path"], "--seed", str(profile.train.seed), "--data", str(out / "demos" / "train"),
                "--out", str(run_dir)]
        return argv + ["--resume"] if (run_dir / "checkpoint.pt").exists() else argv

    return command, None


def stage_train(out: Path, profile: Profile) -> Path:
    _run_methods(out, profile, "train", *_train_job(out, profile))
    return out / "train"


def _eval_job(out: Path, profile: Profile, stage: str, flags: list[str], done: dict) -> tuple[Command, Finish]:
    """``python -m egr_ms.eval`` of a trained run on the run folder's benchmark into ``out/<stage>/<run>`` (it
    resumes its records), then the run's ``done.json``."""
    e = profile.evaluation

    train_data = out / "demos" / "train"  # Suite 1's constant baseline (if it was deleted: mse_const is null)

    def command(name: str):
        if (out / stage / name / "done.json").exists():
            return None
        # the method's name, not the run's: records say which method, and train_seed which seed
        ckpt = (f"{BASE_RUN}={base_of(out)['path']}" if name == BASE_RUN else
                f"{profile.runs[name]}={out / 'train' / name / 'policy.pt'}")
        return ["-m", "egr_ms.eval", "--ckpt", ckpt,
                "--regime", "all",
                *flags, "--benchmark", str(out / "benchmark"), "--out", str(out / stage / name), "--no-report",
                "--quiet", *(["--segments", str(e.segments_per_kind)] if e.segments_per_kind else []),
                *(["--kinds", ",".join(e.kinds)] if e.kinds else []),
                *(["--train-data", str(train_data)] if train_data.is_dir() else [])]

    def finish(name: str) -> None:
        from egr_ms.train.base import git_commit

        write_json(out / stage / name / "done.json", done | {"commit": git_commit()})  # publish's code version

    return command, finish


PROBE_OPERATOR = "blur"  # a corruption no method trains with (EGR's training operator erases rectangles)


def _suites_job(out: Path, profile: Profile) -> tuple[Command, Finish]:
    """Suite 1 and Suite 2 of every trained method."""
    e = profile.evaluation
    flags = ["--suite", "all", "--trials", str(e.trials), "--num-envs", str(e.num_envs), "--vector", "sync"]
    return _eval_job(out, profile, "eval", flags, dict(trials=e.trials, segments_per_kind=e.segments_per_kind,
                                                        **({"kinds": list(e.kinds)} if e.kinds else {})))


def _probe_job(out: Path, profile: Profile) -> tuple[Command, Finish]:
    """The generalisation probe: Suite 1 of every method with Gaussian blur instead of erasure, same segments."""
    return _eval_job(out, profile, "probe", ["--suite", "1", "--operator", PROBE_OPERATOR],
                     dict(operator=PROBE_OPERATOR, suite=1))


def stage_eval(out: Path, profile: Profile) -> Path:
    _run_methods(out, profile, "eval", *_suites_job(out, profile))
    return out / "eval"


def stage_probe(out: Path, profile: Profile) -> Path:
    _run_methods(out, profile, "probe", *_probe_job(out, profile))
    return out / "probe"


# The stages whose work is per run; when several of them are due, main() runs them as one queue (_run_stages), so
# that evaluations fill the cores the shorter trainings leave free
RUN_JOBS: dict[str, Callable[[Path, Profile], tuple[Command, Finish]]] = {
    "train": _train_job, "eval": _suites_job, "probe": _probe_job}
assert tuple(RUN_JOBS) == RUN_FOLDERS  # publishing groups a run's files by these folders


def stage_runs(out: Path, profile: Profile, stages: list[str]) -> Path:
    """The due ``stages`` of ``RUN_JOBS`` (in that order) in one queue: each run's evaluation follows its own
    training, not the last one's."""
    _run_stages(out, profile, {s: RUN_JOBS[s](out, profile) for s in stages})
    return out / stages[-1]


def stage_bench_train(out: Path, profile: Profile) -> Path:
    from egr_ms.train.speed import bench_train

    return write_json(out / "bench_train.json", bench_train())


def stage_report(out: Path, profile: Profile, published: Path | None = None) -> Path:
    """This shard's report and verdicts; with several shards' runs (in the run folder, and with ``published``
    also those already published there by other machines) ``report/all_seeds`` over all of them. A run found in
    both places must hold the same records (``eval.report.load_records`` refuses otherwise). With ``published``,
    this seed's runs published there and absent here join the shard's own report too: the ablations' shard on a
    fresh machine reports seed K beside the paper's three methods published before, rather than publishing a
    seed-K report of the ablations alone over the complete one."""
    from egr_ms.analysis.report import render
    from egr_ms.analysis.study import write_study
    from egr_ms.analysis.tables import training_curves

    folders = [out] + ([published] if published is not None else [])

    def found(stage: str, run: str, name: str = "done.json") -> Path | None:
        """The run's ``stage`` folder holding ``name``: the run folder's, else the published one."""
        return next((f / stage / run for f in folders if (f / stage / run / name).exists()), None)

    # every run of this seed, whichever --methods call made it (the ablations' shard at seed 0)
    names = {d.name for f in folders for d in (f / "eval").glob("*")}
    runs = profile.shard_runs(list(names) + list(profile.runs)) + [BASE_RUN]  # the base: every shard's reference
    report = out / report_dir(profile)
    # finished runs only: a shard evaluating beside this one has partial records
    results = [d for m in runs if (d := found("eval", m))]
    bench = out / "bench_train.json"
    ratio = json.loads(bench.read_text())["inference_egr_over_vanilla"] if bench.exists() else None
    write_study(results, report, ratio)
    curves = {m: d / "metrics.csv" for m in runs if (d := found("train", m, "metrics.csv"))}
    if curves:
        training_curves(report / "training_curves.png", curves)
    probe = [d for m in runs if (d := found("probe", m))]
    if probe:
        render(probe, report / "probe")
    every_seed = sorted(d for f in folders for d in (f / "eval").glob("*") if (d / "done.json").exists())
    if len({d.name for d in every_seed}) > len(results):  # other shards: a report and verdicts over all of them
        render(every_seed, out / "report" / "all_seeds")
        write_study(every_seed, out / "report" / "all_seeds", ratio)
    return Path(render(results, report)["md"])


def report_dir(profile: Profile) -> str:
    """The shard's report folder: ``report`` at training seed 0, ``report/seed<K>`` at seed K (one seed's runs).
    When shards of several seeds share the run folder, ``report/all_seeds`` covers every one of them, with the
    tables over seeds (``eval.report.seed_rows``)."""
    return f"report/{profile.shard}" if profile.shard else "report"


def _task_strips(profile: Profile) -> list[str]:
    from egr_ms.envs import TASK_IDS

    return [f"evidence/{t}.png" for t in TASK_IDS]


# stage -> (its output files relative to --out for a profile, the function that makes them)
STAGES: dict[str, tuple[Callable[[Profile], list[str]] | None, Callable[[Path, Profile], Path] | None]] = {
    "sensors": (lambda p: ["sensors.png"], stage_sensors),
    "evidence": (_task_strips, stage_evidence),
    "bench_env": (lambda p: ["bench_env.json"], stage_bench_env),
    "bench_tasks": (lambda p: ["bench_tasks.json"], stage_bench_tasks),
    "demos_train": (lambda p: ["demos_train.json"], stage_demos_train),
    "benchmark": (lambda p: ["benchmark/benchmark.json", "funnel.md"], stage_benchmark),
    "pretrain": (lambda p: ["base.json"], stage_pretrain),
    "train": (lambda p: [f"train/{m}/policy.pt" for m in p.runs], stage_train),
    "eval": (lambda p: [f"eval/{m}/done.json" for m in p.runs], stage_eval),
    "probe": (lambda p: [f"probe/{m}/done.json" for m in p.runs], stage_probe),
    "bench_train": (lambda p: ["bench_train.json"], stage_bench_train),
    "report": (lambda p: [f"{report_dir(p)}/report.md", f"{report_dir(p)}/study.md"], stage_report),
    "publish": (None, None),  # always runs, see main()
}


def _base_current(out: Path, profile: Profile) -> bool:
    """Whether ``base.json`` names a base that is still what this checkout builds for the profile."""
    from egr_ms.train.base import check_provenance
    from egr_ms.train.checkpoint import CheckpointError

    try:
        check_provenance(base_of(out)["path"], profile)
    except (RuntimeError, KeyError, CheckpointError):
        return False
    return True


def _record_profile(path: Path, profile: Profile) -> None:
    """Write every size and seed this run used to ``path``. A run folder's shard may be trained by several
    ``--methods`` calls with one profile otherwise: the record lists the union of their methods (a profile that
    differs in anything else replaces it)."""
    now = asdict(profile)
    if path.exists():
        then = json.loads(path.read_text())
        if {k: v for k, v in then.items() if k != "methods"} == {k: v for k, v in json.loads(json.dumps(now)).items()
                                                                 if k != "methods"}:
            union = set(then["methods"] or STUDY_METHODS) | set(profile.methods or STUDY_METHODS)
            now["methods"] = [m for m in RUNNABLE_METHODS if m in union]
    write_json(path, now)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--profile", default="quick", help="quick (the README's main job), smoke or paper")
    parser.add_argument("--out", default=None, help="folder for the stage outputs (default runs/<profile>)")
    parser.add_argument("--force", action="store_true", help="re-run stages whose output exists")
    parser.add_argument("--stages", default=None, help="comma-separated subset of the stages (default: all)")
    parser.add_argument("--results", default=None, help="where publish copies the small files "
                                                        "(default results/<profile>)")
    parser.add_argument("--with-published", action="store_true",
                        help="report: cover also the finished runs published in --results (other machines' "
                             "shards) in report/all_seeds, and this seed's in its own report; a run in both places "
                             "must hold the same records")
    parser.add_argument("--train-seed", type=int, default=0,
                        help="training seed K of this shard: every run trains with seed K, in train/<method>_seed<K> "
                             "(K = 0: train/<method>); the demos and benchmark are the same for every seed")
    parser.add_argument("--methods", default=None,
                        help="comma-separated methods of this run, any registered method or variant (default: "
                             "the profile's; quick: the paper's three; egr_x10: EGR at 10x the paper's lambdas)")
    parser.add_argument("--quiet", action="store_true",
                        help="no progress bars (for logs): a line as each stage and run starts and ends")
    args = parser.parse_args(argv)
    if args.quiet:  # every bar checks it (progress.quiet), here and in the subprocesses, which inherit it
        os.environ["TQDM_DISABLE"] = "1"
    try:
        profile = get_profile(args.profile)
        if args.train_seed < 0:
            raise ValueError(f"--train-seed must be >= 0, got {args.train_seed}")
        methods = tuple(m.strip() for m in args.methods.split(",")) if args.methods else profile.methods
        profile = replace(profile, train=replace(profile.train, seed=args.train_seed), methods=methods)
        chosen = [check_choice("stage", n.strip(), STAGES) for n in args.stages.split(",")] if args.stages else None
    except ValueError as e:
        parser.error(str(e))
    out = Path(args.out or f"runs/{profile.name}")
    out.mkdir(parents=True, exist_ok=True)
    shard = f"_{profile.shard}" if profile.shard else ""  # seed K's files beside seed 0's
    _record_profile(out / f"profile{shard}.json", profile)
    # a --methods call beside the profile's own (the ablations' shard) times its stages under its own key
    tag = shard + (f"[{','.join(profile.methods)}]" if args.methods else "")
    summary = {}
    results = Path(args.results or f"results/{profile.name}")

    def due(name: str) -> bool:
        outputs = STAGES[name][0]
        # the report also follows new runs: a --methods call (say, the ablations) joins its seed's existing report
        stale = name == "report" and any(summary.get(s, ("",))[0].startswith("ran") for s in RUN_JOBS)
        stale = stale or name == "pretrain" and not _base_current(out, profile)  # code or recipe changed since
        stale = stale or name == "report" and args.with_published  # other machines' runs may have been published
        return (chosen is None or name in chosen) and (args.force or stale or not all((out / f).exists()
                                                                                      for f in outputs(profile)))

    for name, (outputs, run) in STAGES.items():
        if chosen is not None and name not in chosen or name in summary:
            continue
        if name == "publish":
            summary[name] = ("ran", 0.0, results)
            try:
                print(f"published {len(publish(out, results, force=args.force))} files to {results}")
            except PublishConflict as e:
                if args.results or chosen is not None:  # a study's publish, asked for: it must not pass silently
                    parser.exit(2, f"error: {e}\n")
                # the main job in a clone: the committed results are the project's study, made on another machine
                # or commit; this run's own results are complete in its run folder and stay there
                summary[name] = ("skipped (published differ)", 0.0, results)
                print(f"note: this run is not published into {results}, which holds the project's published "
                      f"study: {e}\nthis run's results are complete in {out} (report: {out / 'report'}); "
                      f"--stages publish --results DIR publishes them into a folder of your own", flush=True)
            continue
        if not due(name):
            targets = [out / f for f in outputs(profile)]
            summary[name] = ("skipped (done)", 0.0, targets[0] if len(targets) == 1 else out / name)
            continue
        group = [s for s in RUN_JOBS if due(s)] if name in RUN_JOBS else [name]  # one queue for train, eval, probe
        label = "+".join(group)
        t0 = time.perf_counter()
        print(f"[{time.strftime('%H:%M:%S')}] stage {label} ({list(STAGES).index(name) + 1}/{len(STAGES)})", flush=True)
        if name == "pretrain":
            path = stage_pretrain(out, profile, rebuild=args.force)
        elif name == "report" and args.with_published:
            path = run(out, profile, published=results)
        else:
            path = stage_runs(out, profile, group) if len(group) > 1 else run(out, profile)
        wall = time.perf_counter() - t0
        for s in group:
            summary[s] = ("ran" if len(group) == 1 else f"ran ({label})", wall, out / s if len(group) > 1 else path)
        print(f"[{time.strftime('%H:%M:%S')}] stage {label} done in {wall / 60:.1f} min", flush=True)
        with file_lock(out / ".stages.lock"):  # shards of one run folder write it one at a time
            times = json.loads((out / "stages.json").read_text()) if (out / "stages.json").exists() else {}
            # wall time of the run that finished the stage (a resumed stage counts its last run only)
            write_json(out / "stages.json", times | {label + tag: round(wall, 1)})
    print(f"\n{'stage':<12} {'status':<28} {'wall s':>8}  output")
    for name, (status, wall, path) in summary.items():
        print(f"{name:<12} {status:<28} {wall:8.1f}  {path}")
    bench = out / "bench_env.json"
    if bench.exists():
        b = json.loads(bench.read_text())
        print(f"\nenv: ours {b['ours_steps_per_s']:.1f} steps/s, stock {b['stock_steps_per_s']:.2f} steps/s, "
              f"ratio {b['ratio']:.1f}x")
    tasks = out / "bench_tasks.json"
    if tasks.exists():
        for task_id, sps in json.loads(tasks.read_text()).items():
            print(f"  {task_id:<24} {sps:6.1f} steps/s")
    # this shard's verdicts, or those over every shard in the run folder when there are several
    study = next((f for f in (out / "report" / "all_seeds" / "study.md", out / report_dir(profile) / "study.md")
                  if f.exists()), None)
    if study is not None:
        print(f"\n{study}:\n" + study.read_text())
    return summary


if __name__ == "__main__":
    main()
