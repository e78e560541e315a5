"""The archive as a picture (Fig. 5 style), ROS-free.

:class:`ArchiveView` rebuilds each arm's elites from the trial records (``/qd/trial``): a bin keeps
the highest fitness offered to it (the paper's replacement rule), and trials of the ``shared``
phase feed every arm, as in the protocol. :func:`render` draws one row per arm and one 12 x 12
heatmap (dX right, dY up) per yaw bin, colour = fitness (viridis), empty bins dark grey;
:func:`encode_png` gives the bytes of a ``sensor_msgs/CompressedImage`` (format ``png``).
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import numpy.typing as npt

SHARED_ARM = "shared"
STATUS_OK = 0
ARMS_OF_PROTOCOL = {
    "paper": ("map_elites", "random"),
    "map_elites": ("map_elites",),
    "random": ("random",),
}
EMPTY_RGB = (225, 225, 225)
BACKGROUND_RGB = (255, 255, 255)

RgbImage = npt.NDArray[np.uint8]


@dataclass
class ArchiveView:
    """Per-arm elite fitness grids, fed with trial records."""

    shape: tuple[int, int, int] = (12, 12, 6)
    fitness_max: float = 3.0
    arms: dict[str, npt.NDArray[np.float64]] = field(default_factory=dict)
    trials: int = 0
    last_trial_id: int = -1
    experiment_id: str = ""
    _shared: list[tuple[tuple[int, int, int], float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if len(self.shape) != 3 or any(int(n) < 1 for n in self.shape):
            raise ValueError(f"grid shape must be 3 positive ints, got {self.shape}")
        self.shape = (int(self.shape[0]), int(self.shape[1]), int(self.shape[2]))

    def _grid(self, arm: str) -> npt.NDArray[np.float64]:
        if arm not in self.arms:
            grid = np.full(self.shape, np.nan)
            for index, fitness in self._shared:
                _offer(grid, index, fitness)
            self.arms[arm] = grid
        return self.arms[arm]

    def add(
        self,
        experiment_id: str,
        protocol: str,
        arm: str,
        trial_id: int,
        status: int,
        bin_index: tuple[int, ...] | list[int],
        fitness: float,
    ) -> bool:
        """Offer one trial record; True when the picture changed.

        A record of another experiment starts a new view (the planner moved on).
        """
        if experiment_id != self.experiment_id:
            self.arms.clear()
            self._shared.clear()
            self.trials = 0
            self.experiment_id = experiment_id
        self.trials += 1
        self.last_trial_id = max(self.last_trial_id, int(trial_id))
        for name in ARMS_OF_PROTOCOL.get(protocol, ()):
            self._grid(name)
        if status != STATUS_OK or len(bin_index) != 3 or not math.isfinite(fitness):
            return False
        index = (int(bin_index[0]), int(bin_index[1]), int(bin_index[2]))
        if any(not 0 <= i < n for i, n in zip(index, self.shape, strict=True)):
            return False
        if arm == SHARED_ARM:
            self._shared.append((index, float(fitness)))
            targets = [a for a in self.arms if a != SHARED_ARM] or [SHARED_ARM]
            changed = False
            for name in targets:
                changed |= _offer(self._grid(name), index, fitness)
            return changed
        return _offer(self._grid(arm), index, fitness)

    def elites(self, arm: str) -> int:
        """Filled bins of ``arm``."""
        grid = self.arms.get(arm)
        return 0 if grid is None else int(np.isfinite(grid).sum())


def _offer(grid: npt.NDArray[np.float64], index: tuple[int, int, int], fitness: float) -> bool:
    current = grid[index]
    if math.isnan(current) or fitness > current:
        grid[index] = fitness
        return True
    return False


@lru_cache(maxsize=1)
def _viridis() -> npt.NDArray[np.uint8]:
    from matplotlib import colormaps

    lut = colormaps["viridis"](np.linspace(0.0, 1.0, 256))[:, :3]
    return np.asarray(np.round(lut * 255), dtype=np.uint8)


def colourise(values: npt.NDArray[np.float64], vmax: float) -> RgbImage:
    """Fitness array → RGB (viridis over 0..vmax, NaN = empty grey)."""
    lut = _viridis()
    finite = np.isfinite(values)
    idx = np.zeros(values.shape, dtype=np.intp)
    idx[finite] = np.clip(np.round(values[finite] / vmax * 255), 0, 255).astype(np.intp)
    rgb = lut[idx]
    rgb[~finite] = EMPTY_RGB
    return np.asarray(rgb, dtype=np.uint8)


@dataclass(frozen=True)
class Geometry:
    """Pixel layout of the rendered picture."""

    cell: int = 10
    gap: int = 8
    label_height: int = 14
    margin: int = 6


def render(
    view: ArchiveView,
    arms: list[str] | None = None,
    geometry: Geometry = Geometry(),
    labels: bool = True,
) -> RgbImage:
    """Draw the view: rows = arms, columns = yaw bins; each panel ``nx x ny`` cells.

    Panel cell ``(ix, iy)`` is at column ``ix`` from the left and row ``iy`` from the bottom
    (dY up), as in Fig. 5.
    """
    names = arms if arms is not None else sorted(view.arms) or [SHARED_ARM]
    nx, ny, npsi = view.shape
    g = geometry
    pw, ph = nx * g.cell, ny * g.cell
    row_h = g.label_height + ph + g.gap
    width = 2 * g.margin + npsi * pw + (npsi - 1) * g.gap
    height = 2 * g.margin + g.label_height + len(names) * row_h
    image = np.full((height, width, 3), BACKGROUND_RGB, dtype=np.uint8)
    for r, arm in enumerate(names):
        grid = view.arms.get(arm, np.full(view.shape, np.nan))
        for k in range(npsi):
            panel = colourise(grid[:, :, k].T[::-1, :], view.fitness_max)  # rows: dY descending
            panel = np.repeat(np.repeat(panel, g.cell, axis=0), g.cell, axis=1)
            top = g.margin + g.label_height + r * row_h + g.label_height
            left = g.margin + k * (pw + g.gap)
            image[top : top + ph, left : left + pw] = panel
    if labels:
        image = _draw_labels(image, view, names, geometry)
    return image


def _draw_labels(image: RgbImage, view: ArchiveView, names: list[str], g: Geometry) -> RgbImage:
    from PIL import Image, ImageDraw

    nx, ny, npsi = view.shape
    pw, ph = nx * g.cell, ny * g.cell
    row_h = g.label_height + ph + g.gap
    pil = Image.fromarray(image)
    draw = ImageDraw.Draw(pil)
    step = 360.0 / npsi
    for k in range(npsi):
        lo = -180.0 + k * step
        draw.text(
            (g.margin + k * (pw + g.gap), g.margin),
            f"dPsi {lo:+.0f}..{lo + step:+.0f}",
            fill=(0, 0, 0),
        )
    for r, arm in enumerate(names):
        top = g.margin + g.label_height + r * row_h
        text = f"{arm}: {view.elites(arm)} elites / {nx * ny * npsi} bins"
        if view.last_trial_id >= 0:
            text += f"  (after trial {view.last_trial_id})"
        draw.text((g.margin, top), text, fill=(0, 0, 0))
    return np.asarray(pil, dtype=np.uint8)


def encode_png(rgb: RgbImage) -> bytes:
    """PNG bytes of an RGB image."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(rgb).save(buffer, format="PNG", optimize=False)
    return buffer.getvalue()


#: viz_publisher's ``archive_image``: which archive it draws, on which topic, from which records.
ARCHIVE_IMAGES = ("shared", "own", "none")


def archive_image_topics(mode: str) -> tuple[str, str] | None:
    """(image topic, trial-record topic) of an ``archive_image`` mode; None: no image.

    ``shared``: the experiment's archive, ``/viz/archive_image`` from every ``/qd/trial``
    (one robot, or one viz_publisher of a fleet sharing one archive). ``own``: the robot's own
    archive (a fleet's ``archive_scope: per_robot``), relative ``viz/archive_image`` from the
    robot's records on relative ``qd/trial`` (``/robot_1/...`` in namespace ``/robot_1``).
    ``none``: no image (the other robots of a fleet sharing one archive).
    """
    if mode == "shared":
        return "/viz/archive_image", "/qd/trial"
    if mode == "own":
        return "viz/archive_image", "qd/trial"
    if mode == "none":
        return None
    raise ValueError(f"archive_image must be one of {list(ARCHIVE_IMAGES)}, got {mode!r}")
