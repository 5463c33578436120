"""Bad input raises with the argument or file and field named: wrong dtype, wrong shape, NaN K, unknown keys,
missing files (OSError), and no GPU adapter (posemble.GpuError); non-contiguous arrays are accepted."""

import os
import subprocess
import sys

import numpy as np
import posemble
import pytest
from conftest import ESTIMATOR, PARTS


@pytest.fixture(scope="module")
def outputs(engine, estimates):
    """Valid estimate_from_outputs arguments from the engine's first detection."""
    r = estimates[0]
    s = engine.surface(r["obj_id"])
    return dict(
        queries=r["debug"]["queries"],
        mask_logits=r["debug"]["mask_logits"],
        keys=s["keys"],
        points_mm=s["points_mm"],
        normals=s["normals"],
        K_crop=r["K_crop"],
        diameter_mm=50.0,
        config=ESTIMATOR,
    )


def test_image_dtype_and_shape(engine, scene):
    img, k, dets = scene
    with pytest.raises(ValueError, match=r"image: expected dtype uint8, got float32"):
        engine.estimate(img["rgb"].astype(np.float32), k, dets)
    with pytest.raises(ValueError, match=r"image: expected shape \(H, W, 3\), got \(120, 160\)"):
        engine.estimate(img["rgb"][..., 0], k, dets)


def test_nan_k_names_k(engine, scene):
    img, k, dets = scene
    bad = k.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match=r"^K: invalid"):
        engine.estimate(img["rgb"], bad, dets)
    with pytest.raises(ValueError, match=r"K: expected shape \(3, 3\), got \(2, 3\)"):
        engine.estimate(img["rgb"], k[:2], dets)


def test_non_contiguous_image_and_k_are_accepted(engine, scene):
    img, k, dets = scene
    a = engine.estimate(img["rgb"], k, dets[:1], frame_id=9)
    wide = np.zeros((img["rgb"].shape[0], img["rgb"].shape[1] * 2, 3), np.uint8)
    wide[:, ::2] = img["rgb"]
    view = wide[:, ::2]
    assert not view.flags["C_CONTIGUOUS"]
    b = engine.estimate(view, np.asfortranarray(k), dets[:1], frame_id=9)
    np.testing.assert_array_equal(a[0]["t"], b[0]["t"])


def test_detections_are_checked(engine, scene):
    img, k, dets = scene
    with pytest.raises(ValueError, match=r'detections\[0\]\["obj_id"\]: missing'):
        engine.estimate(img["rgb"], k, [dict(bbox_xywh=[0, 0, 5, 5])])
    with pytest.raises(ValueError, match=r'detections\[0\]\["bbox"\]: unknown key'):
        engine.estimate(img["rgb"], k, [dict(obj_id=1, bbox=[0, 0, 5, 5])])
    with pytest.raises(ValueError, match=r'detections\[0\]\["bbox_xywh"\]: expected shape \(4,\)'):
        engine.estimate(img["rgb"], k, [dict(obj_id=1, bbox_xywh=[0, 0, 5])])
    with pytest.raises(ValueError, match=r"detections\[0\]\[\"R_gt\"\]: invalid"):
        engine.estimate(img["rgb"], k, [dict(dets[0], R_gt=2 * np.eye(3))])


def test_engine_settings_are_checked():
    with pytest.raises(ValueError, match=r'config\["hypothesis"\]: unknown key'):
        posemble.Engine(PARTS, simulated=dict(members=2), config=dict(hypothesis=5))
    with pytest.raises(ValueError, match=r'config\["refine"\]: expected a bool, got str'):
        posemble.Engine(PARTS, simulated=dict(members=2), config=dict(refine="yes"))
    with pytest.raises(ValueError, match=r'simulated\["sigmas"\]: unknown key'):
        posemble.Engine(PARTS, simulated=dict(sigmas=1.0))
    with pytest.raises(ValueError, match="simulated sigma"):
        posemble.Engine(PARTS, simulated=dict(members=2, sigma=-1.0))
    with pytest.raises(ValueError, match=r"crop resolution: 0 px"):
        posemble.Engine(PARTS, simulated=dict(members=2), config=dict(res_px=0))
    with pytest.raises(ValueError, match="either weights"):
        posemble.Engine(PARTS)


def test_missing_files_raise_oserror_naming_the_file(tmp_path):
    missing = tmp_path / "no_models"
    with pytest.raises(FileNotFoundError, match="no_models"):
        posemble.Engine(missing, simulated=dict(members=2))
    with pytest.raises(OSError, match="nothing.csv"):
        posemble.bop_eval(tmp_path, tmp_path / "nothing.csv", vsd=False)


def test_malformed_file_names_file_and_field(tmp_path):
    (tmp_path / "models_info.json").write_text('{"1": {"diameter": "big"}}')
    with pytest.raises(ValueError, match=r"models_info.json: 1.diameter|models_info.json.*diameter"):
        posemble.pose_error(np.eye(3), [0, 0, 500], np.eye(3), [0, 0, 500], np.eye(3),
                            model=PARTS / "obj_000001.ply", models_info=tmp_path / "models_info.json", obj_id=1)


def test_outputs_dtype_and_shapes(outputs):
    with pytest.raises(ValueError, match=r"queries: expected dtype float32, got float64"):
        posemble.estimate_from_outputs(**dict(outputs, queries=outputs["queries"].astype(np.float64)))
    with pytest.raises(ValueError, match=r"queries: expected shape \(members, res, res, 12\), got \(3, 48, 48, 11\)"):
        posemble.estimate_from_outputs(**dict(outputs, queries=outputs["queries"][..., :11]))
    with pytest.raises(ValueError, match=r"mask_logits: expected shape \(members, 48, 48\)"):
        posemble.estimate_from_outputs(**dict(outputs, mask_logits=outputs["mask_logits"][:, :40]))
    with pytest.raises(ValueError, match=r"keys: expected shape \(members, 1500, 12\)"):
        posemble.estimate_from_outputs(**dict(outputs, keys=outputs["keys"][:, :10]))
    with pytest.raises(ValueError, match=r"keys: 2 members, but queries has 3"):
        posemble.estimate_from_outputs(**dict(outputs, keys=outputs["keys"][:2]))
    with pytest.raises(ValueError, match=r"normals: expected shape \(1500, 3\)"):
        posemble.estimate_from_outputs(**dict(outputs, normals=outputs["normals"][:5]))
    bad = outputs["K_crop"].copy()
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"^K_crop: invalid"):
        posemble.estimate_from_outputs(**dict(outputs, K_crop=bad))
    q = outputs["queries"].copy()
    q[1, 3, 4, 5] = np.inf
    with pytest.raises(ValueError, match=r"member 1: invalid network output: non-finite value"):
        posemble.estimate_from_outputs(**dict(outputs, queries=q))
    k = outputs["keys"].copy()
    k[2, 7, 1] = np.nan
    with pytest.raises(ValueError, match=r"member 2 keys\[7, 1\]: not finite"):
        posemble.estimate_from_outputs(**dict(outputs, keys=k))
    with pytest.raises(ValueError, match=r"diameter_mm: -1 is not a length > 0"):
        posemble.estimate_from_outputs(**dict(outputs, diameter_mm=-1.0))
    with pytest.raises(ValueError, match=r'config\["res_px"\]: unknown key'):
        posemble.estimate_from_outputs(**dict(outputs, config=dict(res_px=32)))
    with pytest.raises(ValueError, match="refinement and depth refinement render the object"):
        posemble.estimate_from_outputs(**dict(outputs, config=dict(ESTIMATOR, refine=True)))


def test_gpu_error_when_no_adapter_matches():
    assert issubclass(posemble.GpuError, RuntimeError)
    env = dict(os.environ, POSEMBLE_ADAPTER="no-such-adapter-anywhere")
    code = "import posemble\ntry:\n    posemble.adapter()\nexcept posemble.GpuError as e:\n    print('GpuError:', e)\n"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.stdout.startswith("GpuError: no GPU adapter"), out.stdout + out.stderr
