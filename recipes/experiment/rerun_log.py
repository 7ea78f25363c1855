"""``predict --rerun FILE.rrd``: a Rerun recording of the run, to open in the Rerun viewer.

Per sequence ``SEQ``, on the timeline ``frame`` (the position of the frame in the stream; its
source frame is in ``trajectories/<seq>_frames.txt``), in the camera convention of the poses (x
right, y down, z forward, as KITTI's first camera):

- ``world/SEQ/camera``: the estimated camera pose T_{0->t}^-1 (camera to world) of each frame,
  Sim(3)-aligned to the ground truth where there is one;
- ``world/SEQ/camera/image``: the pinhole (the working size's intrinsics), which the viewer draws
  as the camera's frustum; under it ``.../rgb``, the frame, and ``.../depth``, the predicted depth
  (metres up to the monocular scale);
- ``world/SEQ/trajectory``: the estimated path as a line; ``world/SEQ/ground_truth``: the ground
  truth's, where there is one.

rerun-sdk is an optional dependency (``pip install -e ".[viz]"``); :func:`require_rerun` says so
before any work starts. The recording is written to a temporary file beside ``FILE`` and moved into
place when the run ends, so a failed run leaves no half-written recording.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["INSTALL", "RerunRecording", "require_rerun"]

#: how to install the optional dependency, as the error message says it
INSTALL = "pip install 'ltmvo[viz]' (rerun-sdk)"


def require_rerun() -> str | None:
    """None when rerun-sdk can be imported, else the message that says how to install it."""
    try:
        import rerun  # noqa: F401
    except ImportError:
        return f"--rerun: needs the package rerun-sdk ({INSTALL})"
    return None


class RerunRecording:
    """One ``.rrd`` file written frame by frame (:meth:`frame`), a sequence's poses at its end
    (:meth:`sequence`), and :meth:`close` to move it into place.

    Args:
        path: the ``.rrd`` file to write.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        import rerun as rr

        self.path = Path(path)
        self._partial = self.path.with_name(f".{self.path.name}.partial")
        self._rr = rr
        self._stream = rr.RecordingStream("ltmvo")
        self._stream.save(self._partial)
        self._stream.log("world", rr.ViewCoordinates.RDF, static=True)

    def frame(self, sequence: str, index: int, image: np.ndarray, depth: np.ndarray, K: np.ndarray) -> None:
        """Frame ``index`` of ``sequence``: its ``[H, W, 3]`` uint8 image and ``[H, W]`` depth."""
        rr, entity = self._rr, f"world/{sequence}/camera/image"
        if index == 0:
            height, width = image.shape[:2]
            self._stream.log(entity, rr.Pinhole(image_from_camera=K, resolution=[width, height]), static=True)
        self._stream.set_time("frame", sequence=index)
        self._stream.log(f"{entity}/rgb", rr.Image(image))
        self._stream.log(f"{entity}/depth", rr.DepthImage(depth.astype(np.float32), meter=1.0))

    def sequence(self, sequence: str, trajectory: np.ndarray, gt: np.ndarray | None) -> None:
        """The camera poses ``[N, 4, 4]`` (camera to world) of ``sequence``, frame by frame, and the
        paths; the estimate Sim(3)-aligned to ``gt`` where it can be."""
        from ltmvo.errors import DataError
        from ltmvo.evaluation.metrics import align_trajectory

        rr = self._rr
        if gt is not None:
            try:
                trajectory = align_trajectory(gt, trajectory, align="sim3")[0]
            except DataError:  # the estimate does not move: shown as it is
                pass
        for index, pose in enumerate(trajectory):
            self._stream.set_time("frame", sequence=index)
            # the aligned poses may carry the Sim(3) scale in their rotation block: a rotation again
            u, _, vt = np.linalg.svd(pose[:3, :3])
            self._stream.log(f"world/{sequence}/camera", rr.Transform3D(translation=pose[:3, 3], mat3x3=u @ vt))
        self._stream.log(f"world/{sequence}/trajectory", rr.LineStrips3D([trajectory[:, :3, 3]]), static=True)
        if gt is not None:
            self._stream.log(
                f"world/{sequence}/ground_truth", rr.LineStrips3D([gt[:, :3, 3]], colors=[[0, 0, 0]]), static=True
            )

    def close(self, *, keep: bool = True) -> Path | None:
        """Finish the file and move it to :attr:`path` (``keep``), or remove it; returns the path kept."""
        self._stream.flush()
        self._stream.disconnect()
        if keep:
            os.replace(self._partial, self.path)
            return self.path
        self._partial.unlink(missing_ok=True)
        return None


def entity_frames(path: str | os.PathLike[str]) -> dict[str, set[int]]:
    """Entity path -> the ``frame`` indices logged to it (static data: an empty set), read back with
    rerun's own reader (``rerun.chunk.RrdReader``)."""
    from rerun.chunk import RrdReader

    frames: dict[str, set[int]] = {}
    for chunk in RrdReader(str(path)).stream():
        seen = frames.setdefault(chunk.entity_path, set())
        if "frame" in chunk.timeline_names:
            batch: Any = chunk.to_record_batch()
            seen.update(int(v) for v in batch.column(batch.schema.get_field_index("frame")).to_pylist())
    return frames
