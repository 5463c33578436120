#!/usr/bin/env python3
"""posemble over a BOP dataset as N Ray tasks, merged into one run folder with its reports.

    # a small synthetic set and the simulated ensemble, on a local Ray cluster:
    python examples/ray_infer.py --shards 4 --out runs/ray
    # your dataset and members on a running cluster (RAY_ADDRESS or --address), 64 shards, 1 GPU per task:
    python examples/ray_infer.py --dataset /data/lmo --shards 64 --address auto --out /shared/runs/lmo -- \\
        --weights assets/members --detections /data/lmo/detections.json

Everything after ``--`` goes to ``posemble infer`` (default: a 10-member simulated ensemble on GT crops). Each
task runs the ``posemble`` binary (``POSEMBLE_BIN``, ``PATH``, or this repository's ``target/``) on
``OUT/shards/I``; a lost or failed task is retried and resumes its shard. The merged run is ``OUT/merged``:
images.jsonl, the member and ensemble CSVs, bop/ and calibration/, as ``posemble infer`` writes them.
"""

import argparse
import json
import pathlib
import subprocess
import sys

import ray

try:
    from posemble import distributed
except ImportError:  # the package is not installed (or predates it): the module needs only Ray and the binary
    import importlib.util

    _spec = importlib.util.spec_from_file_location(
        "posemble_distributed", pathlib.Path(__file__).resolve().parents[1] / "python" / "posemble" / "distributed.py"
    )
    distributed = importlib.util.module_from_spec(_spec)
    sys.modules[_spec.name] = distributed
    _spec.loader.exec_module(distributed)

REPO = pathlib.Path(__file__).resolve().parents[1]
SIMULATED = ["--simulated", "--members", "10", "--gt-crops", "--quick", "--no-refine"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--dataset", type=pathlib.Path, help="BOP dataset (default: a synthetic one, 2 scenes × 2 images)")
    p.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/ray"))
    p.add_argument("--shards", type=int, default=4)
    p.add_argument("--address", help="a running Ray cluster (default: RAY_ADDRESS, else a local one)")
    p.add_argument("--num-cpus", type=float, default=1, help="CPUs per task")
    p.add_argument("--max-retries", type=int, default=3)
    p.add_argument("--no-vsd", action="store_true", help="skip VSD in the reports (faster)")
    p.add_argument("infer_args", nargs=argparse.REMAINDER, help="-- then posemble infer's arguments")
    a = p.parse_args()
    infer_args = [x for x in a.infer_args if x != "--"] or SIMULATED
    try:
        binary = distributed.find_binary()
    except FileNotFoundError:  # an installed package cannot see this checkout's target/
        built = [REPO / "target" / p / "posemble" for p in ("release", "debug")]
        built = [c for c in built if c.is_file()]
        if not built:
            raise
        binary = distributed.find_binary(max(built, key=lambda c: c.stat().st_mtime))
    dataset = a.dataset
    if dataset is None:
        dataset = a.out / "dataset"
        if not (dataset / "test_targets_bop19.json").is_file():
            subprocess.run(
                [binary, "synth", "--out", str(dataset), "--scenes", "2", "--images", "2", "--width", "320",
                 "--height", "240"],
                check=True,
                stdout=subprocess.DEVNULL,
            )
    ray.init(address=a.address)
    r = distributed.infer_ray(
        dataset,
        a.out,
        a.shards,
        infer_args,
        num_cpus=a.num_cpus,
        max_retries=a.max_retries,
        report_args=["--no-vsd"] if a.no_vsd else [],
        posemble_bin=binary,
    )
    bop = r["report"]["bop"]
    print(json.dumps({
        "merged": r["merged"],
        "images": r["merge"]["run"]["images"],
        "shards": [{"shard": s["shard"], "images": s["run"]["images"], "resumed": s["run"]["images_resumed"]}
                   for s in r["shards"]],
        "ensemble_mean": bop["ensemble_mean"],
        "members_mean_std": bop["members_mean_std"],
        "calibration": r["report"]["calibration"],
    }, indent=2))


if __name__ == "__main__":
    main()
