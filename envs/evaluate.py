"""Run a streaming VO agent through ``VOSequenceEnv`` over a source and score its trajectory.

The agent is anything with ``reset(observation)`` (the first frame) and ``act(observation) ->
float32 [6]`` (T^_{t-1->t} for the frame just given), e.g. :class:`ltmvo.agent.StreamingVO`.

Protocol (the env's, see :class:`~envs.vo_sequence.VOSequenceEnv`): ``reset()`` returns I_0 and
each ``step(action)`` takes the estimate of T_{t-1->t} for the frame I_t the agent saw last, then
returns the next frame. So :func:`evaluate_agent` hands the agent I_0 through ``reset``, steps once
with a zero action (at t = 0 the env ignores it: I_0 has no predecessor), and from then on steps
with the agent's answer to each frame the env returned, until the env terminates after the answer
to the last frame. The env chains, rewards and scores exactly the agent's answers.

Progress: :func:`frame_bar` is the one bar over frames (with frames/s, on stderr) that the streaming
validation, the evaluation and the feature cache show; pass its ``update`` as ``on_frame``.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from tqdm import tqdm

from envs.sources.base import Source
from envs.vo_sequence import VOSequenceEnv
from ltmvo.evaluation.scoring import Lengths, score_trajectory

__all__ = ["Agent", "evaluate_agent", "episode_frames", "frame_bar", "trajectory_metrics"]


class Agent(Protocol):
    """What :func:`evaluate_agent` drives (:class:`ltmvo.agent.StreamingVO` is one)."""

    def reset(self, observation: dict[str, np.ndarray]) -> Any: ...

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray: ...


def frame_bar(total: int, desc: str, *, disable: bool = False, leave: bool = True) -> tqdm:
    """A progress bar over ``total`` frames, showing frames/s, written to ``sys.stderr``.

    stdout stays free for what a recipe prints (its results table). ``disable``: no output at all
    (``--quiet``, ranks other than 0).
    """
    return tqdm(total=total, desc=desc, unit="frame", file=sys.stderr, disable=disable, leave=leave, dynamic_ncols=True)


def episode_frames(source: Source, start: int = 0, length: int | None = None) -> int:
    """How many frames :func:`evaluate_agent` streams for ``start`` and ``length`` (what the env plays)."""
    available = max(len(source) - start, 0)
    return available if length is None else min(length, available)


def trajectory_metrics(gt: np.ndarray, est: np.ndarray, *, lengths: Lengths = "auto", step: int = 10) -> dict[str, Any]:
    """The scores of :func:`ltmvo.evaluation.score_trajectory` after Sim(3) alignment (its keys and NaN policy).

    Args:
        gt: ground-truth camera-to-world poses ``[N, 4, 4]``.
        est: estimated poses ``[N, 4, 4]``, matched by index.
        lengths: segment lengths (m) of the relative errors; ``"auto"``: KITTI's 100..800 m on a
            path longer than 100 m, else 10..80 % of the path (not KITTI figures; ``lengths_m``
            records them).
        step: frames between segment starts (the devkit's 10).
    """
    return score_trajectory(gt, est, align="sim3", lengths=lengths, step=step)


def evaluate_agent(
    agent: Agent,
    source: Source,
    *,
    height: int | None = None,
    width: int | None = None,
    start: int = 0,
    length: int | None = None,
    lengths: Lengths = "auto",
    step: int = 10,
    on_frame: Callable[[int], object] | None = None,
) -> tuple[np.ndarray, np.ndarray | None, dict[str, Any]]:
    """Stream ``agent`` through one episode of :class:`VOSequenceEnv` on ``source``.

    Args:
        agent: has ``reset(observation)`` and ``act(observation) -> float32 [6]``.
        source: the frames.
        height, width: the env's working size (None: the source's own); an agent with another
            input size resizes the observations itself.
        start: first frame of the episode.
        length: frames of the episode (None: to the end of the source).
        lengths: segment lengths (m) of the relative errors, see :func:`trajectory_metrics`.
        step: frames between segment starts of the relative errors.
        on_frame: called as ``on_frame(1)`` after each frame the env returned (I_0 included), e.g.
            a :func:`frame_bar`'s ``update``; it sees :func:`episode_frames` calls in all.

    Returns:
        ``(trajectory, gt, metrics)``: the chained estimate ``[N, 4, 4]`` (P_0 = I, the env's
        ``info["trajectory"]``), the ground truth ``[N, 4, 4]`` in the first camera's frame (None
        without ground truth) and the metrics: :func:`trajectory_metrics` of the two (with ground
        truth only; the keys of ``metrics.json`` and of the env's ``info["metrics"]``, which is
        not read, so the episode is scored once) and ``"mean_reward"``, the env's mean reward over
        the N - 1 scored steps (the first step, whose action the env ignores, is left out; 0
        without ground truth).
    """
    env = VOSequenceEnv(source, height, width)
    try:
        options: dict[str, int] = {"start": start}
        if length is not None:
            options["length"] = length
        obs, _ = env.reset(options=options)
        agent.reset(obs)
        if on_frame is not None:
            on_frame(1)
        action = np.zeros(6, np.float32)  # the first step answers I_0, which has no predecessor: ignored
        terminated, rewards, info = False, [], {}
        while not terminated:
            obs, reward, terminated, _, info = env.step(action)
            rewards.append(reward)
            if not terminated:
                action = np.asarray(agent.act(obs))
                if on_frame is not None:
                    on_frame(1)
    finally:
        env.close()
    trajectory = info["trajectory"]
    gt = info.get("gt_trajectory")
    metrics: dict[str, Any] = {}
    if gt is not None:
        metrics = trajectory_metrics(gt, trajectory, lengths=lengths, step=step)
    scored = rewards[1:]  # rewards[0] answers I_0: always 0, not a measurement
    metrics["mean_reward"] = float(np.mean(scored)) if scored else math.nan
    return trajectory, gt, metrics
