"""Frame sources: the built-in synthetic scenes, KITTI odometry and raw, TUM RGB-D, video files,
folders of images.

Every source is a finite, indexable sequence of :class:`Frame` (image, intrinsics, timestamp,
ground-truth camera-to-world pose or ``None``); :class:`Resized` and :class:`Strided` adapt one to
a working size (scaling K) and frame rate; :class:`FrameCache` keeps a source's images in memory
once read, for training, which reads them many times.
"""

from envs.sources.base import Frame, Resized, Source, Strided, frame_names, origin_frames
from envs.sources.cached import FrameCache
from envs.sources.images import ImageFolder
from envs.sources.io import read_image
from envs.sources.kitti import KittiOdometry, KittiRaw, oxts_to_poses, read_calib
from envs.sources.synthetic import (
    SyntheticSequence,
    SyntheticSource,
    SyntheticSplit,
    kitti_like_intrinsics,
    synthetic_split,
)
from envs.sources.tum import TUM_CAMERAS, TumRgbd
from envs.sources.video import VideoFile

__all__ = [
    "TUM_CAMERAS",
    "Frame",
    "FrameCache",
    "ImageFolder",
    "KittiOdometry",
    "KittiRaw",
    "Resized",
    "Source",
    "Strided",
    "SyntheticSequence",
    "SyntheticSource",
    "SyntheticSplit",
    "TumRgbd",
    "VideoFile",
    "frame_names",
    "kitti_like_intrinsics",
    "origin_frames",
    "oxts_to_poses",
    "read_calib",
    "read_image",
    "synthetic_split",
]
