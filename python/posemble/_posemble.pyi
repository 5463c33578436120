"""Type stubs of posemble's native module (PyO3). Arrays are NumPy ndarrays; lengths in mm, angles in rad."""

from os import PathLike
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, TypedDict, Union

import numpy as np
import numpy.typing as npt

__version__: str

_Path = Union[str, "PathLike[str]"]
_F32 = npt.NDArray[np.float32]
_F64 = npt.NDArray[np.float64]
_ArrayLike = npt.ArrayLike

class GpuError(RuntimeError):
    """A GPU operation failed, or no GPU adapter (Vulkan driver) was found."""

class PoseDict(TypedDict):
    R: _F64
    t: _F64

class Detection(TypedDict, total=False):
    obj_id: int
    bbox_xywh: _ArrayLike
    score: float
    R_gt: _ArrayLike
    t_gt: _ArrayLike

class MemberEstimate(TypedDict):
    member: int
    pose: Optional[PoseDict]
    score: float
    refined: Optional[PoseDict]
    depth_refined: Optional[PoseDict]
    counts: Dict[str, int]
    reason: Optional[str]
    refine_note: Optional[str]
    depth_note: Optional[str]
    refine_report: Optional[Dict[str, Any]]

class Estimate(TypedDict):
    R: _F64
    t: _F64
    member_ids: npt.NDArray[np.int64]
    scores: _F64
    members: List[MemberEstimate]
    mean: Optional[PoseDict]
    std: Optional[Dict[str, _F64]]
    mean_components: Optional[Dict[str, _F64]]
    reference_member: Optional[int]
    reason: Optional[str]
    detection_id: Optional[int]
    timings: Dict[str, Any]

class DetectionEstimate(Estimate):
    obj_id: int
    bbox_xywh: _F64
    score: float
    K_crop: Optional[_F64]
    debug: Optional[Dict[str, Any]]

class Engine:
    """The ensemble engine: crops, member outputs (trained SurfEmb networks or the simulated source),
    hypotheses, refinement and ensemble statistics for RGB(-D) images."""

    def __init__(
        self,
        models_dir: _Path,
        weights: Optional[Sequence[_Path]] = None,
        simulated: Optional[Dict[str, Any]] = None,
        config: Optional[Dict[str, Any]] = None,
        object_ids: Optional[Sequence[int]] = None,
        nets_backend: str = "auto",
        rotation_ensemble: bool = False,
    ) -> None: ...
    def estimate(
        self,
        image: npt.NDArray[np.uint8],
        K: _ArrayLike,
        detections: Sequence[Detection],
        depth: Optional[_F32] = None,
        frame_id: int = 0,
    ) -> List[DetectionEstimate]:
        """Runs the ensemble on one image; one dict per detection, in input order."""
    def surface(self, obj_id: int) -> Dict[str, Any]:
        """The engine's surface of one object: points_mm, normals, keys (members, m, 12), diameter_mm."""
    def member_keys(self, obj_id: int, member: int, points_mm: _F32) -> _F32:
        """Member `member`'s keys (n, 12) of model-frame points (n, 3)."""
    @property
    def members(self) -> int:
        """Members in the ensemble."""
    @property
    def object_ids(self) -> List[int]:
        """The obj_ids the engine can estimate."""
    @property
    def source(self) -> str:
        """"networks" or "SIMULATED"."""

def estimate_from_outputs(
    queries: Union[_F32, Sequence[_F32]],
    mask_logits: Union[_F32, Sequence[_F32]],
    keys: Union[_F32, Sequence[_F32]],
    points_mm: _F32,
    normals: _F32,
    K_crop: _ArrayLike,
    *,
    mesh: Optional[_Path] = None,
    models_info: Optional[_Path] = None,
    obj_id: Optional[int] = None,
    diameter_mm: Optional[float] = None,
    key_fn: Optional[Callable[[int, _F32], _F32]] = None,
    depth: Optional[_F32] = None,
    detection_id: int = 0,
    config: Optional[Dict[str, Any]] = None,
) -> Estimate:
    """Runs the pose estimator and the ensemble statistics on your own network outputs for one detection."""

def bop_eval(
    dataset: _Path,
    results_csv: _Path,
    *,
    split: str = "test",
    domain: str = "all",
    vsd: bool = True,
    vsd_delta_mm: float = 15.0,
    targets: Optional[_Path] = None,
    models: Optional[_Path] = None,
    full: bool = False,
) -> Dict[str, Any]:
    """BOP19 evaluation of a results CSV on a BOP dataset: the summary, or the whole report with full=True."""

def pose_error(
    R_est: _ArrayLike,
    t_est: _ArrayLike,
    R_gt: _ArrayLike,
    t_gt: _ArrayLike,
    K: _ArrayLike,
    *,
    model: _Path,
    models_info: _Path,
    obj_id: int,
    width: Optional[int] = None,
    height: Optional[int] = None,
    depth_mm: Optional[_F32] = None,
) -> Dict[str, Any]:
    """bop_toolkit's pose errors (mssd, mspd, add, adi, re_deg, te, and vsd with width and height)."""

def calibration_metrics(
    y_pred: _ArrayLike,
    y_std: _ArrayLike,
    y_true: _ArrayLike,
    *,
    num_bins: int = 100,
    prop_type: str = "interval",
    ucs_step: float = 0.1,
) -> Dict[str, float]:
    """uncertainty-toolbox's metrics and the paper's UCS of predictions N(y_pred, y_std²) against y_true."""

def calibration_reliability(
    y_pred: _ArrayLike,
    y_std: _ArrayLike,
    y_true: _ArrayLike,
    *,
    step: float = 0.1,
    levels: Optional[_ArrayLike] = None,
    prop_type: str = "quantile",
) -> Dict[str, Any]:
    """The reliability diagram: kind, expected (M,), observed (M,), count."""

def synth(
    models_dir: _Path,
    *,
    width: int = 640,
    height: int = 480,
    K: Optional[_ArrayLike] = None,
    objects_per_image: Tuple[int, int] = (3, 5),
    apparent_size: Tuple[float, float] = (0.15, 0.35),
    seed: int = 0,
    scene_id: int = 1,
    im_id: int = 1,
) -> Dict[str, Any]:
    """One synthetic image in memory: rgb, depth_mm, K and the objects with poses, boxes and masks."""

def synth_dataset(
    models_dir: _Path,
    out_dir: _Path,
    *,
    split: str = "test",
    scenes: int = 1,
    images_per_scene: int = 3,
    seed: int = 0,
    depth_scale: float = 0.1,
    width: int = 640,
    height: int = 480,
    K: Optional[_ArrayLike] = None,
    objects_per_image: Tuple[int, int] = (3, 5),
    apparent_size: Tuple[float, float] = (0.15, 0.35),
) -> Dict[str, int]:
    """Writes a synthetic BOP dataset; returns the counts written."""

def render(
    mesh: Union[_Path, Sequence[_Path]],
    R: _ArrayLike,
    t: _ArrayLike,
    K: _ArrayLike,
    width: int,
    height: int,
) -> Dict[str, Any]:
    """Renders meshes at poses: depth_mm, xyz_mm, instance, mask, rgb."""

def adapter() -> Dict[str, str]:
    """The GPU adapter the package runs on."""
