from os import PathLike
from typing import Iterator, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

from ._hmdkit import Camera as Camera
from ._hmdkit import LnesWindows as LnesWindows
from ._hmdkit import Runner as Runner
from ._hmdkit import lnes_frames as lnes_frames
from ._hmdkit import world_to_camera as world_to_camera

__version__: str
KERNELS: str
EVENT_DTYPE: np.dtype

def read_events(path: Union[str, PathLike[str]]) -> np.ndarray: ...
def iter_events(path: Union[str, PathLike[str]], chunk: int = 1_000_000) -> Iterator[np.ndarray]: ...
def sensor_size(path: Union[str, PathLike[str]]) -> Optional[Tuple[int, int]]: ...
def mpjpe_mm(pred: npt.NDArray[np.float64], truth: npt.NDArray[np.float64]) -> float: ...
def pa_mpjpe_mm(pred: npt.NDArray[np.float64], truth: npt.NDArray[np.float64]) -> float: ...
