"""Type stubs of grasptta's Rust core. Call the functions of `grasptta` instead: they check and
convert their inputs and return result objects."""

from typing import Optional, Tuple

import numpy as np
import numpy.typing as npt

__version__: str

class Hand:
    @staticmethod
    def default() -> "Hand": ...
    @staticmethod
    def load(path: str) -> "Hand": ...
    @staticmethod
    def import_mano(path: str, side: Optional[str] = None) -> "Hand": ...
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
        betas: npt.NDArray[np.float64],
        global_orient: npt.NDArray[np.float64],
        hand_pose: npt.NDArray[np.float64],
        transl: npt.NDArray[np.float64],
        pca: bool,
        flat_hand_mean: bool,
    ) -> Tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]: ...

def generate(
    path: Optional[str],
    vertices: Optional[npt.NDArray[np.float32]],
    faces: Optional[npt.NDArray[np.int64]],
    scale: Optional[float],
    name: str,
    grasps: int,
    seed: int,
    tta: str,
    preset: str,
    settings: Optional[str],
    frames: str,
    hand: Optional[str],
    cvae: Optional[str],
    contactnet: Optional[str],
    points: Optional[int],
    measure_before: bool,
    out: Optional[str],
    progress: bool,
) -> Tuple[str, npt.NDArray[np.float32], npt.NDArray[np.float32]]: ...
def evaluate(
    path: Optional[str],
    vertices: Optional[npt.NDArray[np.float32]],
    faces: Optional[npt.NDArray[np.int64]],
    scale: Optional[float],
    name: str,
    hands: npt.NDArray[np.float32],
    config: Optional[str],
    hand: Optional[str],
) -> str: ...
def contact_map(
    points: npt.NDArray[np.float32], hands: npt.NDArray[np.float32], contactnet: Optional[str]
) -> npt.NDArray[np.float32]: ...
