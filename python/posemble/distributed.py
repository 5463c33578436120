"""Sharded dataset runs on a Ray cluster: :func:`infer_ray` runs ``posemble infer --shard i/N`` as N Ray tasks
(one engine, one ``posemble`` process, per task), merges the shard folders with ``posemble merge`` into the folder
a single-process run writes, and makes the reports with ``posemble report``.

Every task runs the ``posemble`` command-line binary, so the workers need it (found through ``POSEMBLE_BIN``, then
``PATH``, then this repository's ``target/release`` or ``target/debug``) and the dataset and ``out`` on a file
system they share. A task that fails or whose worker is lost (pre-empted, killed, out of memory) is retried up to
``max_retries`` times; the retry resumes from its shard's ``images.jsonl`` (``posemble infer`` skips the images
already there, and a line cut by the kill is dropped), so nothing is lost and nothing is counted twice.

This module needs only Ray and the binary, not the native extension.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time
from typing import Any, Dict, List, Optional, Sequence

__all__ = ["find_binary", "infer_ray"]

# Kept in step with the Rust lock's message (src/engine/runner/lock.rs): a retry can start while the killed
# attempt's process is still being reaped; it then waits for the lock instead of failing.
_LOCK_BUSY = "is writing to this folder"


def find_binary(posemble_bin: Optional[os.PathLike] = None) -> str:
    """The ``posemble`` binary: ``posemble_bin`` if given, else ``$POSEMBLE_BIN``, else ``posemble`` on ``PATH``,
    else the newer of this repository's ``target/release/posemble`` and ``target/debug/posemble``. Raises
    FileNotFoundError naming every place looked at."""
    tried: List[str] = []
    for name, cand in (("posemble_bin", posemble_bin), ("POSEMBLE_BIN", os.environ.get("POSEMBLE_BIN"))):
        if cand:
            if os.path.isfile(cand) and os.access(cand, os.X_OK):
                return str(pathlib.Path(cand).resolve())
            raise FileNotFoundError(f"{name}={cand!s}: not an executable file")
    tried += ["posemble_bin", "POSEMBLE_BIN"]
    on_path = shutil.which("posemble")
    if on_path:
        return on_path
    tried.append("posemble on PATH")
    repo = pathlib.Path(__file__).resolve().parents[2]
    if (repo / "Cargo.toml").is_file():
        built = [repo / "target" / profile / "posemble" for profile in ("release", "debug")]
        found = [c for c in built if c.is_file() and os.access(c, os.X_OK)]
        if found:  # the newer build, so a stale release binary does not shadow a fresh debug one
            return str(max(found, key=lambda c: c.stat().st_mtime))
        tried += map(str, built)
    raise FileNotFoundError(
        "no posemble binary (build it with `cargo build --release --bin posemble`); looked at: " + ", ".join(tried)
    )


def _die_with_parent() -> None:  # pragma: no cover - runs in the child, between fork and exec
    """PR_SET_PDEATHSIG: the kernel kills the process when the worker that started it dies."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)
    except (OSError, AttributeError):
        pass


def _run_cli(binary: str, args: Sequence[str], env: Optional[Dict[str, str]], lock_wait_s: float) -> Dict[str, Any]:
    """Runs ``binary args`` and returns its JSON; raises RuntimeError with its stderr on failure. Runs on the
    workers, shipped by value (so they need neither this package nor its native module). On Linux the process is
    killed with its worker, so a lost worker never leaves a process holding the shard's lock; a retry that still
    finds the lock held (the killed process not yet reaped) waits up to ``lock_wait_s``."""
    full_env = dict(os.environ)
    full_env.update(env or {})
    deadline = time.monotonic() + lock_wait_s
    while True:
        p = subprocess.run(
            [binary, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=full_env,
            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
        )
        if p.returncode == 0:
            return json.loads(p.stdout)
        if _LOCK_BUSY in p.stderr and time.monotonic() < deadline:
            time.sleep(0.5)
            continue
        raise RuntimeError(f"{binary} {' '.join(args)} exited with {p.returncode}: {p.stderr.strip()}")


def infer_ray(
    dataset: os.PathLike,
    out: os.PathLike,
    num_shards: int,
    engine_args: Sequence[str] = (),
    *,
    num_cpus: float = 1,
    num_gpus: Optional[float] = None,
    max_retries: int = 3,
    reports: bool = True,
    report_args: Sequence[str] = (),
    posemble_bin: Optional[os.PathLike] = None,
    env: Optional[Dict[str, str]] = None,
    lock_wait_s: float = 60.0,
) -> Dict[str, Any]:
    """Runs ``posemble infer`` over ``dataset`` as ``num_shards`` Ray tasks and merges them.

    dataset: the BOP dataset folder (on storage every worker sees).
    out: the job's folder: shard i goes to ``out/shards/i``, the merged run to ``out/merged``.
    num_shards: N; shard i takes the images at positions i, i + N, … of the run's order.
    engine_args: the rest of ``posemble infer``'s arguments, e.g. ``["--simulated", "--members", "10",
        "--gt-crops"]`` or ``["--weights", "assets/members", "--detections", "dets.json"]`` (not ``--dataset``,
        ``--out``, ``--shard``).
    num_cpus, num_gpus: each task's Ray resources; ``num_gpus=None`` asks for 1 GPU per task when the cluster has
        GPUs, else none.
    max_retries: how often a failed task (the binary exits non-zero) or a lost worker is retried; each retry
        resumes its shard.
    reports: make the reports (BOP AR, calibration) in ``out/merged`` (``posemble report``, with ``report_args``
        such as ``["--no-vsd"]``).
    posemble_bin: the binary (default: :func:`find_binary`).
    env: extra environment variables of the tasks' processes.
    lock_wait_s: how long a retry waits for a killed attempt's process to release the shard's lock.

    Returns a dict: ``shards`` (each shard's ``posemble infer`` JSON, in shard order), ``merge`` (``posemble
    merge``'s JSON), ``report`` (``posemble report``'s JSON, or None), ``merged`` (the merged folder).
    Raises ValueError for bad arguments, FileNotFoundError without a binary, and the failed task's error
    (RuntimeError with the binary's message, or Ray's worker-lost error) once its retries are spent.
    """
    import ray

    if isinstance(num_shards, bool) or not isinstance(num_shards, int) or num_shards < 1:
        raise ValueError(f"num_shards: expected an int ≥ 1, got {num_shards!r}")
    if isinstance(max_retries, bool) or not isinstance(max_retries, int) or max_retries < 0:
        raise ValueError(f"max_retries: expected an int ≥ 0, got {max_retries!r}")
    engine_args = [str(a) for a in engine_args]
    for flag in ("--dataset", "--out", "--shard", "--shard-from-env"):
        if any(a == flag or a.startswith(flag + "=") for a in engine_args):
            raise ValueError(f"engine_args: {flag} is set by infer_ray; leave it out")
    binary = find_binary(posemble_bin)
    dataset = str(pathlib.Path(dataset).resolve())
    out_dir = pathlib.Path(out).resolve()
    shard_dirs = [out_dir / "shards" / str(i) for i in range(num_shards)]
    merged = out_dir / "merged"
    if not ray.is_initialized():
        ray.init()
    try:  # Ship this module's functions by value: the workers need not have the package installed.
        ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    except (AttributeError, KeyError, ValueError):
        pass
    if num_gpus is None:
        num_gpus = 1 if ray.cluster_resources().get("GPU", 0) > 0 else 0
    options = dict(num_cpus=num_cpus, num_gpus=num_gpus, max_retries=max_retries, retry_exceptions=True)
    task = ray.remote(_run_cli).options(**options)
    refs = [
        task.remote(
            binary,
            ["infer", "--dataset", dataset, "--out", str(d), "--shard", f"{i}/{num_shards}", *engine_args],
            env,
            lock_wait_s,
        )
        for i, d in enumerate(shard_dirs)
    ]
    shards = ray.get(refs)
    merge = ray.get(task.remote(binary, ["merge", *map(str, shard_dirs), "--out", str(merged)], env, lock_wait_s))
    report = None
    if reports:
        args = ["report", "--run", str(merged), *map(str, report_args)]
        report = ray.get(task.remote(binary, args, env, lock_wait_s))
    return {"shards": shards, "merge": merge, "report": report, "merged": str(merged)}


def _main(argv: Optional[Sequence[str]] = None) -> None:
    """``python -m posemble.distributed DATASET OUT N [infer args…]``: :func:`infer_ray` on a running cluster
    (``RAY_ADDRESS``) or a local one, printing its JSON."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m posemble.distributed", description=infer_ray.__doc__.split("\n")[0])
    p.add_argument("dataset")
    p.add_argument("out")
    p.add_argument("num_shards", type=int)
    p.add_argument("engine_args", nargs=argparse.REMAINDER)
    a = p.parse_args(argv)
    print(json.dumps(infer_ray(a.dataset, a.out, a.num_shards, a.engine_args), indent=2, sort_keys=True))


if __name__ == "__main__":  # pragma: no cover
    _main()
