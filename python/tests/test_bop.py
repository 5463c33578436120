"""posemble.pose_error against values with a closed form (a pure translation or rotation error of a non-symmetric
model) and posemble.bop_eval on a synthetic dataset: the true poses recall everything, far-off poses nothing."""

import math

import numpy as np
import posemble
import pytest
from conftest import LMO, read_json

MODEL = dict(model=LMO / "obj_000005.ply", models_info=LMO / "models_info.json", obj_id=5)
K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])


def rot_z(deg):
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])


def test_pose_error_closed_forms():
    r_gt, t_gt = np.diag([1.0, -1.0, -1.0]), np.array([10.0, -20.0, 900.0])
    same = posemble.pose_error(r_gt, t_gt, r_gt, t_gt, K, **MODEL)
    for k in ("mssd", "mspd", "add", "adi", "re_deg", "te"):
        assert same[k] == 0.0
    # A translation d changes every model point by d: MSSD = ADD = te = |d|, no rotation error.
    shifted = posemble.pose_error(r_gt, t_gt + [3.0, 4.0, 0.0], r_gt, t_gt, K, **MODEL)
    assert shifted["mssd"] == pytest.approx(5.0, abs=1e-9)
    assert shifted["add"] == pytest.approx(5.0, abs=1e-9)
    assert shifted["te"] == pytest.approx(5.0, abs=1e-12)
    assert shifted["re_deg"] == pytest.approx(0.0, abs=1e-6)
    assert 0.0 < shifted["adi"] <= 5.0 + 1e-9
    # A 10° rotation about the camera axis.
    turned = posemble.pose_error(rot_z(10) @ r_gt, t_gt, r_gt, t_gt, K, **MODEL)
    assert turned["re_deg"] == pytest.approx(10.0, abs=1e-9)
    # Gating: a centre one diameter (201.404 mm) away makes MSSD, ADD and ADI infinite.
    far = posemble.pose_error(r_gt, t_gt + [0.0, 0.0, 250.0], r_gt, t_gt, K, **MODEL)
    assert far["mssd"] == far["add"] == far["adi"] == math.inf


def test_pose_error_batches_and_vsd():
    r_gt, t_gt = np.diag([1.0, -1.0, -1.0]), np.array([10.0, -20.0, 900.0])
    r_est = np.stack([r_gt, rot_z(5) @ r_gt])
    t_est = np.stack([t_gt, t_gt + [2.0, 0.0, 0.0]])
    both = posemble.pose_error(r_est, t_est, np.stack([r_gt] * 2), np.stack([t_gt] * 2), K, **MODEL,
                               width=640, height=480)
    assert both["mssd"].shape == (2,) and both["vsd"].shape == (2, 10)
    one = posemble.pose_error(r_est[1], t_est[1], r_gt, t_gt, K, **MODEL)
    assert both["mssd"][1] == one["mssd"] and both["re_deg"][1] == one["re_deg"]
    # The same pose against a depth-less image (bop19 counts every pixel as visible): nothing is misaligned.
    np.testing.assert_array_equal(both["vsd"][0], np.zeros(10))
    with pytest.raises(ValueError, match="width: give width and height"):
        posemble.pose_error(r_gt, t_gt, r_gt, t_gt, K, **MODEL, width=160)


def write_results(path, rows):
    with open(path, "w") as f:
        f.write("scene_id,im_id,obj_id,score,R,t,time\n")
        for scene_id, im_id, obj_id, r, t in rows:
            rs = " ".join(repr(float(x)) for x in np.asarray(r).ravel())
            ts = " ".join(repr(float(x)) for x in t)
            f.write(f"{scene_id},{im_id},{obj_id},1.0,{rs},{ts},-1\n")


def gt_rows(root, offset=(0.0, 0.0, 0.0)):
    gt = read_json(root / "test" / "000001" / "scene_gt.json")
    return [
        (1, int(im), g["obj_id"], g["cam_R_m2c"], np.add(g["cam_t_m2c"], offset))
        for im, gs in gt.items()
        for g in gs
    ]


def test_bop_eval_true_poses_recall_everything(dataset, tmp_path):
    root, summary = dataset
    csv = tmp_path / "gt.csv"
    write_results(csv, gt_rows(root))
    rep = posemble.bop_eval(root, csv, vsd=False)
    assert rep["AR_MSSD"] == 1.0 and rep["AR_MSPD"] == 1.0
    assert rep["AR_VSD"] is None and rep["AR"] is None
    assert rep["counts"]["targets"] == summary["targets"]
    with_vsd = posemble.bop_eval(root, csv)
    assert with_vsd["AR_VSD"] == pytest.approx(1.0, abs=0.02)
    full = posemble.bop_eval(root, csv, vsd=False, full=True)
    assert len(full["estimates"]) == full["counts"]["evaluated"] > 0


def test_bop_eval_far_poses_recall_nothing(dataset, tmp_path):
    root, _ = dataset
    csv = tmp_path / "far.csv"
    write_results(csv, gt_rows(root, offset=(500.0, 0.0, 0.0)))
    rep = posemble.bop_eval(root, csv, vsd=False)
    assert rep["AR_MSSD"] == 0.0 and rep["AR_MSPD"] == 0.0
    full = posemble.bop_eval(root, csv, vsd=False, full=True)
    errs = [e for est in full["estimates"] for e in est["errors"].values()]
    assert errs and all(e["mssd"] == math.inf for e in errs)
    with pytest.raises(ValueError, match="split"):
        posemble.bop_eval(root, csv, vsd=False, domain="some")
