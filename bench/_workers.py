"""Run a benchmark's independent jobs in worker processes (one per core).

The parent writes the job list to a JSON file; each worker is the benchmark
script itself, started with ``--worker I/N --jobs FILE``, runs every N-th job
and prints one JSON line per finished run. A script adds the three options with
``add_worker_args`` and hands its per-job function to ``serve_shard``. Nothing
is pickled; a run that finished is kept in ``partial`` as it comes, so an
interrupted benchmark still shows what it did.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path

# what a script gives serve_shard: from the job file's spec, the function that runs one job
RunnerFactory = Callable[[dict], Callable[[list], dict]]


def add_worker_args(ap: argparse.ArgumentParser, default_workers: int | None = None) -> None:
    """``--workers N`` for the user; ``--worker I/N --jobs FILE`` for the parent's workers."""
    ap.add_argument(
        "--workers",
        type=int,
        default=default_workers or os.cpu_count() or 1,
        help="worker processes (default: %(default)s)",
    )
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--jobs", type=Path, help=argparse.SUPPRESS)


def serve_shard(args: argparse.Namespace, runner_for: RunnerFactory) -> bool:
    """In a worker: run every N-th job of the file, one JSON line each, and say True.

    ``runner_for(spec)`` is called once, so a script decodes its conditions once
    per worker rather than once per job. Outside a worker this does nothing and
    says False.
    """
    if not args.worker:
        return False
    shard, n_shards = (int(v) for v in args.worker.split("/"))
    spec = json.loads(args.jobs.read_text())
    run = runner_for(spec)
    for i, job in enumerate(spec["jobs"]):
        if i % n_shards == shard:
            sys.stdout.write(json.dumps(run(job)) + "\n")
            sys.stdout.flush()
    return True


def run_workers(
    script: str,
    spec: dict,
    spec_file: Path,
    workers: int,
    desc: str,
    partial: Path | None = None,
) -> list[dict]:
    """The results of every job in ``spec["jobs"]``; exits naming the workers that failed."""
    from tqdm import tqdm

    n_jobs = len(spec["jobs"])
    spec_file.write_text(json.dumps(spec))
    if partial is not None:
        partial.write_text("")
    results: list[dict] = []
    lock = threading.Lock()
    bar = tqdm(total=n_jobs, desc=desc, unit="run")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    procs = [
        subprocess.Popen(
            [sys.executable, script, "--worker", f"{i}/{workers}", "--jobs", str(spec_file)],
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
        for i in range(workers)
    ]

    def pump(proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            with lock:
                results.append(json.loads(line))
                if partial is not None:
                    with partial.open("a") as f:
                        f.write(line)
                bar.update(1)

    threads = [threading.Thread(target=pump, args=(p,)) for p in procs]
    for t in threads:
        t.start()
    try:
        for t in threads:
            t.join()
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        bar.close()
    codes = [p.wait() for p in procs]
    spec_file.unlink(missing_ok=True)
    if any(codes) or len(results) != n_jobs:
        raise SystemExit(f"workers failed (exit codes {codes}, {len(results)}/{n_jobs} runs)")
    return results
