"""Human grasps of 3D objects with GraspTTA's hand-object contact consistency.

grasptta generates MANO hand grasps of an object with a GraspCVAE, adapts them to the object at
test time with the consistency between the hands and ContactNet's contact map (Jiang et al.,
ICCV 2021), and measures them with every metric of the paper. The work runs in Rust (the
grasptta crates); this package takes and returns numpy arrays. The license-free default hand and
the trained weights are bundled.

Units and frames: every position is in metres, in the object's own frame (the frame of the
vertices you pass); metrics are in the units their names say (cm, cm³, %).

    >>> import grasptta
    >>> result = grasptta.generate("mug.obj", grasps=10)           # doctest: +SKIP
    >>> result.hand_vertices.shape                                  # doctest: +SKIP
    (10, 778, 3)
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

from . import _core

__all__ = ["Hand", "Grasp", "Generated", "Evaluated", "generate", "evaluate", "contact_map", "__version__"]
__version__ = _core.__version__

PathLike = Union[str, "os.PathLike[str]"]

# TtaConfig's own fields, and those of its `weights` (TtaWeights); `generate(**settings)` takes
# either by name.
_CONFIG_FIELDS = {
    "batch", "iterations", "lr", "momentum", "translation_m", "keep", "select", "max_grad_norm",
    "latents", "target",
}
_WEIGHT_FIELDS = {"lambda_refine", "lambda_h", "lambda_p", "hand_centric", "lambda_touch", "touch_m", "lambda_depth"}


def _floats(name: str, x: Any, dtype: Any, ndim: Tuple[int, ...], last: Optional[int] = None) -> np.ndarray:
    """`x` as a C-contiguous array of `dtype` (copied only when needed), of one of the ranks
    `ndim` and last dimension `last`, all finite; else ValueError naming `name`."""
    try:
        a = np.asarray(x)
    except Exception as e:  # ragged lists and the like
        raise ValueError(f"{name} is not an array: {e}") from None
    if a.dtype.kind not in "fiu":
        raise ValueError(f"{name} must hold real numbers, not {a.dtype}")
    if a.ndim not in ndim:
        raise ValueError(f"{name} must have {' or '.join(str(n) for n in ndim)} dimensions, got shape {a.shape}")
    if last is not None and a.shape[-1] != last:
        raise ValueError(f"{name} must have shape (..., {last}), got {a.shape}")
    a = np.ascontiguousarray(a, dtype=dtype)
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        raise ValueError(f"{name} holds non-finite values (NaN or infinity)")
    return a


def _path(p: PathLike, what: str) -> str:
    p = os.fspath(p)
    if not os.path.exists(p):
        raise FileNotFoundError(2, f"{what} '{p}' does not exist", p)
    return p


def _object(obj: Any) -> Dict[str, Any]:
    """The object as the core takes it: a path, or vertices and faces."""
    if isinstance(obj, (str, os.PathLike)):
        p = _path(obj, "object mesh")
        return {"path": p, "vertices": None, "faces": None, "name": p}
    if hasattr(obj, "vertices") and hasattr(obj, "faces"):  # trimesh.Trimesh, Open3D-like
        vertices, faces, name = obj.vertices, obj.faces, type(obj).__name__
    elif isinstance(obj, (tuple, list)) and len(obj) == 2:
        vertices, faces, name = obj[0], obj[1], "<arrays>"
    else:
        raise ValueError("obj must be a mesh file, a (vertices, faces) pair or an object with .vertices and .faces")
    v = _floats("vertices", vertices, np.float32, (2,), 3)
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "iu":
        raise ValueError(f"faces must be an integer array of shape (F, 3), got {f.dtype} {f.shape}")
    return {"path": None, "vertices": v, "faces": np.ascontiguousarray(f, dtype=np.int64), "name": name}


def _optional_path(p: Optional[PathLike], what: str) -> Optional[str]:
    return None if p is None else _path(p, what)


class Hand:
    """A MANO-format hand model: the bundled procedural hand (`Hand.default()`), a grasptta hand
    file (`Hand.load`), or the licensed MANO pickle (`Hand.import_mano`)."""

    def __init__(self, core: "_core.Hand"):
        self._core = core

    @staticmethod
    def default() -> "Hand":
        """The bundled license-free procedural right hand (778 vertices, 10 shape components)."""
        return Hand(_core.Hand.default())

    @staticmethod
    def load(path: PathLike) -> "Hand":
        """A grasptta hand file (safetensors), e.g. written by `grasptta hand import`."""
        return Hand(_core.Hand.load(_path(path, "hand file")))

    @staticmethod
    def import_mano(path: PathLike, side: Optional[str] = None) -> "Hand":
        """MANO_RIGHT.pkl or MANO_LEFT.pkl (v1.2), read without Python's pickle or chumpy.
        `side` is "right" or "left" when the file name does not say."""
        return Hand(_core.Hand.import_mano(_path(path, "MANO pickle"), side))

    @property
    def name(self) -> str:
        """The model's name."""
        return self._core.name

    @property
    def num_vertices(self) -> int:
        """Vertices of a posed hand (778 for MANO's topology)."""
        return self._core.num_vertices

    @property
    def num_betas(self) -> int:
        """Shape components."""
        return self._core.num_betas

    @property
    def faces(self) -> npt.NDArray[np.int64]:
        """Triangles, (F, 3) int64 vertex indices."""
        return self._core.faces

    def forward(
        self,
        betas: Any = None,
        global_orient: Any = None,
        hand_pose: Any = None,
        transl: Any = None,
        pose_space: str = "axis_angle",
        flat_hand_mean: bool = True,
    ) -> Tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
        """Posed hands of B parameter rows; returns `vertices` (B, V, 3) and `joints` (B, 21, 3),
        float32, metres.

        betas (B, S) with S ≤ num_betas (missing components are zero); global_orient (B, 3)
        axis-angle, radians; hand_pose (B, 45) axis-angle (`pose_space="axis_angle"`) or (B, k)
        PCA coefficients, k ≤ 45 (`pose_space="pca"`); transl (B, 3), metres. A 1-D array is one
        row; a missing one is zeros. `flat_hand_mean=False` adds MANO's mean pose. Computed in
        float64, as `grasptta hand export` does.
        """
        if pose_space not in ("axis_angle", "pca"):
            raise ValueError(f"pose_space must be 'axis_angle' or 'pca', not {pose_space!r}")
        given = [x for x in (betas, global_orient, hand_pose, transl) if x is not None]
        rows = [np.atleast_2d(np.asarray(x)) for x in given]
        b = rows[0].shape[0] if rows else 1
        width = 45 if pose_space == "axis_angle" else None

        def part(name: str, x: Any, default_width: int, last: Optional[int]) -> np.ndarray:
            if x is None:
                return np.zeros((b, default_width))
            a = _floats(name, np.atleast_2d(np.asarray(x)), np.float64, (2,), last)
            if a.shape[0] != b:
                raise ValueError(f"{name} has {a.shape[0]} rows, the other parameters {b}")
            return a

        betas_a = part("betas", betas, self.num_betas, None)
        if betas_a.shape[1] > self.num_betas:
            raise ValueError(f"{betas_a.shape[1]} betas given, the model has {self.num_betas}")
        pose = part("hand_pose", hand_pose, 45, width)
        if pose_space == "pca" and not 1 <= pose.shape[1] <= 45:
            raise ValueError(f"pca hand_pose needs 1 to 45 coefficients, got {pose.shape[1]}")
        return self._core.forward(
            betas_a,
            part("global_orient", global_orient, 3, 3),
            pose,
            part("transl", transl, 3, 3),
            pose_space == "pca",
            flat_hand_mean,
        )

    def __repr__(self) -> str:
        return repr(self._core)


@dataclass
class Grasp:
    """One grasp of an object: its MANO parameters, its hand, its metrics."""

    #: The reference's 61 MANO parameters (β 0:10, global orientation 10:13, 45 PCA
    #: coefficients 13:58, translation 58:61 m), in the object's frame, float32.
    mano_params: npt.NDArray[np.float32]
    #: The hand's vertices (V, 3), metres, in the object's frame, float32.
    vertices: npt.NDArray[np.float32]
    #: Its metrics, as `grasptta evaluate --json` names them (penetration_depth_cm, …).
    metrics: Dict[str, Any]

    def __repr__(self) -> str:
        m = self.metrics
        return (
            f"Grasp(depth {m['penetration_depth_cm']:.2f} cm, volume {m['penetration_volume_cm3']['surface']:.2f} cm³, "
            f"displacement {m['simulation_displacement_cm']:.2f} cm, contact {m['contact']})"
        )


@dataclass
class Generated:
    """The grasps of one object from `generate`."""

    #: The adapted grasps.
    grasps: List[Grasp]
    #: Means, standard deviations and diversity of the (kept) grasps, as `grasptta generate`.
    summary: Optional[Dict[str, Any]]
    #: The same grasps before adaptation (the GraspCVAE's prior), (K, V, 3) float32.
    before_vertices: npt.NDArray[np.float32]
    #: The whole report, as `grasptta generate` writes `grasps.json` (the TTA settings, losses,
    #: each grasp's frame, time).
    report: Dict[str, Any] = field(repr=False)

    @property
    def hand_vertices(self) -> npt.NDArray[np.float32]:
        """The adapted hands' vertices, (K, V, 3) float32, metres, the object's frame."""
        return np.stack([g.vertices for g in self.grasps]) if self.grasps else np.zeros((0, 0, 3), np.float32)

    def __repr__(self) -> str:
        s = self.summary or {}
        vol = s.get("penetration_volume_surface_cm3", {}).get("mean", float("nan"))
        disp = s.get("simulation_displacement_cm", {}).get("mean", float("nan"))
        return f"Generated({len(self.grasps)} grasps, volume {vol:.2f} cm³, displacement {disp:.2f} cm)"


@dataclass
class Evaluated:
    """The metrics of hands against one object, from `evaluate`."""

    #: Per grasp, its metrics (as `grasptta evaluate --json`).
    grasps: List[Dict[str, Any]]
    #: Means, standard deviations and the diversity.
    summary: Optional[Dict[str, Any]]

    def __repr__(self) -> str:
        return f"Evaluated({len(self.grasps)} grasps)"


def _settings_patch(settings: Dict[str, Any]) -> Optional[str]:
    patch: Dict[str, Any] = {}
    for k, v in settings.items():
        if k in _CONFIG_FIELDS:
            patch[k] = v
        elif k in _WEIGHT_FIELDS:
            patch.setdefault("weights", {})[k] = v
        else:
            known = ", ".join(sorted(_CONFIG_FIELDS | _WEIGHT_FIELDS))
            raise ValueError(f"unknown TTA setting {k!r}; the settings are: {known}")
    return json.dumps(patch) if patch else None


def generate(
    obj: Any,
    grasps: int = 10,
    seed: int = 0,
    tta: str = "offline",
    *,
    preset: str = "measured",
    frames: str = "per-grasp",
    scale: Optional[float] = None,
    hand: Optional[PathLike] = None,
    cvae: Optional[PathLike] = None,
    contactnet: Optional[PathLike] = None,
    points: Optional[int] = None,
    measure_before: bool = False,
    out: Optional[PathLike] = None,
    progress: bool = False,
    **settings: Any,
) -> Generated:
    """Grasps of one object: proposed by the GraspCVAE, adapted at test time, measured.

    obj: a mesh file (OBJ, PLY, STL, OFF), a (vertices (V, 3), faces (F, 3)) pair, or anything
    with `.vertices` and `.faces` (a `trimesh.Trimesh`); metres, open or multi-part meshes work
    (`scale` multiplies it first, e.g. 0.001 for millimetres). tta: "none", "offline", "optm",
    "noise", "online" or "released". The settings start from `preset` ("measured", what improves
    the shipped networks' grasps, or "paper") and take any TTA setting by name, e.g.
    `iterations=20, lambda_p=10.0, select="last"`. `hand`, `cvae`, `contactnet`: files instead of
    the bundled ones. `out`: also write what `grasptta generate` writes (meshes, sheet.png,
    grasps.json) into that folder. The same arguments give the same numbers as
    `grasptta generate --json`.
    """
    o = _object(obj)
    report_json, after, before = _core.generate(
        o["path"], o["vertices"], o["faces"], scale, o["name"], int(grasps), int(seed), tta, preset,
        _settings_patch(settings), frames, _optional_path(hand, "hand file"),
        _optional_path(cvae, "GraspCVAE weights"), _optional_path(contactnet, "ContactNet weights"),
        points, measure_before, None if out is None else os.fspath(out), progress,
    )
    report = json.loads(report_json)
    result = [
        Grasp(np.asarray(g["mano_params"], dtype=np.float32), after[i], _metrics(g))
        for i, g in enumerate(report["grasps"])
    ]
    return Generated(result, report.get("summary"), before, report)


def _metrics(g: Dict[str, Any]) -> Dict[str, Any]:
    return {k: v for k, v in g.items() if k not in ("file", "joints", "mano_params", "kept")}


def evaluate(
    obj: Any,
    hand_vertices: Any,
    *,
    scale: Optional[float] = None,
    gravity: Optional[Sequence[float]] = None,
    config: Optional[Dict[str, Any]] = None,
    hand: Optional[PathLike] = None,
) -> Evaluated:
    """The paper's metrics of hands against one object: penetration depth (cm) and volume (cm³),
    simulation displacement (cm), contact, fingers in contact, CMap, and the set's diversity.

    obj: as for `generate`. hand_vertices: one hand (V, 3) or a batch (B, V, 3), metres, in the
    object's frame, with the hand model's topology (the bundled hand's unless `hand` names a
    file). gravity: its direction in the object's frame (default −z). config: metric
    parameters (fields of the Rust `MetricsConfig`, as `grasptta evaluate --config`).
    """
    o = _object(obj)
    h = _floats("hand_vertices", hand_vertices, np.float32, (2, 3), 3)
    if h.ndim == 2:
        h = h[None]
    c = dict(config or {})
    if gravity is not None:
        g = _floats("gravity", gravity, np.float64, (1,), 3)
        if not np.any(g):
            raise ValueError("gravity needs a non-zero direction")
        c.setdefault("simulation", {})["gravity_direction"] = [float(x) for x in g]
    report = json.loads(
        _core.evaluate(
            o["path"], o["vertices"], o["faces"], scale, o["name"], h,
            json.dumps(c) if c else None, _optional_path(hand, "hand file"),
        )
    )
    return Evaluated([_metrics(g) for g in report["grasps"]], report.get("summary"))


def contact_map(
    obj_points: Any, hand_vertices: Any, *, contactnet: Optional[PathLike] = None
) -> npt.NDArray[np.float32]:
    """ContactNet's prediction of where each hand should touch the object: obj_points (N, 3) or
    (B, N, 3) and hand_vertices (V, 3) or (B, V, 3), metres, one frame per row → (B, N) float32
    in (0, 1). The bundled ContactNet unless `contactnet` names weights."""
    p = _floats("obj_points", obj_points, np.float32, (2, 3), 3)
    h = _floats("hand_vertices", hand_vertices, np.float32, (2, 3), 3)
    p, h = (p[None] if p.ndim == 2 else p), (h[None] if h.ndim == 2 else h)
    if p.shape[0] != h.shape[0]:
        raise ValueError(f"{p.shape[0]} point clouds for {h.shape[0]} hands: give one hand per cloud")
    if p.shape[1] < 16:
        raise ValueError(f"obj_points needs at least 16 points, got {p.shape[1]}")
    return _core.contact_map(p, h, _optional_path(contactnet, "ContactNet weights"))
