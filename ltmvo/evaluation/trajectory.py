"""Camera trajectories: chaining relative poses, KITTI/TUM files, evo conversions, TUM association.

Pose convention (the project's): ``T_{a->b}`` maps points of camera a to camera b, X_b = T_{a->b} X_a.
A trajectory is the camera-to-world poses P_t as a float64 array ``[N, 4, 4]`` (what KITTI pose files
store), with P_t = P_{t-1} T_{t-1->t}^{-1}.

File formats:

- ``kitti``: one pose a line, the 12 numbers of the 3x4 matrix [R|t] in row-major order
  (the odometry benchmark's ``poses/XX.txt``). No timestamps; ``#`` starts a comment, as for evo.
- ``tum``: ``timestamp tx ty tz qx qy qz qw`` a line (the TUM RGB-D benchmark's format, the Hamilton
  quaternion with w last); ``#`` starts a comment, commas are accepted as separators.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any, Literal

import numpy as np
from evo.core.trajectory import PosePath3D, PoseTrajectory3D
from scipy.spatial.transform import Rotation

from ltmvo.errors import DataError, ShapeError, check_shape
from ltmvo.files import atomic_write
from ltmvo.geometry.se3_numpy import rigid_inverse
from ltmvo.textfiles import read_lines

TrajectoryFormat = Literal["kitti", "tum"]

#: Largest accepted max|R^T R - I| and |det R - 1|. Files written with 7 significant digits are off
#: by ~1e-6; float32 poses chained over a few thousand frames drift to a few 1e-4. A Sim(3) block
#: or a wrong matrix layout is off by far more.
ROTATION_TOLERANCE = 1e-3

#: Largest (position difference in the file's unit, rotation difference in degrees) of two TUM
#: lines with one timestamp that are read as one pose measured twice (see :func:`read_trajectory`).
DUPLICATE_TOLERANCE = (0.01, 2.0)

__all__ = [
    "DUPLICATE_TOLERANCE",
    "ROTATION_TOLERANCE",
    "TrajectoryFormat",
    "associate",
    "chain",
    "check_poses",
    "detect_format",
    "from_evo",
    "read_trajectory",
    "relative_poses",
    "to_evo",
    "write_trajectory",
]


def _rigidity_violations(poses: np.ndarray, tol: float) -> np.ndarray:
    """Indices of the poses ``[N, 4, 4]`` whose rotation block is not a rotation within ``tol``."""
    rot = poses[:, :3, :3]
    ortho = np.abs(np.swapaxes(rot, 1, 2) @ rot - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(rot)
    return np.flatnonzero((ortho > tol) | (np.abs(det - 1.0) > tol))


def check_poses(poses: Any, name: str, *, tol: float = ROTATION_TOLERANCE) -> np.ndarray:
    """Validate a trajectory and return it as float64 ``[N, 4, 4]``.

    Args:
        poses: camera-to-world poses, an array ``[N, 4, 4]`` or ``[N, 3, 4]`` (the bottom row
            ``0 0 0 1`` is then added), or an evo ``PosePath3D``/``PoseTrajectory3D``.
        name: the argument name used in error messages.
        tol: accepted deviation of each rotation block from SO(3) (see ``ROTATION_TOLERANCE``).

    Returns:
        A new float64 array ``[N, 4, 4]``.

    Raises:
        ShapeError: wrong shape or an empty trajectory.
        DataError: NaN/inf entries, a bottom row other than ``0 0 0 1``, or a non-rigid rotation.
    """
    if isinstance(poses, PosePath3D):
        poses = np.asarray(poses.poses_se3)
    arr = np.array(poses, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] not in ((4, 4), (3, 4)) or arr.shape[0] == 0:
        raise ShapeError(f"{name}: expected poses of shape [N, 4, 4] or [N, 3, 4] with N >= 1, got {list(arr.shape)}")
    if arr.shape[1] == 3:
        bottom = np.broadcast_to(np.array([0.0, 0.0, 0.0, 1.0]), (arr.shape[0], 1, 4))
        arr = np.concatenate([arr, bottom], axis=1)
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=(1, 2)))
    if bad.size:
        raise DataError(f"{name}: pose {bad[0]} (0-based) has NaN or infinite entries ({bad.size} poses in all)")
    bad = np.flatnonzero(np.abs(arr[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(axis=1) > 1e-9)
    if bad.size:
        raise DataError(
            f"{name}: pose {bad[0]} (0-based) has bottom row {arr[bad[0], 3].tolist()}, expected [0, 0, 0, 1]"
        )
    bad = _rigidity_violations(arr, tol)
    if bad.size:
        raise DataError(
            f"{name}: pose {bad[0]} (0-based) is not rigid: its rotation block is not in SO(3) within {tol:g} "
            f"({bad.size} poses in all; a Sim(3) block or a transposed/misordered matrix?)"
        )
    return arr


def chain(T_rel: Any) -> Any:
    """Camera-to-world trajectory from frame-to-frame motions.

    P_0 = I and P_t = P_{t-1} T_{t-1->t}^{-1}, so positions are expressed in the frame of camera 0.

    Args:
        T_rel: T_{t-1->t} for t = 1..N-1, shape ``[N-1, 4, 4]``: a numpy array, or a torch tensor
            (then a tensor of the same dtype and device comes back; the product is taken in that
            dtype). The rotation blocks must be rigid; the inverse used is [R^T | -R^T t].

    Returns:
        P ``[N, 4, 4]``, the same type as ``T_rel`` (numpy results are float64).

    Example:
        >>> T = np.eye(4)[None].repeat(2, 0); T[:, 2, 3] = -1.0   # the world moves 1 m towards the camera
        >>> chain(T)[:, 2, 3]                                     # so the camera moves 1 m forward (+z)
        array([0., 1., 2.])
    """
    if type(T_rel).__module__.startswith("torch"):
        import torch  # lazily: the evaluation CLI needs no torch

        check_shape(T_rel, ["N", 4, 4], "T_rel")
        rot_t = T_rel[:, :3, :3].transpose(1, 2)
        inv = torch.zeros_like(T_rel)
        inv[:, :3, :3] = rot_t
        inv[:, :3, 3] = -(rot_t @ T_rel[:, :3, 3:4])[:, :, 0]
        inv[:, 3, 3] = 1.0
        poses = [torch.eye(4, dtype=T_rel.dtype, device=T_rel.device)]
        for t in range(T_rel.shape[0]):
            poses.append(poses[-1] @ inv[t])
        return torch.stack(poses)
    arr = np.asarray(T_rel, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise ShapeError(f"T_rel: expected shape [N-1, 4, 4], got {list(arr.shape)}")
    inv = rigid_inverse(arr)
    poses = np.empty((arr.shape[0] + 1, 4, 4))
    poses[0] = np.eye(4)
    for t in range(arr.shape[0]):
        poses[t + 1] = poses[t] @ inv[t]
    return poses


def relative_poses(poses: Any) -> np.ndarray:
    """Frame-to-frame motions of a trajectory, the inverse of :func:`chain`.

    Args:
        poses: camera-to-world poses P ``[N, 4, 4]`` (anything :func:`check_poses` accepts).

    Returns:
        T_{t-1->t} = P_t^{-1} P_{t-1} for t = 1..N-1, float64 ``[N-1, 4, 4]``.
        ``chain(relative_poses(P))`` equals P re-expressed in the frame of camera 0: P_0^{-1} P.
    """
    arr = check_poses(poses, "poses")
    return rigid_inverse(arr[1:]) @ arr[:-1]


#: Numbers a line of each format holds.
_WIDTHS: dict[str, int] = {"kitti": 12, "tum": 8}
_FORMAT_NAMES = {"kitti": "a KITTI file (12 numbers a line)", "tum": "a TUM file (8 numbers a line)"}


def _fields(text: str) -> list[str]:
    return text.replace(",", " ").split()


def _other_format(count: int, fmt: str) -> str:
    """A hint when a line's width is that of the other format."""
    for other, width in _WIDTHS.items():
        if other != fmt and count == width:
            return f"; it looks like {_FORMAT_NAMES[other]}: read it as {other!r} (--format {other})"
    return ""


def detect_format(path: str | os.PathLike) -> TrajectoryFormat:
    """``"kitti"`` or ``"tum"``, from the number of fields on the first line that holds data.

    Raises:
        DataError: the file is not readable text, holds no data line, or its first data line has
            neither 12 numbers (KITTI) nor 8 (TUM); the message names the file and the line.
    """
    path = Path(path)
    for number, text in read_lines(path, comment="#"):
        count = len(_fields(text))
        for fmt, width in _WIDTHS.items():
            if count == width:
                return fmt  # type: ignore[return-value]
        raise DataError(
            f"{path}:{number}: {count} numbers; expected 12 (KITTI: a 3x4 [R|t] a line) or 8 "
            f"(TUM: t tx ty tz qx qy qz qw): {text[:80]!r}"
        )
    raise DataError(f"{path}: no poses found")


def _parse_lines(path: Path, fmt: str) -> tuple[np.ndarray, list[int]]:
    """Rows of numbers of a trajectory file, and the 1-based line number of each row.

    Lines are read one at a time with a bounded length (:func:`ltmvo.textfiles.read_lines`), so a
    binary file or ``/dev/zero`` is a one-line error, not a decoding error or an exhausted memory.
    """
    width = _WIDTHS[fmt]
    rows: list[list[float]] = []
    line_numbers: list[int] = []
    for number, text in read_lines(path, comment="#"):  # as evo's readers (numpy's loadtxt), both formats
        fields = _fields(text)
        if len(fields) != width:
            raise DataError(
                f"{path}:{number}: expected {width} numbers ({fmt} format), got {len(fields)}: {text[:80]!r}"
                + _other_format(len(fields), fmt)
            )
        try:
            values = [float(f) for f in fields]
        except ValueError:
            raise DataError(f"{path}:{number}: not a number in {text[:80]!r}") from None
        if not all(np.isfinite(values)):
            raise DataError(f"{path}:{number}: NaN or infinite value in {text[:80]!r}")
        rows.append(values)
        line_numbers.append(number)
    if not rows:
        raise DataError(f"{path}: no poses found")
    return np.array(rows, dtype=np.float64), line_numbers


def _pose_difference(row_a: np.ndarray, row_b: np.ndarray) -> tuple[float, float]:
    """Position (file unit) and rotation (deg) difference of two TUM rows."""
    quats = row_a[4:8] / np.linalg.norm(row_a[4:8]), row_b[4:8] / np.linalg.norm(row_b[4:8])
    angle = 2.0 * np.degrees(np.arccos(min(1.0, abs(float(quats[0] @ quats[1])))))
    return float(np.linalg.norm(row_a[1:4] - row_b[1:4])), angle


def _drop_duplicate_stamps(path: Path, rows: np.ndarray, lines: list[int]) -> tuple[np.ndarray, list[int]]:
    """TUM rows without repeated timestamps; the first line of a timestamp is kept.

    A repeated timestamp whose pose agrees with the kept one within :data:`DUPLICATE_TOLERANCE`
    is dropped with a warning: an exact repeat, or two samples of one instant (the TUM fr2/desk
    ground truth holds one such pair, 1.2 mm and 0.6 deg apart). Poses further apart are a
    contradiction that association would resolve arbitrarily: an error naming both lines.
    """
    order = np.argsort(rows[:, 0], kind="stable")  # stable: the first line of a stamp is kept
    max_position, max_angle = DUPLICATE_TOLERANCE
    kept, drop, notes = int(order[0]), set(), []
    for index in order[1:].tolist():
        if rows[index, 0] != rows[kept, 0]:
            kept = index
            continue
        position, angle = _pose_difference(rows[kept], rows[index])
        if position > max_position or angle > max_angle:
            raise DataError(
                f"{path}: lines {lines[kept]} and {lines[index]} have the same timestamp {float(rows[index, 0])!r} "
                f"but different poses ({position:.3g} apart in position, {angle:.3g} deg in rotation)"
            )
        drop.add(index)
        same = (
            "the same pose"
            if np.array_equal(rows[index], rows[kept])
            else f"{position:.2g} apart in position, {angle:.2g} deg in rotation"
        )
        notes.append(f"line {lines[index]} repeats line {lines[kept]} ({same})")
    if not drop:
        return rows, lines
    warnings.warn(
        f"{path}: dropped {len(drop)} line(s) with a repeated timestamp: {'; '.join(notes[:3])}"
        f"{'; ...' if len(notes) > 3 else ''}",
        stacklevel=3,
    )
    keep = np.array([i for i in range(rows.shape[0]) if i not in drop])
    return rows[keep], [lines[i] for i in keep]


def _sorted_by_stamp(path: Path, rows: np.ndarray, lines: list[int]) -> tuple[np.ndarray, list[int]]:
    """TUM rows in increasing timestamp order, with a warning naming the first line out of order.

    Relative errors pair each pose with the next one in the file: a file out of order would pair
    poses that are not neighbours in time.
    """
    back = np.flatnonzero(np.diff(rows[:, 0]) < 0)
    if not back.size:
        return rows, lines
    first = int(back[0]) + 1
    warnings.warn(
        f"{path}: the timestamps are not in increasing order (line {lines[first]} is earlier than line "
        f"{lines[first - 1]}); the poses were sorted by timestamp",
        stacklevel=3,
    )
    order = np.argsort(rows[:, 0], kind="stable")
    return rows[order], [lines[i] for i in order]


def read_trajectory(
    path: str | os.PathLike, fmt: TrajectoryFormat = "kitti", *, sort: bool = False
) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a trajectory file.

    Args:
        path: the file.
        fmt: ``"kitti"`` (12 numbers a line) or ``"tum"`` (``t tx ty tz qx qy qz qw``; quaternions are
            normalised). :func:`detect_format` tells them apart.
        sort: put TUM rows out of timestamp order in order, with a warning (the evaluation does;
            a dataset's own file, whose order its reader checks, is read as it is).

    Returns:
        ``(poses, stamps)``: camera-to-world poses float64 ``[N, 4, 4]`` and, for ``tum``, the
        timestamps float64 ``[N]`` (``None`` for ``kitti``).

    Raises:
        DataError: a malformed line (the message names the file and the 1-based line, and says
            when the line has the other format's width), a binary or non-UTF-8 file, a line longer
            than :data:`ltmvo.textfiles.MAX_LINE_BYTES`, a zero quaternion, a non-rigid KITTI
            rotation, a TUM timestamp repeated with a different pose (both lines named; a repeat
            within :data:`DUPLICATE_TOLERANCE`, exact duplicates included, is dropped with a
            warning), or a file without poses.
    """
    path = Path(path)
    if fmt not in _WIDTHS:
        raise ValueError(f"fmt: expected 'kitti' or 'tum', got {fmt!r}")
    rows, lines = _parse_lines(path, fmt)
    if fmt == "kitti":
        poses = np.zeros((rows.shape[0], 4, 4))
        poses[:, :3, :] = rows.reshape(-1, 3, 4)
        poses[:, 3, 3] = 1.0
        bad = _rigidity_violations(poses, ROTATION_TOLERANCE)
        if bad.size:
            raise DataError(f"{path}:{lines[bad[0]]}: the rotation block is not in SO(3) within {ROTATION_TOLERANCE:g}")
        return poses, None
    rows, lines = _drop_duplicate_stamps(path, rows, lines)
    if sort:
        rows, lines = _sorted_by_stamp(path, rows, lines)
    norms = np.linalg.norm(rows[:, 4:8], axis=1)
    bad = np.flatnonzero(norms < 1e-6)
    if bad.size:
        raise DataError(f"{path}:{lines[bad[0]]}: zero quaternion")
    poses = np.zeros((rows.shape[0], 4, 4))
    poses[:, :3, :3] = Rotation.from_quat(rows[:, 4:8]).as_matrix()  # scipy: (x, y, z, w), normalises
    poses[:, :3, 3] = rows[:, 1:4]
    poses[:, 3, 3] = 1.0
    return poses, rows[:, 0].copy()


def write_trajectory(
    path: str | os.PathLike,
    poses: Any,
    fmt: TrajectoryFormat = "kitti",
    stamps: Any = None,
) -> Path:
    """Write a trajectory file atomically (a temporary file, then ``os.replace``).

    Numbers are written with Python's shortest round-trip repr, so ``read_trajectory`` gives back
    the same float64 values for ``kitti`` (and the same poses up to quaternion round-off for ``tum``).

    Args:
        path: the file to create or replace.
        poses: camera-to-world poses ``[N, 4, 4]`` (anything :func:`check_poses` accepts).
        fmt: ``"kitti"`` or ``"tum"``.
        stamps: timestamps ``[N]`` in seconds; required for ``tum``, must be ``None`` for ``kitti``.

    Returns:
        The path written.
    """
    path = Path(path)
    arr = check_poses(poses, "poses")
    if fmt == "kitti":
        if stamps is not None:
            raise ValueError("stamps: the KITTI format has no timestamps; pass stamps=None or fmt='tum'")
        lines = [" ".join(repr(float(v)) for v in pose[:3, :].ravel()) for pose in arr]
    elif fmt == "tum":
        if stamps is None:
            raise ValueError("stamps: the TUM format needs one timestamp per pose")
        times = np.asarray(stamps, dtype=np.float64)
        if times.shape != (arr.shape[0],):
            raise ShapeError(f"stamps: expected shape [{arr.shape[0]}], got {list(times.shape)}")
        if not np.isfinite(times).all():
            raise DataError("stamps: NaN or infinite timestamp")
        quats = Rotation.from_matrix(arr[:, :3, :3]).as_quat()  # (x, y, z, w)
        lines = [" ".join(repr(float(v)) for v in (t, *pose[:3, 3], *q)) for t, pose, q in zip(times, arr, quats)]
    else:
        raise ValueError(f"fmt: expected 'kitti' or 'tum', got {fmt!r}")
    return atomic_write(path, "\n".join(lines) + "\n")


def to_evo(poses: Any, stamps: Any = None, *, name: str | None = None) -> PosePath3D:
    """An evo trajectory from poses ``[N, 4, 4]``.

    Returns:
        ``PoseTrajectory3D`` when ``stamps`` ``[N]`` are given, else ``PosePath3D``.
    """
    arr = check_poses(poses, "poses")
    if stamps is None:
        return PosePath3D(poses_se3=list(arr), name=name)
    times = np.asarray(stamps, dtype=np.float64)
    if times.shape != (arr.shape[0],):
        raise ShapeError(f"stamps: expected shape [{arr.shape[0]}], got {list(times.shape)}")
    return PoseTrajectory3D(poses_se3=list(arr), timestamps=times, name=name)


def from_evo(traj: PosePath3D) -> tuple[np.ndarray, np.ndarray | None]:
    """Poses float64 ``[N, 4, 4]`` and timestamps ``[N]`` (``None`` for a ``PosePath3D``)."""
    if not isinstance(traj, PosePath3D):
        raise TypeError(f"traj: expected an evo PosePath3D or PoseTrajectory3D, got {type(traj).__name__}")
    stamps = np.array(traj.timestamps, dtype=np.float64) if isinstance(traj, PoseTrajectory3D) else None
    return np.array(traj.poses_se3, dtype=np.float64), stamps


SyncMethod = Literal["tum", "evo"]
#: Default association tolerance (s) of each rule: TUM's ``associate.py`` and evo's ``--t_max_diff``.
SYNC_MAX_DIFF: dict[str, float] = {"tum": 0.02, "evo": 0.01}


def associate(
    stamps_a: Any, stamps_b: Any, max_diff: float | None = None, offset: float = 0.0, *, method: SyncMethod = "tum"
) -> tuple[np.ndarray, np.ndarray]:
    """Match two lists of timestamps, by the TUM benchmark's rule or by evo's.

    - ``"tum"``, as the TUM RGB-D benchmark's ``associate.py``: every pair with
      |a - (b + offset)| < max_diff (strict) is a candidate; candidates are accepted greedily by
      increasing difference (ties: smaller a, then smaller b, then smaller index), each stamp at
      most once. Pairs come ordered by the stamp of a. Default tolerance 0.02 s.
    - ``"evo"``, exactly as evo's ``sync.associate_trajectories`` (nearest time): each stamp of the
      list with fewer entries takes its nearest neighbour in the other list when within max_diff
      (``<=``, not one-to-one: two stamps may share a neighbour). Pairs come in the order of the
      shorter list. Default tolerance 0.01 s, evo's ``--t_max_diff``.

    The two rules agree on most real files at equal tolerance; with their own defaults they do not
    (fr2/desk with its monocular ORB-SLAM keyframes: 122 pairs at TUM's 0.02 s, 118 at evo's 0.01 s).

    Args:
        stamps_a: first stamps ``[Na]`` in seconds (the ground truth in ``evaluate_ate.py``).
        stamps_b: second stamps ``[Nb]`` (the estimate); ``offset`` is added to them.
        max_diff: largest accepted difference in seconds; None: the rule's default
            (:data:`SYNC_MAX_DIFF`).
        offset: time offset added to ``stamps_b``.
        method: ``"tum"`` or ``"evo"``.

    Returns:
        ``(idx_a, idx_b)``, int arrays ``[M]`` of matched indices.
    """
    if method not in SYNC_MAX_DIFF:
        raise ValueError(f"method: expected one of {sorted(SYNC_MAX_DIFF)}, got {method!r}")
    max_diff = SYNC_MAX_DIFF[method] if max_diff is None else max_diff
    a = np.asarray(stamps_a, dtype=np.float64)
    b = np.asarray(stamps_b, dtype=np.float64)
    for arr, name in ((a, "stamps_a"), (b, "stamps_b")):
        if arr.ndim != 1:
            raise ShapeError(f"{name}: expected shape [N], got {list(arr.shape)}")
        if not np.isfinite(arr).all():
            raise DataError(f"{name}: NaN or infinite timestamp")
    if not max_diff > 0:
        raise ValueError(f"max_diff: expected a positive number of seconds, got {max_diff}")
    if method == "evo":
        return _associate_evo(a, b, max_diff, offset)
    return _associate_tum(a, b, max_diff, offset)


def _associate_evo(a: np.ndarray, b: np.ndarray, max_diff: float, offset: float) -> tuple[np.ndarray, np.ndarray]:
    """evo's ``associate_trajectories``: start from the list with fewer stamps (ties: from b)."""
    from evo.core.sync import matching_time_indices

    if b.size > a.size:
        idx_a, idx_b = matching_time_indices(a, b, max_diff, offset)
    else:
        idx_b, idx_a = matching_time_indices(b, a, max_diff, -offset)
    return np.array(idx_a, dtype=np.int64), np.array(idx_b, dtype=np.int64)


def _associate_tum(a: np.ndarray, b: np.ndarray, max_diff: float, offset: float) -> tuple[np.ndarray, np.ndarray]:
    shifted = b + offset
    order_b = np.argsort(shifted, kind="stable")
    sorted_b = shifted[order_b]
    lo = np.searchsorted(sorted_b, a - max_diff, side="left")
    hi = np.searchsorted(sorted_b, a + max_diff, side="right")
    counts = hi - lo
    cand_a = np.repeat(np.arange(a.size), counts)
    starts = np.repeat(lo - np.cumsum(counts) + counts, counts)
    cand_b = order_b[starts + np.arange(cand_a.size)] if cand_a.size else np.zeros(0, dtype=np.int64)
    diff = np.abs(a[cand_a] - (b[cand_b] + offset))
    keep = diff < max_diff
    cand_a, cand_b, diff = cand_a[keep], cand_b[keep], diff[keep]
    used_a = np.zeros(a.size, dtype=bool)
    used_b = np.zeros(b.size, dtype=bool)
    match_a: list[int] = []
    match_b: list[int] = []
    for k in np.lexsort((cand_b, cand_a, b[cand_b], a[cand_a], diff)):
        ia, ib = cand_a[k], cand_b[k]
        if not used_a[ia] and not used_b[ib]:
            used_a[ia] = used_b[ib] = True
            match_a.append(int(ia))
            match_b.append(int(ib))
    idx_a = np.array(match_a, dtype=np.int64)
    idx_b = np.array(match_b, dtype=np.int64)
    order = np.lexsort((b[idx_b], a[idx_a])) if idx_a.size else np.zeros(0, dtype=np.int64)
    return idx_a[order], idx_b[order]
