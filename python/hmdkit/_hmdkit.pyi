# Types of the Rust extension module (python/src/lib.rs).
from os import PathLike
from typing import Iterator, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

_Path = Union[str, PathLike[str]]
_Columns = Tuple[
    npt.NDArray[np.int16], npt.NDArray[np.int16], npt.NDArray[np.int64], npt.NDArray[np.uint8]
]

def read_event_columns(path: _Path) -> Tuple[_Columns, Optional[Tuple[int, int]]]:
    """Every event as columns (x, y, t_us, p) and the declared sensor size."""

def joint_errors_mm(
    pred: npt.NDArray[np.float64], truth: npt.NDArray[np.float64]
) -> Tuple[float, float]:
    """(MPJPE, PA-MPJPE) in millimetres of (N, J, 3) arrays in metres."""

def world_to_camera(
    camera: Camera,
    t_event_from_world: npt.NDArray[np.float64],
    joints_world: npt.NDArray[np.float64],
) -> Tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """World joints (N, 3) in the camera frame (N, 3) and their pixels (N, 2); NaN where
    missing or not imaged."""

def lnes_frames(
    path: _Path, window_ms: float = 33.0
) -> Tuple[npt.NDArray[np.int64], npt.NDArray[np.float32]]:
    """(t_end_us (N,), frames (N, 2, 192, 256)) of every non-empty window."""

def build_info() -> Tuple[str, str]:
    """(hmdkit version, the kernels this CPU runs)."""

class EventChunks:
    """A recording in chunks of columns."""
    def __init__(self, path: _Path, chunk: int = 1_000_000) -> None: ...
    @property
    def sensor_size(self) -> Optional[Tuple[int, int]]: ...
    def __iter__(self) -> Iterator[_Columns]: ...
    def __next__(self) -> _Columns: ...

class LnesWindows:
    """The LNES windows of a recording, cut as `hmdkit run` cuts them."""
    def __init__(
        self, path: _Path, window_ms: float = 33.0, stride_ms: Optional[float] = None
    ) -> None: ...
    def __iter__(self) -> Iterator[Tuple[int, int, int, npt.NDArray[np.float32]]]: ...
    def __next__(self) -> Tuple[int, int, int, npt.NDArray[np.float32]]:
        """(t_end_us, first_event_us, last_event_us, frame (2, 192, 256))."""

class Runner:
    """The pose network with its recurrence."""
    def __init__(self, model_path: _Path, threads: int = 2, reset_gap_ms: float = 100.0) -> None: ...
    def step(
        self,
        lnes: npt.NDArray[np.float32],
        first_event_us: Optional[int] = None,
        last_event_us: Optional[int] = None,
    ) -> npt.NDArray[np.float32]:
        """One window's (16, 3) joints, metres, camera frame (x right, y down, z forward)."""
    def reset(self) -> None: ...

class Camera:
    """A camera model read from any file `hmdkit camera convert` reads."""
    @staticmethod
    def load(path: _Path) -> Camera: ...
    def save(self, path: _Path) -> None: ...
    @property
    def image_size(self) -> Tuple[int, int]: ...
    @property
    def model(self) -> str: ...
    def project(self, points: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Pixels (N, 2) of camera-frame points (N, 3); NaN where not imaged."""
    def unproject(self, pixels: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Unit rays (N, 3) of pixels (N, 2); NaN where a pixel has no ray."""
