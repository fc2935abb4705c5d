"""hmdkit from Python: the numbers of the `hmdkit` command line, on numpy arrays.

Event recordings (AEDAT 4, ROS 2 MCAP, EVT 3.0 ``.raw``, the authors' ``events.h5``) read into
numpy structured arrays with the fields ``x``, ``y`` (pixels), ``t_us`` (microseconds) and ``p``
(1 = ON); LNES windows cut as ``hmdkit run`` cuts them; the pose network with its recurrence
(``Runner``); fisheye and pinhole cameras (``Camera``); the ground-truth transform and the
metrics of ``hmdkit eval``.

Example::

    import hmdkit
    events = hmdkit.read_events("recording.aedat4")
    runner = hmdkit.Runner("model.onnx", threads=2)
    for t_end_us, first_us, last_us, lnes in hmdkit.LnesWindows("recording.aedat4"):
        joints = runner.step(lnes, first_us, last_us)   # (16, 3), metres, camera frame
"""

from __future__ import annotations

import os
from typing import Iterator, Optional, Tuple, Union

import numpy as np

from . import _hmdkit
from ._hmdkit import Camera, LnesWindows, Runner, lnes_frames, world_to_camera

__all__ = [
    "EVENT_DTYPE",
    "Camera",
    "LnesWindows",
    "Runner",
    "iter_events",
    "lnes_frames",
    "mpjpe_mm",
    "pa_mpjpe_mm",
    "read_events",
    "sensor_size",
    "world_to_camera",
    "__version__",
]

__version__, KERNELS = _hmdkit.build_info()

#: The fields of an event array: column, row (pixels), time (microseconds), polarity (1 = ON).
EVENT_DTYPE = np.dtype([("x", "<i2"), ("y", "<i2"), ("t_us", "<i8"), ("p", "u1")])

PathLike = Union[str, "os.PathLike[str]"]


def _structured(columns) -> np.ndarray:
    x, y, t_us, p = columns
    events = np.empty(len(t_us), dtype=EVENT_DTYPE)
    events["x"], events["y"], events["t_us"], events["p"] = x, y, t_us, p
    return events


def read_events(path: PathLike) -> np.ndarray:
    """The whole recording as one structured array of ``EVENT_DTYPE``, in file order.

    A truncated recording gives the events read before the damage. Raises
    ``FileNotFoundError`` / ``OSError`` for a file that cannot be read and ``ValueError``
    for one that is not a valid recording, with the message the command line prints.
    """
    columns, _ = _hmdkit.read_event_columns(os.fspath(path))
    return _structured(columns)


def iter_events(path: PathLike, chunk: int = 1_000_000) -> Iterator[np.ndarray]:
    """The recording in structured arrays of ``chunk`` events (the last one shorter)."""
    for columns in _hmdkit.EventChunks(os.fspath(path), chunk):
        yield _structured(columns)


def sensor_size(path: PathLike) -> Optional[Tuple[int, int]]:
    """The sensor size ``(width, height)`` the recording declares, or ``None``."""
    return _hmdkit.EventChunks(os.fspath(path), 1).sensor_size


def mpjpe_mm(pred: np.ndarray, truth: np.ndarray) -> float:
    """Mean per-joint position error, millimetres, over every joint of every frame present on
    both sides; ``pred`` and ``truth`` are (N, J, 3) in metres with NaN for missing joints."""
    return _hmdkit.joint_errors_mm(_frames(pred), _frames(truth))[0]


def pa_mpjpe_mm(pred: np.ndarray, truth: np.ndarray) -> float:
    """``mpjpe_mm`` after aligning each predicted frame onto the truth by a similarity
    transform (Procrustes), as ``hmdkit eval`` reports PA-MPJPE."""
    return _hmdkit.joint_errors_mm(_frames(pred), _frames(truth))[1]


def _frames(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.ndim == 2:
        a = a[None]
    return a
