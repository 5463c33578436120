"""posemble.synth / synth_dataset / render: the in-memory image is the dataset writer's, its GT info follows
from its masks, and a box rendered face-on has the depth and silhouette its size and K give."""

import numpy as np
import posemble
import pytest
from conftest import IMAGE_SIZE, PARTS, read_json


def test_synth_is_deterministic_and_self_consistent():
    a = posemble.synth(PARTS, width=96, height=64, seed=5)
    b = posemble.synth(PARTS, width=96, height=64, seed=5)
    assert a["rgb"].shape == (64, 96, 3) and a["rgb"].dtype == np.uint8
    assert a["depth_mm"].shape == (64, 96) and a["depth_mm"].dtype == np.float32
    np.testing.assert_array_equal(a["rgb"], b["rgb"])
    np.testing.assert_array_equal(a["depth_mm"], b["depth_mm"])
    for o in a["objects"]:
        vis, full = o["mask_visib"], o["mask"]
        assert vis.dtype == np.bool_ and vis.shape == (64, 96)
        assert not np.any(vis & ~full)
        assert o["px_count_visib"] == np.count_nonzero(vis)
        if o["px_count_visib"]:
            ys, xs = np.nonzero(vis)
            assert o["bbox_visib"] == [xs.min(), ys.min(), xs.max() - xs.min(), ys.max() - ys.min()]


def test_synth_is_the_datasets_image(dataset):
    root, summary = dataset
    w, h = IMAGE_SIZE
    k = [[200.0, 0.0, 80.0], [0.0, 200.0, 60.0], [0.0, 0.0, 1.0]]
    gt = read_json(root / "test" / "000001" / "scene_gt.json")
    assert summary["images"] == 2 and summary["scenes"] == 1
    for im_id in (1, 2):
        img = posemble.synth(PARTS, width=w, height=h, K=k, objects_per_image=(2, 3), seed=3, scene_id=1,
                             im_id=im_id)
        entries = gt[str(im_id)]
        assert [o["obj_id"] for o in img["objects"]] == [g["obj_id"] for g in entries]
        for o, g in zip(img["objects"], entries):
            np.testing.assert_allclose(o["R"].ravel(), g["cam_R_m2c"], atol=1e-9)
            np.testing.assert_allclose(o["t"], g["cam_t_m2c"], atol=1e-6)


def test_render_a_box_face_on():
    # obj 1 is a 60 × 40 × 25 mm box centred at the origin: face-on at 500 mm its front face is at z = 487.5 mm.
    k = np.array([[300.0, 0.0, 64.0], [0.0, 300.0, 48.0], [0.0, 0.0, 1.0]])
    out = posemble.render(str(PARTS / "obj_000001.ply"), np.eye(3), [0.0, 0.0, 500.0], k, 128, 96)
    assert out["depth_mm"][48, 64] == pytest.approx(487.5, abs=1e-3)
    np.testing.assert_allclose(out["xyz_mm"][48, 64], [0.0, 0.0, -12.5], atol=0.5)
    area = np.count_nonzero(out["mask"])
    assert area == pytest.approx((300 * 60 / 487.5) * (300 * 40 / 487.5), rel=0.05)
    np.testing.assert_array_equal(out["instance"] != 0, out["mask"])
    assert out["rgb"].shape == (96, 128, 3) and np.all(out["depth_mm"][~out["mask"]] == 0)
    # Two meshes: instance ids 1 and 2, the nearer one in front.
    two = posemble.render([PARTS / "obj_000001.ply", PARTS / "obj_000002.ply"], np.stack([np.eye(3)] * 2),
                          [[0.0, 0.0, 500.0], [0.0, 0.0, 300.0]], k, 128, 96)
    assert two["instance"][48, 64] == 2
    with pytest.raises(ValueError, match="R: 1 poses for 2 meshes"):
        posemble.render([PARTS / "obj_000001.ply"] * 2, np.eye(3), [0, 0, 500], k, 128, 96)
    with pytest.raises(ValueError, match="behind the camera"):
        posemble.render(PARTS / "obj_000001.ply", np.eye(3), [0, 0, -500], k, 128, 96)
