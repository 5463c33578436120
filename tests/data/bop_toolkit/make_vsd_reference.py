#!/usr/bin/env python3
"""Writes vsd_reference.json (and synthetic_wall_depth.png): bop_toolkit's own VSD, ADD, ADI and MSSD on a few
plain cases, the reference tests/it/toolkit_equality.rs compares posemble with.

Needs bop_toolkit on PYTHONPATH (thodan/bop_toolkit @ cea62d6; only `bop_toolkit_lib/` is used) and numpy, scipy,
pypng, imageio, PyOpenGL and vispy. VSD runs `pose_error.vsd` with the toolkit's vispy renderer (the default of
`eval_calc_errors.py`), headless on Mesa: PYOPENGL_PLATFORM=egl EGL_PLATFORM=surfaceless. Run from the repository
root:

    EGL_PLATFORM=surfaceless PYTHONPATH=/path/to/bop_toolkit python tests/data/bop_toolkit/make_vsd_reference.py

Settings are BOP19's: delta = 15 mm, taus = np.arange(0.05, 0.51, 0.05), normalized by the models_info diameter,
step cost. The test depth image is read as `eval_calc_errors.py` reads it (inout.load_depth · depth_scale).
"""

import json
import os
import sys

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("EGL_PLATFORM", "surfaceless")

import numpy as np
import OpenGL.GL as gl
import png
import scipy
import vispy
from bop_toolkit_lib import inout, misc, pose_error
from bop_toolkit_lib.rendering import renderer

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.normpath(os.path.join(HERE, "..", "..", ".."))
W, H = 640, 480
DELTA = 15.0
TAUS = list(np.arange(0.05, 0.51, 0.05))


def rel(p):
    return os.path.relpath(p, ROOT)


def rotvec(v):
    """Rodrigues: rotation matrix of the rotation vector v (rad)."""
    v = np.asarray(v, np.float64)
    th = np.linalg.norm(v)
    if th == 0.0:
        return np.eye(3)
    k = v / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx.dot(kx)


def main():
    lmo_scene = os.path.join(ROOT, "tests/data/lmo/test/000002")
    cam = inout.load_scene_camera(os.path.join(lmo_scene, "scene_camera.json"))[3]
    gts = inout.load_scene_gt(os.path.join(lmo_scene, "scene_gt.json"))[3]
    gt5 = [g for g in gts if g["obj_id"] == 5][0]
    K_lmo = cam["cam_K"]
    lmo_depth = os.path.join(lmo_scene, "depth/000003.png")

    tless_ply = os.path.join(ROOT, "assets/models/tless_like/obj_000001.ply")
    tless_info = os.path.join(ROOT, "assets/models/tless_like/models_info.json")
    lmo_ply = os.path.join(ROOT, "assets/models/lmo/obj_000005.ply")
    lmo_info = os.path.join(ROOT, "assets/models/lmo/models_info.json")

    # Synthetic test depth: a wall at 700 mm with a 40 × 60 px box at 560 mm in front of part of the object.
    K_syn = np.array([[600.0, 0.0, 319.7], [0.0, 605.0, 240.3], [0.0, 0.0, 1.0]])
    wall = np.full((H, W), 700, np.uint16)
    wall[200:260, 330:370] = 560
    wall_path = os.path.join(HERE, "synthetic_wall_depth.png")
    with open(wall_path, "wb") as f:
        png.Writer(W, H, greyscale=True, bitdepth=16, compression=9).write(f, wall.tolist())

    R_syn = rotvec([0.4, -0.7, 0.2])
    t_syn = np.array([[12.0], [-8.0], [600.0]])

    cases = [
        ("lmo_obj5_gt_vs_itself", lmo_ply, lmo_info, 5, K_lmo, lmo_depth, cam["depth_scale"],
         gt5["cam_R_m2c"], gt5["cam_t_m2c"], gt5["cam_R_m2c"], gt5["cam_t_m2c"]),
        ("lmo_obj5_shift_2mm_rot_1deg", lmo_ply, lmo_info, 5, K_lmo, lmo_depth, cam["depth_scale"],
         rotvec(np.radians(1.0) * np.array([0.6, 0.0, 0.8])).dot(gt5["cam_R_m2c"]),
         gt5["cam_t_m2c"] + np.array([[2.0], [-1.0], [1.5]]), gt5["cam_R_m2c"], gt5["cam_t_m2c"]),
        ("lmo_obj5_shift_12mm_rot_6deg", lmo_ply, lmo_info, 5, K_lmo, lmo_depth, cam["depth_scale"],
         rotvec(np.radians(6.0) * np.array([0.0, 0.6, -0.8])).dot(gt5["cam_R_m2c"]),
         gt5["cam_t_m2c"] + np.array([[-9.0], [6.0], [5.0]]), gt5["cam_R_m2c"], gt5["cam_t_m2c"]),
        ("tless_like_obj1_wall_occluder", tless_ply, tless_info, 1, K_syn, wall_path, 1.0,
         rotvec([0.02, 0.03, -0.05]).dot(R_syn), t_syn + np.array([[1.5], [1.0], [-2.0]]), R_syn, t_syn),
        ("tless_like_obj1_no_depth", tless_ply, tless_info, 1, K_syn, None, 1.0,
         rotvec([0.0, 0.05, 0.0]).dot(R_syn), t_syn + np.array([[-1.0], [0.5], [3.0]]), R_syn, t_syn),
    ]

    ren = renderer.create_renderer(W, H, renderer_type="vispy", mode="depth")
    added = {}
    out_cases = []
    for name, ply, info_path, obj_id, K, depth_path, depth_scale, R_e, t_e, R_g, t_g in cases:
        key = (ply, obj_id)
        if key not in added:
            rid = len(added) + 1
            ren.add_object(rid, ply)
            added[key] = rid
        info = inout.load_json(info_path, keys_to_int=True)[obj_id]
        diameter = info["diameter"]
        if depth_path is None:
            depth = np.zeros((H, W), np.float32)
        else:
            depth = inout.load_depth(depth_path)
            depth *= depth_scale
        R_e, t_e = np.asarray(R_e, np.float64), np.asarray(t_e, np.float64).reshape(3, 1)
        R_g, t_g = np.asarray(R_g, np.float64), np.asarray(t_g, np.float64).reshape(3, 1)
        e_vsd = pose_error.vsd(R_e, t_e, R_g, t_g, depth, K, DELTA, TAUS, True, diameter, ren, added[key], "step")
        case = {
            "name": name,
            "model": rel(ply),
            "models_info": rel(info_path),
            "obj_id": obj_id,
            "K": K.reshape(-1).tolist(),
            "width": W,
            "height": H,
            "depth": None if depth_path is None else rel(depth_path),
            "depth_scale": depth_scale,
            "R_est": R_e.reshape(-1).tolist(),
            "t_est": t_e.reshape(-1).tolist(),
            "R_gt": R_g.reshape(-1).tolist(),
            "t_gt": t_g.reshape(-1).tolist(),
            "diameter": diameter,
            "vsd": [float(e) for e in e_vsd],
        }
        if name.startswith("lmo_"):
            # posemble reads vertices as f32 (as the toolkit's renderers do); the point errors use the same values.
            pts = inout.load_ply(ply)["pts"].astype(np.float32).astype(np.float64)
            syms = misc.get_symmetry_transformations(info, 0.01)
            case["add"] = float(pose_error.add(R_e, t_e, R_g, t_g, pts))
            case["adi"] = float(pose_error.adi(R_e, t_e, R_g, t_g, pts))
            case["mssd"] = float(pose_error.mssd(R_e, t_e, R_g, t_g, pts, syms))
        out_cases.append(case)
        print(name, ["%.6f" % e for e in e_vsd], file=sys.stderr)

    doc = {
        "source": "bop_toolkit @ cea62d6 (thodan/bop_toolkit, MIT): pose_error.vsd/add/adi/mssd, vispy renderer",
        "made_by": "tests/data/bop_toolkit/make_vsd_reference.py",
        "gl_renderer": gl.glGetString(gl.GL_RENDERER).decode(),
        "versions": {"numpy": np.__version__, "scipy": scipy.__version__, "vispy": vispy.__version__},
        "delta_mm": DELTA,
        "taus": [float(t) for t in TAUS],
        "normalized_by_diameter": True,
        "cases": out_cases,
    }
    with open(os.path.join(HERE, "vsd_reference.json"), "w") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
