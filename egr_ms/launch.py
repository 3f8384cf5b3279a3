"""Run a study as jobs on a cluster (SLURM) or on this machine, through submitit.

Usage:
    python -m egr_ms.launch --profile quick --train-seeds 0-4 [--methods vanilla,moddrop,egr] --executor slurm \\
        [--partition P] [--cpus-per-task N] [--gpus-per-node G] [--time MIN] [--out runs/quick] [--results ...]
    python -m egr_ms.launch --profile smoke --train-seeds 0,1 --executor local

Three layers of jobs, each a ``python -m egr_ms.pipeline`` call in one shared run folder (``--out``, on a file
system every node sees):
1. **shared**: the stages every shard needs, once (sensors, evidence, benchmarks of the env, the training demos,
   the benchmark and the pretrained base);
2. **one shard per training seed** (``--train-seed K --methods ...``: fine-tuning, Suite 1, Suite 2, the probe and
   the shard's report, which also covers the seed's runs published before), after the shared job;
3. **report and publish**, after every shard: the training-step benchmark, ``report/all_seeds`` over every seed in
   the run folder and already published in ``--results`` (``--with-published``), then the merging publish.

On SLURM every job is submitted at once, each layer depending on the one before (``afterok``); the command returns
with the job ids. The local executor (submitit's, jobs as processes of this machine) runs the layers in turn, one
shard at a time (each fills the machine with the profile's parallel runs; shards of fewer runs, such as one
method's, side by side until they fill it), and waits for them. Logs per job in
``<out>/launch/<job id>_0_log.out`` / ``.err``. Re-submitting skips the shards already finished; the jobs
themselves resume what a killed job left (the pipeline skips finished stages and runs, and a run folder's files are
written atomically, one job at a time per run).
Stopping a local launch (Ctrl-C, SIGTERM) cancels its running jobs, which end their runs' processes.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path

from egr_ms import pipeline
from egr_ms.choices import check_choice
from egr_ms.profiles import RUNNABLE_METHODS, get_profile

SHARED_STAGES = list(pipeline.STAGES)[:list(pipeline.STAGES).index("train")]  # before the first per-run stage
SHARD_STAGES = ["train", "eval", "probe", "report"]
FINAL_STAGES = ["bench_train", "report", "publish"]
EXECUTORS = ("slurm", "local")


def run_pipeline(argv: list[str]) -> list[str]:
    """One job: the pipeline with ``argv``; returns the stages' statuses (``name: status``) for the job's result."""
    summary = pipeline.main(argv)
    return [f"{name}: {status}" for name, (status, _, _) in summary.items()]


def parse_seeds(text: str) -> list[int]:
    """'0-4' -> [0, 1, 2, 3, 4]; '0,2,5' and '0-1,7' as well.

    >>> parse_seeds("0-2,7")
    [0, 1, 2, 7]
    """
    seeds: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.strip().partition("-")
        if not lo.isdigit() or (hi and not hi.isdigit()) or (hi and int(hi) < int(lo)):
            raise ValueError(f"--train-seeds: {part!r} is not a seed K or a range K-L (K <= L)")
        seeds += range(int(lo), int(hi or lo) + 1)
    return sorted(set(seeds))


def shard_finished(out: Path, profile) -> bool:
    """Whether a shard's runs are all trained and evaluated and its report written (nothing left to submit)."""
    runs = profile.runs
    return (all((out / "train" / r / "policy.pt").exists() and (out / "eval" / r / "done.json").exists()
                and (out / "probe" / r / "done.json").exists() for r in runs)
            and (out / pipeline.report_dir(profile) / "study.md").exists())


def jobs(profile_name: str, seeds: list[int], methods: list[str] | None, out: Path, results: Path) -> dict:
    """The pipeline calls of a launch: {"shared": argv, "shards": {seed: argv}, "final": argv}."""
    common = ["--profile", profile_name, "--out", str(out), "--results", str(results), "--quiet"]
    shard_methods = ["--methods", ",".join(methods)] if methods else []
    return {"shared": common + ["--stages", ",".join(SHARED_STAGES)],
            # --with-published: a seed's runs published before (the paper's three, when this is the ablations'
            # shard on a fresh node) join its report, which publishing would otherwise replace with a partial one
            "shards": {k: common + ["--stages", ",".join(SHARD_STAGES), "--train-seed", str(k), *shard_methods,
                                    "--with-published"] for k in seeds},
            "final": common + ["--stages", ",".join(FINAL_STAGES), "--train-seed", str(seeds[0]), *shard_methods,
                               "--with-published"]}


def make_executor(kind: str, folder: Path, args):
    import submitit

    executor = submitit.AutoExecutor(folder=folder, cluster=kind)
    params = dict(timeout_min=args.time, cpus_per_task=args.cpus_per_task)
    if args.gpus_per_node:
        params["gpus_per_node"] = args.gpus_per_node
    if kind == "slurm" and args.partition:
        params["slurm_partition"] = args.partition
    executor.update_parameters(**params)
    return executor


def cancel_local_jobs(jobs: list, wait_s: float = 30.0) -> None:
    """Cancel the local executor's unfinished jobs and wait for them to end. Its job ignores SIGTERM (submitit
    keeps SLURM's pre-emption signal for itself), so a stopped launch once left its shard running, starting the next
    training; cancelled (SIGINT), the pipeline ends its runs' processes and starts no more."""
    running = [job for job in jobs if not job.done(force_check=True)]
    for job in running:
        job.cancel()
    deadline = time.monotonic() + wait_s
    while any(not job.done(force_check=True) for job in running) and time.monotonic() < deadline:
        time.sleep(0.2)


def _exit_on_sigterm(signum, frame) -> None:
    sys.exit(128 + signum)  # SystemExit: main() cancels the local jobs on its way out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m egr_ms.launch", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--profile", default="quick")
    parser.add_argument("--train-seeds", required=True, help="training seeds of the shards: 0-4, or 0,2,5")
    parser.add_argument("--methods", default=None,
                        help="methods of every shard, any registered method or variant (default: the profile's)")
    parser.add_argument("--executor", default="local", help="slurm, or local (submitit's, on this machine)")
    parser.add_argument("--out", default=None, help="the shared run folder (default runs/<profile>)")
    parser.add_argument("--results", default=None, help="where the last job publishes (default results/<profile>)")
    parser.add_argument("--partition", default=None, help="SLURM partition")
    parser.add_argument("--cpus-per-task", type=int, default=2)
    parser.add_argument("--gpus-per-node", type=int, default=0)
    parser.add_argument("--time", type=int, default=180, help="minutes per job")
    args = parser.parse_args(argv)
    try:
        kind = check_choice("executor", args.executor, EXECUTORS)
        seeds = parse_seeds(args.train_seeds)
        profile = get_profile(args.profile)
        methods = [check_choice("method", m.strip(), RUNNABLE_METHODS) for m in args.methods.split(",")] \
            if args.methods else None
    except ValueError as e:
        parser.error(str(e))
    out = Path(args.out or f"runs/{profile.name}").resolve()  # jobs may start elsewhere: absolute paths
    results = Path(args.results or f"results/{profile.name}").resolve()
    plan = jobs(profile.name, seeds, methods, out, results)
    todo = {k: a for k, a in plan["shards"].items()
            if not shard_finished(out, replace(profile, train=replace(profile.train, seed=k),
                                               methods=tuple(methods) if methods else profile.methods))}
    for k in sorted(set(seeds) - set(todo)):
        print(f"seed {k}: finished in {out}, not submitted again")
    try:
        executor = make_executor(kind, out / "launch", args)
    except RuntimeError as e:  # submitit: no srun on this machine
        parser.exit(2, f"error: --executor {kind}: {e} (SLURM's sbatch and srun must be on PATH); use --executor "
                       "local to run the jobs on this machine\n")

    def submit(name: str, argv: list[str], after: list | None = None):
        params = dict(name=f"egr_ms-{profile.name}-{name}")
        if kind == "slurm":
            params["slurm_additional_parameters"] = (
                {"dependency": "afterok:" + ":".join(j.job_id for j in after)} if after else {})
        executor.update_parameters(**params)
        job = executor.submit(run_pipeline, argv)
        print(f"{name}: job {job.job_id}{' after ' + ', '.join(j.job_id for j in after) if after else ''} "
              f"(logs {job.paths.stdout.parent})", flush=True)
        return job

    def wait(names: list[str]) -> None:  # the local executor has no dependencies: wait layer by layer
        if kind != "local":
            return
        failed = []
        for n in names:
            try:
                submitted[n].result()
            except Exception:  # submitit's FailedJobError carries the job's traceback, also in its log
                failed.append(f"{n} (job {submitted[n].job_id}, log {submitted[n].paths.stderr})")
        if failed:
            parser.exit(1, f"error: {', '.join(failed)} failed; fix the cause and launch again: finished work is "
                           "kept and skipped\n")

    submitted: dict = {}
    on_sigterm = signal.getsignal(signal.SIGTERM)
    if kind == "local":  # the jobs are this machine's processes: stopping the launch (Ctrl-C, SIGTERM) stops them
        signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        submitted["shared"] = submit("shared", plan["shared"])
        wait(["shared"])
        # on this machine, as many shards at a time as their runs fill the profile's parallel_runs: the study's
        # shard (3 runs) fills it alone, and shards run side by side would all finish late together, where in turn
        # each finished one is a result; a one-method shard (one run, one core) goes beside another
        side_by_side = max(1, profile.parallel_runs // len(methods or profile.runs))
        seeds_todo = list(todo)
        for b in range(0, len(seeds_todo), side_by_side):
            batch = seeds_todo[b:b + side_by_side]
            for k in batch:
                submitted[f"seed{k}"] = submit(f"seed{k}", todo[k],
                                               after=None if kind == "local" else [submitted["shared"]])
            wait([f"seed{k}" for k in batch])
        shards = [n for n in submitted if n != "shared"]
        wait(shards)
        submitted["final"] = submit("report+publish", plan["final"],
                                    after=None if kind == "local" else [submitted[n] for n in shards or ["shared"]])
        wait(["final"])
    except BaseException:
        if kind == "local":
            print("launch stopped: cancelling its jobs (finished work is kept; launch again to resume)",
                  file=sys.stderr, flush=True)
            cancel_local_jobs(list(submitted.values()))
        raise
    finally:
        signal.signal(signal.SIGTERM, on_sigterm)
    if kind == "local":
        print(f"report over every seed: {out / 'report' / 'all_seeds' / 'report.md'}; published to {results}")
    return {name: job.job_id for name, job in submitted.items()}


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
