"""``VOSequenceEnv``: monocular visual odometry as an environment that steps through one sequence."""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import logger, spaces
from gymnasium.error import ResetNeeded

from envs.render import side_by_side, topdown_panel
from envs.sources.base import Resized, Source, Strided
from envs.sources.synthetic import SyntheticSource
from ltmvo.errors import DataError
from ltmvo.evaluation.scoring import score_trajectory
from ltmvo.evaluation.trajectory import chain
from ltmvo.geometry import se3, se3_numpy
from ltmvo.geometry.se3_numpy import rigid_inverse

__all__ = ["EpisodeMetrics", "VOSequenceEnv"]

#: Bounds of the intrinsics observation (pixels); K of any real camera lies well inside.
INTRINSICS_BOUND = 1e6
_OPTION_KEYS = ("start", "length")
_MIN_TRANSLATION = 1e-6  # m; below this a translation has no direction


def _integer(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"options[{name!r}]: expected an integer, got {value!r}")
    return int(value)


def relative_pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(rotation angle of T_true^-1 T_est, angle between their translations), radians.

    The translation angle is 0 when both translations are below 1e-6 m and pi/2 when only one
    is (a direction against no direction).
    """
    error = rigid_inverse(T_true) @ T_est
    rot = float(np.linalg.norm(se3_numpy.to_vec(error)[:3]))  # the angle, in [0, pi]
    t_est, t_true = T_est[:3, 3], T_true[:3, 3]
    n_est, n_true = float(np.linalg.norm(t_est)), float(np.linalg.norm(t_true))
    if n_est < _MIN_TRANSLATION or n_true < _MIN_TRANSLATION:
        direction = 0.0 if n_est < _MIN_TRANSLATION and n_true < _MIN_TRANSLATION else math.pi / 2
    else:
        direction = math.atan2(float(np.linalg.norm(np.cross(t_est, t_true))), float(t_est @ t_true))
    return rot, direction


def _strided(source: Source) -> str:
    """Where ``source`` keeps every n-th frame of another (through resizing): the stride and the
    frames it had, and that a smaller stride keeps more; else nothing."""
    while not isinstance(source, Strided) and isinstance(getattr(source, "source", None), Source):
        source = source.source
    if not isinstance(source, Strided) or source.stride == 1:
        return ""
    return (
        f" (a stride of {source.stride} keeps one frame in {source.stride} of the {len(source.source)} frames of "
        f"{source.source.name}: a smaller --stride keeps more)"
    )


class VOSequenceEnv(gym.Env[dict[str, np.ndarray], np.ndarray]):
    """Visual odometry through one frame sequence: see a frame, estimate the motion to it, see the next.

    ## Description

    The environment plays the frames ``start, start + 1, ..., start + length - 1`` of a
    :class:`~envs.sources.Source` (synthetic street scenes by default, or KITTI, TUM RGB-D, a
    video), I_0 .. I_{N-1} with N = ``length``. The agent answers each frame it is shown with its
    estimate of the camera motion *to* that frame, T_{t-1->t} (points of camera t-1 to camera
    t), and is then shown the next frame, so it only ever measures motion between images it has
    seen. Protocol:

    - ``reset()`` returns I_0 (nothing to estimate yet).
    - ``step(action)``: ``action`` is the estimate of T_{t-1->t} for the frame I_t the agent saw
      last (the observation of the previous reset or step). At t = 0 (the first step after a
      reset) I_0 has no predecessor: the action must still be a valid action (shape, dtype,
      finite, in the space) but is ignored, the reward is 0 and P_0 = I. For t >= 1 the estimate
      is chained, P_t = P_{t-1} T_{t-1->t}^{-1}, and rewarded against the true T_{t-1->t}.
    - The step returns I_{t+1} (``terminated=False``) while I_t was not the last frame; after the
      last frame (t = N - 1) it returns a copy of I_{N-1} again with ``terminated=True`` and the
      trajectory of all N frames (see Episode End). An episode of N frames thus takes N steps.

    Training snippets, streaming inference and property tests all go through here.

    ## Action Space

    ``Box(shape=(6,), dtype=float32)``: the 6-vector of T_{t-1->t}, rotation as axis-angle
    (Rodrigues, radians) then translation (the Monodepth2 parametrisation of
    :func:`ltmvo.geometry.se3.from_vec`). Monocular scale is free, so the translation is in any
    unit the agent likes.

    | Num | Action                  | Min              | Max             |
    |-----|-------------------------|------------------|-----------------|
    | 0-2 | rotation rx, ry, rz     | -pi              | pi              |
    | 3-5 | translation tx, ty, tz  | -max_translation | max_translation |

    Actions must be float32 arrays of shape (6,) inside these bounds (lists of numbers are
    converted); anything else, and any NaN or infinity, is an error.

    ## Observation Space

    ``Dict`` of

    | Key          | Observation                                   | Shape     | Dtype   | Min  | Max  |
    |--------------|-----------------------------------------------|-----------|---------|------|------|
    | "image"      | the frame, RGB                                | (H, W, 3) | uint8   | 0    | 255  |
    | "intrinsics" | K in pixels of the frame (pixel centres at 0) | (3, 3)    | float32 | -1e6 | 1e6  |

    ## Rewards

    With ground truth: minus the relative pose error of the action against the true
    T_{t-1->t}, ``-(rotation angle of T_true^-1 T_est + angle between the two translations)``
    in radians, in [-2 pi, 0]. The translation angle ignores the scale, which monocular VO cannot
    know; it is 0 when neither translation exceeds 1e-6 m and pi/2 when only one does. The first
    step of an episode (whose action is ignored) and every step without ground truth give 0.

    ## Starting State

    The frame ``options["start"]`` (default 0, or a uniformly random valid start drawn from
    ``np_random`` when ``random_start=True``). ``info`` of every reset and step describes the
    frame that call returns: ``"index"`` (frame number in the source), ``"timestamp"`` (s) and,
    with ground truth, ``"pose"`` (4x4 float64 camera-to-world pose from the source); and
    ``"step"``, the number of steps taken since the reset (0 at reset, N on the last step, whose
    frame is I_{N-1} again).

    ## Episode End

    - Termination: the N-th step after the reset, the one that answers the last frame I_{N-1}
      (it returns I_{N-1} again). Its ``info`` also holds ``"trajectory"`` (``[N, 4, 4]``
      float64, the chained estimates P_0 .. P_{N-1}, P_0 = I) and, with ground truth,
      ``"gt_trajectory"`` (the true poses re-expressed in the first camera's frame) and
      ``"metrics"``: the scores of :func:`ltmvo.evaluation.score_trajectory` (``"ate_m"``, ATE
      RMSE after Sim(3) alignment; ``"t_rel_percent"`` and ``"r_rel_deg_per_m"``, the KITTI
      relative errors after Sim(3), over 100-800 m or, on a path of at most 100 m, over 10-80 %
      of it as ``"lengths_m"`` records; ...), the keys of ``metrics.json``. A metric is NaN where
      it is not defined (ATE when the estimate does not move: no alignment exists). The mapping
      (:class:`EpisodeMetrics`) scores when it is first read, so episodes whose metrics nobody
      reads, such as training snippets, cost no scoring.
    - Truncation: never (``truncated`` is always False; episodes end with their frames).

    Stepping before ``reset()`` or after the terminating step raises
    ``gymnasium.error.ResetNeeded``.

    ## Arguments

    ```python
    >>> import gymnasium as gym, envs
    >>> env = gym.make("ltmvo/VOSequence-v0", height=64, width=208)
    >>> obs, info = env.reset(seed=0, options={"start": 10, "length": 5})
    >>> obs["image"].shape, obs["intrinsics"].dtype, info["index"]
    ((64, 208, 3), dtype('float32'), 10)

    ```

    | Parameter         | Default       | Meaning                                                      |
    |-------------------|---------------|--------------------------------------------------------------|
    | source            | None          | the frame source; None: ``SyntheticSource(seed=0, length=200)`` |
    | height, width     | None          | working size; the source is resized (K scaled) when it differs |
    | episode_length    | None          | frames per episode when ``options`` has no "length"; None: to the end |
    | random_start      | False         | draw the start frame from ``np_random`` when not given        |
    | max_translation   | 100.0         | bound of the translation actions                             |
    | render_mode       | None          | "rgb_array": ``render()`` returns the frame beside a top-down map |

    ## Version History

    - v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        source: Source | None = None,
        height: int | None = None,
        width: int | None = None,
        *,
        episode_length: int | None = None,
        random_start: bool = False,
        max_translation: float = 100.0,
        render_mode: str | None = None,
    ) -> None:
        if source is None:
            source = SyntheticSource(seed=0, length=200, height=height or 128, width=width or 416)
        if not isinstance(source, Source):
            raise TypeError(f"source: expected an envs.sources.Source, got {type(source).__name__}")
        src_h, src_w = source.image_size
        height, width = int(height or src_h), int(width or src_w)
        if (height, width) != (src_h, src_w):
            source = Resized(source, height, width)
        if len(source) < 2:
            raise DataError(
                f"{source.name}: an episode needs at least 2 frames, the source has {len(source)}{_strided(source)}"
            )
        if episode_length is not None and not 2 <= int(episode_length) <= len(source):
            raise ValueError(f"episode_length: expected 2..{len(source)} frames, got {episode_length!r}")
        if not (math.isfinite(max_translation) and max_translation > 0):
            raise ValueError(f"max_translation: expected a positive bound, got {max_translation!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            modes = self.metadata["render_modes"]
            raise ValueError(f"render_mode: expected None or one of {modes}, got {render_mode!r}")
        self.source = source
        self.episode_length = None if episode_length is None else int(episode_length)
        self.random_start = bool(random_start)
        self.render_mode = render_mode

        self.observation_space = spaces.Dict(
            {
                "image": spaces.Box(0, 255, (height, width, 3), np.uint8),
                "intrinsics": spaces.Box(-INTRINSICS_BOUND, INTRINSICS_BOUND, (3, 3), np.float32),
            }
        )
        high = np.array([math.pi] * 3 + [float(max_translation)] * 3, dtype=np.float32)
        self.action_space = spaces.Box(-high, high, (6,), np.float32)

        self._K = source.K.astype(np.float32)
        self._stamps = source.timestamps
        self._gt = source.poses
        self._start = 0
        self._length = 0
        self._step = -1  # steps taken since the reset; -1: no episode running
        self._actions: list[np.ndarray] = []
        self._estimate: list[np.ndarray] = []
        self._image: np.ndarray | None = None

    # -- gymnasium API ----------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        options = {} if options is None else dict(options)
        unknown = sorted(set(options) - set(_OPTION_KEYS))
        if unknown:
            raise ValueError(f"options: unknown keys {unknown}; expected some of {list(_OPTION_KEYS)}")
        n = len(self.source)
        length = options.get("length", self.episode_length)
        length = None if length is None else _integer(length, "length")
        if "start" in options:
            start = _integer(options["start"], "start")
        elif self.random_start:
            start = int(self.np_random.integers(0, n - (length or 2) + 1))
        else:
            start = 0
        if not 0 <= start <= n - 2:
            raise ValueError(f"options['start']: expected 0..{n - 2} (the source has {n} frames), got {start}")
        length = n - start if length is None else length
        if not 2 <= length <= n - start:
            raise ValueError(
                f"options['length']: expected 2..{n - start} frames from start {start} (source of {n}), got {length}"
            )
        self._start, self._length, self._step = start, length, 0
        self._actions = []
        self._estimate = [np.eye(4)]
        return self._observe(), self._info()

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._step < 0:
            raise ResetNeeded("VOSequenceEnv: call reset() before step()")
        if self._step >= self._length:
            raise ResetNeeded("VOSequenceEnv: the episode has ended (its last frame was answered); call reset()")
        vec = self._check_action(action)  # checked at t = 0 too, where it is then ignored
        t = self._step  # the agent's answer is for I_t, the frame it saw last
        reward = 0.0
        if t >= 1:
            T_est = se3_numpy.from_vec(vec)
            self._actions.append(vec)
            self._estimate.append(self._estimate[-1] @ rigid_inverse(T_est))
            if self._gt is not None:
                prev, cur = self._start + t - 1, self._start + t
                T_true = rigid_inverse(self._gt[cur]) @ self._gt[prev]
                reward = -float(sum(relative_pose_error(T_est, T_true)))
        self._step += 1
        terminated = self._step == self._length
        if terminated:  # I_{N-1} again: nothing is left to show
            obs = {"image": self._image.copy(), "intrinsics": self._K.copy()}
        else:
            obs = self._observe()
        info = self._info()
        if terminated:
            info.update(self._episode_summary())
        return obs, reward, bool(terminated), False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            logger.warn("VOSequenceEnv.render() without a render_mode; make the env with render_mode='rgb_array'")
            return None
        if self._step < 0:
            raise ResetNeeded("VOSequenceEnv: call reset() before render()")
        estimated = np.array([P[:3, 3] for P in self._estimate])
        truth = None
        if self._gt is not None:  # the true path over the same frames as the estimate
            frames = self._gt[self._start : self._start + len(self._estimate)]
            truth = (rigid_inverse(frames[0]) @ frames)[:, :3, 3]
        image = self._image if self._image is not None else self.source.image(self.frame_index)
        return side_by_side(image, topdown_panel(estimated, truth, max(image.shape[0], 160)))

    def close(self) -> None:
        self.source.close()

    # -- helpers ----------------------------------------------------------------------------------

    @property
    def frame_index(self) -> int:
        """Source index of the frame the last reset or step returned (-1 before the first reset)."""
        return -1 if self._step < 0 else self._start + min(self._step, self._length - 1)

    def _check_action(self, action: Any) -> np.ndarray:
        if isinstance(action, np.ndarray):
            if action.dtype != np.float32:
                raise TypeError(f"action: expected dtype float32, got {action.dtype} (cast with .astype(np.float32))")
            vec = action
        elif isinstance(action, (list, tuple)) and all(
            isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool) for v in action
        ):
            vec = np.asarray(action, dtype=np.float32)
        else:
            raise TypeError(f"action: expected a float32 array of shape (6,), got {type(action).__name__}")
        if vec.shape != (6,):
            raise ValueError(f"action: expected shape (6,) (axis-angle, translation), got {vec.shape}")
        if not np.isfinite(vec).all():
            raise ValueError(f"action: NaN or infinite entries: {vec.tolist()}")
        if not self.action_space.contains(vec):
            raise ValueError(
                f"action: outside the action space (|r_i| <= pi, |t_i| <= {float(self.action_space.high[3]):g}): "
                f"{vec.tolist()}"
            )
        return vec.copy()

    def _observe(self) -> dict[str, np.ndarray]:
        self._image = self.source.image(self.frame_index)
        return {"image": self._image.copy(), "intrinsics": self._K.copy()}

    def _info(self) -> dict[str, Any]:
        index = self.frame_index
        info: dict[str, Any] = {
            "index": index,
            "step": self._step,
            "timestamp": float(self._stamps[index]),
        }
        if self._gt is not None:
            info["pose"] = self._gt[index].copy()
        return info

    def _episode_summary(self) -> dict[str, Any]:
        actions = torch.from_numpy(np.stack(self._actions).astype(np.float64))
        trajectory = chain(se3.from_vec(actions).numpy())
        summary: dict[str, Any] = {"trajectory": trajectory}
        if self._gt is not None:
            frames = self._gt[self._start : self._start + self._length]
            truth = rigid_inverse(frames[0]) @ frames
            summary["gt_trajectory"] = truth
            summary["metrics"] = EpisodeMetrics(truth, trajectory)
        return summary


class EpisodeMetrics(Mapping[str, Any]):
    """``info["metrics"]`` of the terminating step: the scores of the episode, computed when first read.

    A read-only mapping with the keys of :func:`ltmvo.evaluation.score_trajectory` (Sim(3)
    alignment, relative-error lengths ``"auto"``), NaN where undefined. Nothing is scored until a
    key, the length or the items are asked for: training snippets drawn through the env never
    read it and pay nothing. Copies and pickles are plain dicts of the scores.
    """

    def __init__(self, truth: np.ndarray, estimate: np.ndarray) -> None:
        self._truth, self._estimate = truth, estimate
        self._scores: dict[str, Any] | None = None

    def _computed(self) -> dict[str, Any]:
        if self._scores is None:
            self._scores = score_trajectory(self._truth, self._estimate)
        return self._scores

    def __getitem__(self, key: str) -> Any:
        return self._computed()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._computed())

    def __len__(self) -> int:
        return len(self._computed())

    def __repr__(self) -> str:
        return f"EpisodeMetrics({self._computed()!r})"

    def __reduce__(self) -> tuple[Any, ...]:
        return dict, (self._computed(),)
