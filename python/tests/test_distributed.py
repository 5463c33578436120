"""posemble.distributed.infer_ray on a local Ray cluster (``ray.init(num_cpus=2)``): a 2-shard run, merged, equals
the single-process run file for file; a task whose worker is killed mid-shard is retried, resumes from its shard's
images.jsonl and the merged result is still the same. A 4-image synthetic set (2 scenes × 2 images, 160×120 px)
with a 3-member simulated ensemble keeps each ``posemble`` process under a second.

"The same" is byte for byte except the wall-clock fields, as in the Rust determinism test: ``time_s`` and
``timings`` of each images.jsonl line, the BOP19 CSVs' ``time`` column and the BOP reports'
``bop19_average_time_per_image``; these differ between any two runs. The merged lines are also checked to be the
shards' own lines, exactly.

Needs the ``posemble`` binary (``cargo build --release --bin posemble``; POSEMBLE_BIN, else this checkout's
target/, else PATH) and Ray; skips, saying which, without them.
"""

import importlib.util
import json
import os
import pathlib
import subprocess
import sys

import pytest

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install ray)")

os.environ.setdefault("XDG_RUNTIME_DIR", f"/tmp/xdg-{os.getuid()}")
pathlib.Path(os.environ["XDG_RUNTIME_DIR"]).mkdir(mode=0o700, exist_ok=True)

REPO = pathlib.Path(__file__).resolve().parents[2]
ENGINE = ["--simulated", "--members", "3", "--res", "48", "--hypotheses", "64", "--samples", "300"]
ENGINE += ["--no-refine", "--seed", "5", "--gt-crops"]


def _distributed():
    """posemble.distributed: the installed package's, else this checkout's file (it needs no native module)."""
    try:
        from posemble import distributed

        return distributed
    except ImportError:
        spec = importlib.util.spec_from_file_location(
            "posemble_distributed", REPO / "python" / "posemble" / "distributed.py"
        )
        mod = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = mod
        spec.loader.exec_module(mod)
        return mod


distributed = _distributed()


@pytest.fixture(scope="module")
def binary():
    """POSEMBLE_BIN if set, else this checkout's newer target/{release,debug}/posemble (an installed package's
    find_binary cannot see the checkout), else posemble on PATH."""
    built = [REPO / "target" / p / "posemble" for p in ("release", "debug")]
    built = [c for c in built if c.is_file() and os.access(c, os.X_OK)]
    try:
        if os.environ.get("POSEMBLE_BIN") or not built:
            b = distributed.find_binary()
        else:
            b = distributed.find_binary(max(built, key=lambda c: c.stat().st_mtime))
    except FileNotFoundError as e:
        if os.environ.get("POSEMBLE_BIN"):
            # The test command named the binary (scripts/test-python): a missing one is a failure, not a skip.
            pytest.fail(f"POSEMBLE_BIN names no posemble binary: {e}")
        pytest.skip(f"the posemble binary is not built: {e}")
    if subprocess.run([b, "merge", "--help"], capture_output=True).returncode != 0:
        pytest.fail(f"{b} has no `merge` command: it predates sharding, rebuild it (cargo build --release)")
    return b


def cli(binary, *args):
    p = subprocess.run([binary, *map(str, args)], capture_output=True, text=True)
    assert p.returncode == 0, f"posemble {args}: {p.stderr}"
    return json.loads(p.stdout)


@pytest.fixture(scope="module")
def cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def dataset(binary, tmp_path_factory):
    out = tmp_path_factory.mktemp("shards") / "dataset"
    cli(binary, "synth", "--out", out, "--scenes", 2, "--images", 2, "--width", 160, "--height", 120)
    return out


@pytest.fixture(scope="module")
def single(binary, dataset, tmp_path_factory):
    """The single-process run with its reports (no VSD, no query calibration: what `report` makes)."""
    out = tmp_path_factory.mktemp("single") / "run"
    cli(binary, "infer", "--dataset", dataset, "--out", out, "--no-vsd", "--no-query-calibration", *ENGINE)
    return out


def tree(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in pathlib.Path(root).rglob("*") if p.is_file()}


def masked(name, data):
    """The wall-clock fields masked (module doc); every other byte kept."""
    text = data.decode("utf-8", "replace")
    if name.endswith(".csv"):
        rows = text.splitlines()
        return "\n".join(r if r.startswith("scene_id") or "," not in r else r[: r.rfind(",")] + ",<time>" for r in rows)
    if name.endswith(".jsonl"):
        rows = []
        for line in text.splitlines():
            v = json.loads(line)
            v["time_s"] = v["timings"] = None
            rows.append(json.dumps(v, sort_keys=True))
        return "\n".join(rows)
    if name.startswith("bop") and name.endswith(".json"):
        return "\n".join("<time>" if '"bop19_average_time_per_image"' in l else l for l in text.splitlines())
    return data


# The commands' own summaries: timings, argument echoes and paths by design, not the run's data.
OWN = {"summary.json", "report.json"}


def assert_same_run(single, merged):
    a, b = tree(single), tree(merged)
    assert sorted(set(a) - OWN) == sorted(set(b) - OWN), "the same files"
    assert "images.jsonl" in a and "calibration/uncertainty.json" in a and "bop/ensemble_mean.json" in a
    diff = [n for n in sorted(set(a) - OWN) if masked(n, a[n]) != masked(n, b[n])]
    assert not diff, f"files that differ from the single-process run: {diff}"
    assert a["run.json"] == b["run.json"]


def assert_lines_are_the_shards(merged, shard_dirs):
    by_image = {}
    for d in shard_dirs:
        for line in (pathlib.Path(d) / "images.jsonl").read_text().splitlines():
            v = json.loads(line)
            assert (v["scene_id"], v["im_id"]) not in by_image, "an image in two shards"
            by_image[(v["scene_id"], v["im_id"])] = line
    lines = (pathlib.Path(merged) / "images.jsonl").read_text().splitlines()
    keys = [(json.loads(l)["scene_id"], json.loads(l)["im_id"]) for l in lines]
    assert keys == [(1, 1), (1, 2), (2, 1), (2, 2)]
    assert lines == [by_image[k] for k in keys], "the merged lines are the shards' lines, byte for byte"


def test_two_shard_ray_run_merged_equals_the_single_process_run(binary, cluster, dataset, single, tmp_path):
    r = distributed.infer_ray(dataset, tmp_path, 2, ENGINE, report_args=["--no-vsd"], posemble_bin=binary)
    assert [s["shard"] for s in r["shards"]] == ["0/2", "1/2"]
    assert [s["run"]["images"] for s in r["shards"]] == [2, 2]
    assert r["merge"]["run"]["images"] == 4 and r["merge"]["lines_left_out"] == 0
    assert 0.0 <= r["report"]["bop"]["ensemble_mean"]["AR_MSSD"] <= 1.0
    assert_same_run(single, r["merged"])
    assert_lines_are_the_shards(r["merged"], [tmp_path / "shards" / "0", tmp_path / "shards" / "1"])


WRAPPER = '''#!{python}
"""posemble, except on shard 1/2's first attempt: that one runs, leaves its folder as a kill during its second
image does (the first line whole, the second cut mid-write, the lock of a dead process), and kills its Ray worker
(a pre-emption)."""
import os, signal, subprocess, sys, time
REAL, MARK = {real!r}, {mark!r}
args = sys.argv[1:]
if "--shard" in args and args[args.index("--shard") + 1] == "1/2" and not os.path.exists(MARK):
    open(MARK, "w").close()
    p = subprocess.Popen([REAL, *args], stdout=subprocess.DEVNULL)
    if p.wait() != 0:
        sys.exit(1)
    out = args[args.index("--out") + 1]
    lines = open(os.path.join(out, "images.jsonl")).read().splitlines(True)
    assert len(lines) == 2, lines
    open(os.path.join(out, "images.jsonl"), "w").write(lines[0] + lines[1][: len(lines[1]) // 2])
    open(os.path.join(out, "run.lock"), "w").write(f"{{p.pid}}\\n")
    os.kill(os.getppid(), signal.SIGKILL)
    time.sleep(60)
    sys.exit(1)
os.execv(REAL, [REAL, *args])
'''


def test_a_task_killed_mid_shard_is_retried_and_resumes_to_the_same_result(binary, cluster, dataset, single, tmp_path):
    mark = tmp_path / "first_attempt_killed"
    wrapper = tmp_path / "posemble-killed-once"
    wrapper.write_text(WRAPPER.format(python=sys.executable, real=binary, mark=str(mark)))
    wrapper.chmod(0o755)
    out = tmp_path / "job"
    r = distributed.infer_ray(dataset, out, 2, ENGINE, report_args=["--no-vsd"], posemble_bin=wrapper, max_retries=2)
    assert mark.exists(), "the first attempt of shard 1/2 ran and was killed"
    # The retry resumed: the first image from the killed attempt's line, the second (cut mid-write) run again.
    killed = r["shards"][1]["run"]
    assert (killed["images"], killed["images_resumed"], killed["images_run_now"]) == (2, 1, 1)
    assert r["shards"][0]["run"]["images_run_now"] == 2
    assert not (out / "shards" / "1" / "run.lock").exists()
    assert_same_run(single, r["merged"])
    assert_lines_are_the_shards(r["merged"], [out / "shards" / "0", out / "shards" / "1"])


def test_bad_arguments_and_a_failing_shard_raise_with_the_reason(binary, cluster, dataset, tmp_path):
    with pytest.raises(ValueError, match="num_shards"):
        distributed.infer_ray(dataset, tmp_path, 0, ENGINE, posemble_bin=binary)
    with pytest.raises(ValueError, match="--out is set by infer_ray"):
        distributed.infer_ray(dataset, tmp_path, 2, [*ENGINE, "--out", "x"], posemble_bin=binary)
    with pytest.raises(FileNotFoundError, match="posemble_bin"):
        distributed.infer_ray(dataset, tmp_path, 2, ENGINE, posemble_bin=tmp_path / "nothing")
    bad = [a if a != "3" else "1" for a in ENGINE]  # --members 1: the binary refuses it
    with pytest.raises(Exception, match="--members"):
        distributed.infer_ray(dataset, tmp_path, 2, bad, posemble_bin=binary, max_retries=0)
