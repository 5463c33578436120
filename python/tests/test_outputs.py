"""posemble.estimate_from_outputs: on the engine's own member outputs (its debug data), surface and keys it gives
the engine's poses exactly; a diameter alone gives the unrefined hypotheses; SurfEmb's channels-first outputs go
in transposed (non-contiguous) unchanged."""

import numpy as np
import posemble
import pytest
from conftest import ESTIMATOR, PARTS


def run(engine, r, **kw):
    """estimate_from_outputs on detection result r's debug outputs and the engine's surface of its object."""
    s = engine.surface(r["obj_id"])
    o = r["obj_id"]
    args = dict(
        mesh=PARTS / f"obj_{o:06d}.ply",
        models_info=PARTS / "models_info.json",
        obj_id=o,
        key_fn=lambda member, pts: engine.member_keys(o, member, pts),
        detection_id=r["detection_id"],
        config=ESTIMATOR,
    )
    args.update(kw)
    q = args.pop("queries", r["debug"]["queries"])
    return posemble.estimate_from_outputs(
        q, r["debug"]["mask_logits"], s["keys"], s["points_mm"], s["normals"], r["K_crop"], **args
    )


def test_outputs_reproduce_the_engine_exactly(engine, estimates):
    for r in estimates:
        out = run(engine, r)
        assert out["reason"] is None and out["detection_id"] == r["detection_id"]
        np.testing.assert_array_equal(out["member_ids"], r["member_ids"])
        np.testing.assert_array_equal(out["R"], r["R"])
        np.testing.assert_array_equal(out["t"], r["t"])
        np.testing.assert_array_equal(out["scores"], r["scores"])
        for a, b in zip(out["members"], r["members"]):
            np.testing.assert_array_equal(a["pose"]["R"], b["pose"]["R"])
            np.testing.assert_array_equal(a["refined"]["t"], b["refined"]["t"])
            assert a["counts"] == b["counts"]
        np.testing.assert_array_equal(out["mean"]["R"], r["mean"]["R"])
        for rep in r["std"]:
            np.testing.assert_array_equal(out["std"][rep], r["std"][rep])
        assert out["timings"]["batch_s"] > 0


def test_a_diameter_alone_gives_the_unrefined_hypotheses(engine, estimates):
    r = estimates[0]
    out = run(engine, r, mesh=None, models_info=None, obj_id=None, key_fn=None, diameter_mm=76.32168761236873)
    for a, b in zip(out["members"], r["members"]):
        assert a["refined"] is None
        np.testing.assert_array_equal(a["pose"]["R"], b["pose"]["R"])
        np.testing.assert_array_equal(a["pose"]["t"], b["pose"]["t"])
        assert a["score"] == b["score"]
    # Final poses are the hypotheses (projected onto SO(3)).
    np.testing.assert_allclose(out["t"], np.stack([m["pose"]["t"] for m in r["members"]]), atol=1e-12)
    assert out["mean"] is not None


def test_channels_first_outputs_transposed_are_accepted(engine, estimates):
    r = estimates[0]
    chw = np.ascontiguousarray(r["debug"]["queries"].transpose(0, 3, 1, 2))  # what a PyTorch model gives
    view = chw.transpose(0, 2, 3, 1)
    assert not view.flags["C_CONTIGUOUS"]
    a = run(engine, r, queries=view, key_fn=None, config=dict(ESTIMATOR, refine=False))
    b = run(engine, r, key_fn=None, config=dict(ESTIMATOR, refine=False))
    np.testing.assert_array_equal(a["R"], b["R"])
    np.testing.assert_array_equal(a["t"], b["t"])
    # A list per member is the same as the stacked array.
    c = run(engine, r, queries=list(r["debug"]["queries"]), key_fn=None, config=dict(ESTIMATOR, refine=False))
    np.testing.assert_array_equal(c["t"], b["t"])


def test_refinement_needs_a_key_function(engine, estimates):
    with pytest.raises(ValueError, match="refinement needs keys of the rendered visible surface"):
        run(engine, estimates[0], key_fn=None, config=dict(ESTIMATOR, refine=True))


def test_a_failing_key_function_raises_its_own_error(engine, estimates):
    def broken(member, pts):
        raise KeyError("no key net here")

    with pytest.raises(KeyError, match="no key net here"):
        run(engine, estimates[0], key_fn=broken)
    with pytest.raises(ValueError, match=r"key_fn\(member=0\) result: expected shape \(\d+, 12\)"):
        run(engine, estimates[0], key_fn=lambda m, p: np.zeros((len(p), 11), np.float32))
