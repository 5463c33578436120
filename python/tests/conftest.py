"""Shared fixtures: the repository's small models, one tiny synthetic BOP dataset, and one small SIMULATED engine
(3 members, 48 px crops, 200 hypotheses), built once per session so the suite stays quick on a CPU Vulkan driver."""

import json
import os
import pathlib

import numpy as np
import pytest

# Mesa's WSI probe warns without it (scripts/env.sh sets it for the README commands too).
os.environ.setdefault("XDG_RUNTIME_DIR", f"/tmp/xdg-{os.getuid()}")
pathlib.Path(os.environ["XDG_RUNTIME_DIR"]).mkdir(mode=0o700, exist_ok=True)

import posemble  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parents[2]
PARTS = REPO / "assets" / "models" / "tless_like"
LMO = REPO / "assets" / "models" / "lmo"

# Small settings shared by the engine and estimate_from_outputs (the estimator keys must agree for equality).
ESTIMATOR = dict(quick=True, seed=7, hypotheses=200, refine_logz_samples=256)
ENGINE_CONFIG = dict(ESTIMATOR, res_px=48, surface_samples=1500, keep_debug=True)
SIMULATED = dict(members=3, sigma=0.1, outliers=0.05, seed=7)
IMAGE_SIZE = (160, 120)  # width, height


@pytest.fixture(scope="session")
def dataset(tmp_path_factory):
    """A synthetic BOP test split of the three T-LESS-like parts: 1 scene × 2 images, 160×120 px."""
    out = tmp_path_factory.mktemp("synth")
    w, h = IMAGE_SIZE
    k = [[200.0, 0.0, 80.0], [0.0, 200.0, 60.0], [0.0, 0.0, 1.0]]
    summary = posemble.synth_dataset(
        PARTS, out, scenes=1, images_per_scene=2, seed=3, width=w, height=h, K=k, objects_per_image=(2, 3)
    )
    return out, summary


@pytest.fixture(scope="session")
def engine():
    """The small SIMULATED engine over the three parts."""
    return posemble.Engine(PARTS, simulated=SIMULATED, config=ENGINE_CONFIG)


@pytest.fixture(scope="session")
def scene():
    """One synthetic image in memory with its GT, and GT detections (visible boxes, true poses)."""
    w, h = IMAGE_SIZE
    k = np.array([[200.0, 0.0, 80.0], [0.0, 200.0, 60.0], [0.0, 0.0, 1.0]])
    img = posemble.synth(PARTS, width=w, height=h, K=k, objects_per_image=(2, 2), seed=11)
    dets = [
        dict(obj_id=o["obj_id"], bbox_xywh=o["bbox_visib"], score=1.0, R_gt=o["R"], t_gt=o["t"])
        for o in img["objects"]
        if o["px_count_visib"] > 50
    ]
    assert dets, "the synthetic image shows no object"
    return img, k, dets


@pytest.fixture(scope="session")
def estimates(engine, scene):
    """The engine's estimate of the scene (debug data kept)."""
    img, k, dets = scene
    return engine.estimate(img["rgb"], k, dets)


def read_json(path):
    """A JSON file."""
    with open(path) as f:
        return json.load(f)
