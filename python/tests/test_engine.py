"""posemble.Engine on a tiny synthetic image with the SIMULATED source: result layout, accuracy against the true
poses, reasons, the surface accessors, the GIL released during the work, and determinism across threads."""

import threading

import numpy as np
import posemble
import pytest
from conftest import PARTS, SIMULATED

REPRESENTATIONS = {"rotation_matrix": 9, "quaternion": 4, "euler_xyz": 3, "rotvec": 3, "translation": 3}


def test_version_is_the_crates():
    cargo = (PARTS.parents[2] / "python" / "Cargo.toml").read_text()
    version = next(line.split('"')[1] for line in cargo.splitlines() if line.startswith("version"))
    assert posemble.__version__ == version


def test_engine_properties(engine):
    assert engine.members == SIMULATED["members"]
    assert engine.object_ids == [1, 2, 3]
    assert engine.source == "SIMULATED"


def test_estimate_gives_member_poses_mean_and_std(scene, estimates):
    img, _, dets = scene
    assert len(estimates) == len(dets)
    for det, r, gt in zip(dets, estimates, [o for o in img["objects"] if o["px_count_visib"] > 50]):
        assert r["obj_id"] == det["obj_id"] and r["reason"] is None
        n = len(r["member_ids"])
        assert n == SIMULATED["members"]
        assert r["R"].shape == (n, 3, 3) and r["R"].dtype == np.float64
        assert r["t"].shape == (n, 3) and r["scores"].shape == (n,)
        # Member poses are rotations (projected onto SO(3)).
        for rot in r["R"]:
            np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-9)
            assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-9)
        # The ensemble mean is near the truth the simulated source rendered (σ = 0.1: a few mm).
        assert np.linalg.norm(r["mean"]["t"] - gt["t"]) < 15.0
        assert set(r["std"]) == set(REPRESENTATIONS)
        for rep, k in REPRESENTATIONS.items():
            assert r["std"][rep].shape == (k,) and np.all(r["std"][rep] >= 0)
            assert r["mean_components"][rep].shape == (k,)
        # The mean translation is the members' mean (ddof 0): an identity, not a tolerance.
        np.testing.assert_allclose(r["mean"]["t"], r["t"].mean(axis=0), rtol=0, atol=1e-9)
        np.testing.assert_allclose(r["std"]["translation"], r["t"].std(axis=0), rtol=0, atol=1e-9)
        assert r["K_crop"].shape == (3, 3) and isinstance(r["detection_id"], int)
        t = r["timings"]
        assert t["total_s"] > 0 and t["gpu"]["submissions"] > 0
        for m in r["members"]:
            assert m["counts"]["sampled"] == 200 and m["reason"] is None
        dbg = r["debug"]
        assert dbg["queries"].shape == (3, 48, 48, 12) and dbg["queries"].dtype == np.float32
        assert dbg["mask_logits"].shape == (3, 48, 48) and dbg["crop_rgb"].shape == (48, 48, 3)


def test_a_detection_that_cannot_run_gets_a_reason(engine, scene):
    img, k, dets = scene
    bad = [dict(dets[0], bbox_xywh=[10, 10, 0, 5]), dict(obj_id=9, bbox_xywh=[10, 10, 20, 20])]
    res = engine.estimate(img["rgb"], k, bad)
    assert "width or height <= 0" in res[0]["reason"]
    assert "obj_id 9 is not one of the engine's objects" in res[1]["reason"]
    for r in res:
        assert r["R"].shape == (0, 3, 3) and r["mean"] is None and r["std"] is None and r["members"] == []


def test_surface_and_member_keys(engine):
    s = engine.surface(1)
    m = s["points_mm"].shape[0]
    assert m == 1500 and s["normals"].shape == (m, 3) and s["keys"].shape == (3, m, 12)
    assert s["diameter_mm"] == pytest.approx(76.32168761236873)
    np.testing.assert_allclose(np.linalg.norm(s["normals"], axis=1), 1.0, atol=1e-5)
    # The key function at the samples gives the engine's keys of them.
    for member in range(3):
        k = engine.member_keys(1, member, s["points_mm"][:100])
        assert k.shape == (100, 12) and k.dtype == np.float32
        np.testing.assert_array_equal(k, s["keys"][member, :100])
    with pytest.raises(ValueError, match="obj_id: 8 is not one of the engine's objects"):
        engine.surface(8)


def test_the_gil_is_released_while_the_engine_works(engine, scene):
    img, k, dets = scene
    done = threading.Event()

    def work():
        engine.estimate(img["rgb"], k, dets, frame_id=5)
        done.set()

    th = threading.Thread(target=work)
    th.start()
    spins = 0
    while not done.is_set():
        spins += 1  # Python bytecode: runs only while the worker does not hold the GIL.
    th.join()
    assert spins > 10_000


def test_same_seed_same_poses_across_threads(engine, scene):
    img, k, dets = scene
    out = [None, None]

    def work(i):
        out[i] = engine.estimate(img["rgb"], k, dets, frame_id=3)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for a, b in zip(*out):
        np.testing.assert_array_equal(a["R"], b["R"])
        np.testing.assert_array_equal(a["t"], b["t"])


def test_depth_refinement_with_the_rendered_depth(scene):
    img, k, dets = scene
    eng = posemble.Engine(
        PARTS, simulated=SIMULATED, config=dict(quick=True, res_px=48, surface_samples=800, hypotheses=100,
                                                refine=False, depth_refine=True, seed=1)
    )
    res = eng.estimate(img["rgb"], k, dets[:1], depth=img["depth_mm"])
    for m in res[0]["members"]:
        assert m["depth_refined"] is not None or m["depth_note"] is not None
    assert res[0]["mean"] is not None
