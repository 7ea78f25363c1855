"""The street scene of the synthetic source: what stands where, what it looks like.

Everything is a surface of fixed, view-independent colour (Lambertian, constant light), so a
surface point looks the same from every camera position. The scene has:

- the ground plane, ``CAMERA_HEIGHT`` below the road centre line;
- oriented boxes standing on the ground, generated lazily per 12 m cell of the road's arc length
  from a hash of (seed, cell): a building on either side (setback 7-14 m, heights 5-22 m, with
  gaps), a second row of tall buildings 22-45 m out, parked cars and poles at the kerb. A box that
  would come within 1.2 m of the road centre line anywhere (inner side of a turn) is dropped. Only
  a bounded number of cells is kept in memory, so a path of any length costs the same memory;
- a backdrop: a vertical cylinder around the whole path, 250 m beyond its farthest point, so
  that every ray hits something at finite depth.

Textures are band-limited noise in surface coordinates (metres): octave k is noise whose spectrum
is a one-octave band around wavelength ``OCTAVE_WAVELENGTHS[k]`` (periodic tiles, so sampling is
a bilinear lookup). The renderer fades each octave out where its wavelength falls below two pixel
footprints, which removes the aliasing that would make textures flicker between frames.
"""

from __future__ import annotations

from collections import OrderedDict
from functools import lru_cache

import numpy as np

from envs.sources.synthetic.path import CAMERA_HEIGHT, DrivingPath

__all__ = [
    "BOX_COLUMNS",
    "CELL_LENGTH",
    "OCTAVE_WAVELENGTHS",
    "StreetScene",
    "chroma",
    "noise_tiles",
]

CELL_LENGTH = 12.0
#: Texels per tile side; tile A holds octaves 0-3 (period 40.96 m), tile B octaves 4-7 (10.24 m).
TILE_SIZE = 512
TILE_PERIODS = (40.96, 10.24)
#: Nominal wavelength (m) of each texture octave.
OCTAVE_WAVELENGTHS = np.array([20.48, 10.24, 5.12, 2.56, 1.28, 0.64, 0.32, 0.16])

#: Columns of a box row: centre (x, z), unit "across" axis e1 = (ex, ez) (the along axis is
#: e2 = (-ez, ex)), half sizes along e1 and e2, y of top and bottom (y down), colour, texture
#: contrast and texture offsets (m).
BOX_COLUMNS = ("cx", "cz", "ex", "ez", "h1", "h2", "ytop", "ybot", "r", "g", "b", "contrast", "tu", "tv")
_COL = {name: i for i, name in enumerate(BOX_COLUMNS)}

_FACADE_COLOURS = np.array(
    [
        [182, 160, 130],
        [150, 90, 70],
        [200, 195, 180],
        [120, 120, 125],
        [170, 140, 100],
        [95, 100, 115],
        [210, 180, 150],
    ],
    dtype=np.float64,
)
_CAR_COLOURS = np.array(
    [[180, 30, 30], [30, 60, 150], [220, 220, 220], [40, 40, 45], [140, 140, 150], [200, 170, 40], [40, 110, 60]],
    dtype=np.float64,
)
GROUND_COLOUR = np.array([105.0, 102.0, 98.0])
GROUND_CONTRAST = 0.3
BACKDROP_COLOUR = np.array([150.0, 165.0, 185.0])
BACKDROP_CONTRAST = 0.25
#: Direction towards the sun (y down, so its y is negative); shading is baked into face colours.
SUN = np.array([0.45, -0.8, 0.35]) / np.linalg.norm([0.45, -0.8, 0.35])

# Cells whose boxes stay cached; a frame needs about 40 (from 90 m behind to 400 m ahead).
_CACHE_CELLS = 256
# Boxes must keep this distance (m) from the road centre line, where the camera drives.
_CLEARANCE = 1.2


@lru_cache(maxsize=8)
def noise_tiles(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Two periodic noise tiles ``[512, 512, 4]`` float32, one octave per channel (RMS 1/sqrt(8)).

    Channel k of tile A has its spectrum in the octave band around 2^(k+1) cycles per tile (of
    40.96 m), channel k of tile B around 2^(k+3) cycles per tile (of 10.24 m): together the octaves
    of ``OCTAVE_WAVELENGTHS``. The bands are cos^2 windows in log-frequency, so neighbouring octaves
    overlap smoothly and their sum has no gaps.
    """
    rng = np.random.default_rng([int(seed), 0x7E47])
    freq = np.fft.fftfreq(TILE_SIZE, d=1.0 / TILE_SIZE)
    radius = np.hypot(freq[:, None], freq[None, :])
    radius[0, 0] = 1e-9
    tiles = []
    for first_cycles in (2, 8):
        channels = []
        for k in range(4):
            octave = np.log2(radius / (first_cycles * 2**k))
            window = np.where(np.abs(octave) < 1.0, np.cos(0.5 * np.pi * octave) ** 2, 0.0)
            noise = np.fft.ifft2(np.fft.fft2(rng.standard_normal((TILE_SIZE, TILE_SIZE))) * window).real
            # Unit RMS per octave, scaled so that the sum of all eight octaves has unit RMS.
            channels.append(noise / (noise.std() * np.sqrt(8.0)))
        tiles.append(np.ascontiguousarray(np.stack(channels, -1), dtype=np.float32))
    return tiles[0], tiles[1]


def chroma(seed: int) -> np.ndarray:
    """``[3]`` RGB direction (zero mean) along which the two coarsest octaves shift the hue."""
    rng = np.random.default_rng([int(seed), 0xC010])
    direction = rng.standard_normal(3)
    direction -= direction.mean()
    return (0.5 * direction / np.linalg.norm(direction)).astype(np.float32)


class StreetScene:
    """Boxes along a :class:`DrivingPath`, generated lazily per cell, plus ground and backdrop.

    Args:
        path: the driving path the street follows.
        seed: the scene's seed (cells hash it with their index).

    Attributes:
        ground_y: y of the ground plane (world, y down).
        backdrop_centre: ``[2]`` world (x, z) of the backdrop cylinder's axis.
        backdrop_radius: its radius (m).
    """

    def __init__(self, path: DrivingPath, seed: int) -> None:
        self.path = path
        self.seed = int(seed)
        self.ground_y = CAMERA_HEIGHT
        span = (path.line_s >= path.arc[0] - 100.0) & (path.line_s <= path.arc[-1] + 500.0)
        pts = path.line_xz[span]
        self.backdrop_centre = 0.5 * (pts.min(0) + pts.max(0))
        self.backdrop_radius = float(np.linalg.norm(pts - self.backdrop_centre, axis=1).max() + 250.0)
        self._cells: OrderedDict[int, np.ndarray] = OrderedDict()
        self._window: tuple[tuple[int, int], np.ndarray] | None = None

    def boxes(self, s_from: float, s_to: float) -> np.ndarray:
        """All boxes of the cells overlapping arc lengths [s_from, s_to]: ``[n, len(BOX_COLUMNS)]``."""
        span = (int(np.floor(s_from / CELL_LENGTH)), int(np.floor(s_to / CELL_LENGTH)))
        if self._window is None or self._window[0] != span:  # consecutive frames mostly share it
            self._window = (span, np.concatenate([self.cell(c) for c in range(span[0], span[1] + 1)], axis=0))
        return self._window[1]

    def cell(self, index: int) -> np.ndarray:
        """The boxes of cell ``index`` (arc lengths [12 index, 12 (index + 1)) m), cached."""
        cached = self._cells.get(index)
        if cached is not None:
            self._cells.move_to_end(index)
            return cached
        boxes = self._make_cell(index)
        self._cells[index] = boxes
        if len(self._cells) > _CACHE_CELLS:
            self._cells.popitem(last=False)
        return boxes

    def _make_cell(self, index: int) -> np.ndarray:
        rng = np.random.default_rng([self.seed, index + (1 << 30), 0xCE11])
        s_mid = (index + 0.5) * CELL_LENGTH
        (centre,), (heading,) = self.path.centre_line(np.array([s_mid]))
        along = np.array([np.sin(heading), np.cos(heading)])
        across = np.array([np.cos(heading), -np.sin(heading)])  # to the right of the road
        rows: list[list[float]] = []

        def add(
            offset_across: float,
            offset_along: float,
            half_across: float,
            half_along: float,
            height: float,
            colour: np.ndarray,
            contrast: float,
            yaw_jitter: float = 0.0,
        ) -> None:
            c, s = np.cos(yaw_jitter), np.sin(yaw_jitter)
            e1 = c * across + s * along
            xz = centre + offset_across * across + offset_along * along
            rows.append(
                [
                    xz[0],
                    xz[1],
                    e1[0],
                    e1[1],
                    half_across,
                    half_along,
                    self.ground_y - height,
                    self.ground_y,
                    *colour,
                    contrast,
                    rng.uniform(0, 40.96),
                    rng.uniform(0, 40.96),
                ]
            )

        for side in (-1.0, 1.0):
            setback = rng.uniform(7.0, 14.0)
            if rng.random() < 0.85:
                gap = 0.0 if rng.random() < 0.6 else rng.uniform(1.0, 4.0)
                depth = rng.uniform(8.0, 20.0)
                colour = _FACADE_COLOURS[rng.integers(len(_FACADE_COLOURS))] * rng.uniform(0.85, 1.15, 3)
                height = rng.uniform(5.0, 22.0) if rng.random() < 0.8 else rng.uniform(22.0, 40.0)
                add(
                    side * (setback + depth / 2),
                    0.0,
                    depth / 2,
                    (CELL_LENGTH - gap) / 2,
                    height,
                    colour,
                    rng.uniform(0.2, 0.35),
                )
            if rng.random() < 0.6:
                depth = rng.uniform(10.0, 25.0)
                colour = _FACADE_COLOURS[rng.integers(len(_FACADE_COLOURS))] * rng.uniform(0.7, 1.0, 3)
                add(
                    side * (rng.uniform(22.0, 45.0) + depth / 2),
                    rng.uniform(-2.0, 2.0),
                    depth / 2,
                    rng.uniform(4.0, 6.0),
                    rng.uniform(12.0, 40.0),
                    colour,
                    rng.uniform(0.2, 0.35),
                )
            kerb = min(rng.uniform(3.6, 5.0), setback - 1.6)
            for slot in (-3.0, 3.0):
                if rng.random() < 0.35:
                    colour = _CAR_COLOURS[rng.integers(len(_CAR_COLOURS))] * rng.uniform(0.85, 1.1, 3)
                    add(
                        side * kerb,
                        slot + rng.uniform(-0.6, 0.6),
                        rng.uniform(0.85, 0.95),
                        rng.uniform(2.0, 2.4),
                        rng.uniform(1.4, 1.6),
                        colour,
                        rng.uniform(0.15, 0.3),
                        rng.uniform(-0.05, 0.05),
                    )
            if rng.random() < 0.3:
                add(
                    side * (setback - 0.6),
                    rng.uniform(-5.0, 5.0),
                    0.13,
                    0.13,
                    rng.uniform(4.0, 8.0),
                    np.array([110.0, 110.0, 115.0]) * rng.uniform(0.8, 1.2),
                    0.3,
                )
        boxes = np.array(rows, dtype=np.float64).reshape(-1, len(BOX_COLUMNS))
        return boxes[self._clear_of_road(boxes, s_mid)]

    def _clear_of_road(self, boxes: np.ndarray, s_mid: float) -> np.ndarray:
        """Which boxes keep ``_CLEARANCE`` from the centre line within 160 m of arc of the cell."""
        if boxes.shape[0] == 0:
            return np.zeros(0, dtype=bool)
        pts, _ = self.path.centre_line(np.arange(s_mid - 160.0, s_mid + 160.0, 1.0))
        rel = pts[None, :, :] - boxes[:, None, 0:2]
        e1 = boxes[:, None, 2:4]
        e2 = np.stack([-e1[..., 1], e1[..., 0]], -1)
        d1 = np.abs(np.sum(rel * e1, -1)) - boxes[:, None, _COL["h1"]]
        d2 = np.abs(np.sum(rel * e2, -1)) - boxes[:, None, _COL["h2"]]
        outside = np.hypot(np.maximum(d1, 0.0), np.maximum(d2, 0.0))
        distance = np.where((d1 < 0) & (d2 < 0), np.maximum(d1, d2), outside)
        return distance.min(axis=1) >= _CLEARANCE
