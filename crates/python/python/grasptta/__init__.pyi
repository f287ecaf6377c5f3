"""Type stubs of the grasptta package (the implementation is __init__.py)."""

import os
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str
PathLike = Union[str, "os.PathLike[str]"]

class Hand:
    @staticmethod
    def default() -> "Hand": ...
    @staticmethod
    def load(path: PathLike) -> "Hand": ...
    @staticmethod
    def import_mano(path: PathLike, side: Optional[str] = None) -> "Hand": ...
    @property
    def name(self) -> str: ...
    @property
    def num_vertices(self) -> int: ...
    @property
    def num_betas(self) -> int: ...
    @property
    def faces(self) -> npt.NDArray[np.int64]: ...
    def forward(
        self,
        betas: Any = None,
        global_orient: Any = None,
        hand_pose: Any = None,
        transl: Any = None,
        pose_space: str = "axis_angle",
        flat_hand_mean: bool = True,
    ) -> Tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]: ...

@dataclass
class Grasp:
    mano_params: npt.NDArray[np.float32]
    vertices: npt.NDArray[np.float32]
    metrics: Dict[str, Any]

@dataclass
class Generated:
    grasps: List[Grasp]
    summary: Optional[Dict[str, Any]]
    before_vertices: npt.NDArray[np.float32]
    report: Dict[str, Any]
    @property
    def hand_vertices(self) -> npt.NDArray[np.float32]: ...

@dataclass
class Evaluated:
    grasps: List[Dict[str, Any]]
    summary: Optional[Dict[str, Any]]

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
) -> Generated: ...
def evaluate(
    obj: Any,
    hand_vertices: Any,
    *,
    scale: Optional[float] = None,
    gravity: Optional[Sequence[float]] = None,
    config: Optional[Dict[str, Any]] = None,
    hand: Optional[PathLike] = None,
) -> Evaluated: ...
def contact_map(
    obj_points: Any, hand_vertices: Any, *, contactnet: Optional[PathLike] = None
) -> npt.NDArray[np.float32]: ...
