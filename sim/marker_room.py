"""The sim room's markers: the marker map of sim/assets/quad330/scene.xml, the marker images
(printable, and the scene's PNG textures), and the sim FPV camera's detector.

- `QUAD330_SCENE_MARKERS`: where the markers hang in the sim's room (`MapMarker`, world ENU;
  tests check it against the scene).
- `marker_image` / `write_marker_textures`: the marker images; the textures of
  sim/assets/quad330/ are regenerated with
  `python -c "from sim.marker_room import write_marker_textures as w; w('sim/assets/quad330')"`.
- `marker_geom_name(id)`, `scene_markers_with(moved...)`: the panel geom of a marker, and the
  marker map of a randomized room (sim.domain_randomization moves marker 0).
- `quad330_intrinsics(width, height)`: the sim FPV camera's intrinsics (drone.xml camera
  "fpv": fovy 90 deg); `scene_detector()` / `SceneMarkerDetector()`: an ArUco detector for that
  camera and the scene's marker sizes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from pilot.highlevel.vision.detection import (DEFAULT_DICTIONARY, ArucoMarkerDetector, CameraIntrinsics, Marker,
                                              Vec3, aruco_dictionary, check_image, require_cv2)

# white margin around the marker's black border in generated images, in marker cells
# (detectors need a light quiet zone around the black square)
MARGIN_CELLS = 1
# deg: vertical field of view of the quad330's FPV camera (sim/assets/quad330/drone.xml, camera "fpv")
QUAD330_FPV_FOVY_DEG = 90.0


def marker_image(marker_id: int, cell_px: int = 32, margin_cells: int = MARGIN_CELLS,
                 dictionary: str = DEFAULT_DICTIONARY) -> np.ndarray:
    """The marker as a grayscale uint8 image (0 black, 255 white), cell_px pixels per cell,
    with a white margin of margin_cells cells on every side (4x4 dictionaries: 6 cells of
    marker incl. the black border, so 8 x cell_px pixels square with the default margin)."""
    cv2 = require_cv2()
    d = aruco_dictionary(cv2, dictionary)
    n_markers = d.bytesList.shape[0]
    if not 0 <= marker_id < n_markers:
        raise ValueError(f"marker id {marker_id} is outside {dictionary} (ids 0..{n_markers - 1})")
    if cell_px < 1 or margin_cells < 0:
        raise ValueError(f"cell_px must be >= 1 and margin_cells >= 0, got {cell_px}, {margin_cells}")
    cells = d.markerSize + 2  # data bits + the one-cell black border on each side
    img = cv2.aruco.generateImageMarker(d, marker_id, cells * cell_px, borderBits=1)
    m = margin_cells * cell_px
    return np.pad(img, m, constant_values=255)


def marker_texture_name(marker_id: int) -> str:
    return f"aruco_4x4_{marker_id}.png"


def marker_geom_name(marker_id: int) -> str:
    """The scene's visual-only panel geom that shows the marker (scene.xml "aruco_<id>"):
    sim.domain_randomization moves it."""
    return f"aruco_{marker_id}"


def write_marker_textures(directory: str | Path, ids: Sequence[int] = (0, 1, 2, 3, 4), cell_px: int = 32) -> list[Path]:
    """PNG textures of the markers (white margin included) into directory; returns the paths."""
    cv2 = require_cv2()
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in ids:
        p = directory / marker_texture_name(i)
        if not cv2.imwrite(str(p), marker_image(i, cell_px)):
            raise OSError(f"could not write {p}")
        paths.append(p)
    return paths


@dataclass(frozen=True)
class MapMarker:
    """A marker hung at a known place (a marker map). World frame ENU (x east, y north, z up)."""

    id: int
    # m: side of the black square
    size_m: float
    # m: centre of the printed face, world
    center_world: Vec3
    # unit vector: normal out of the printed face into the room, world
    normal_world: Vec3


# The markers of sim/assets/quad330/scene.xml (DICT_4X4_50), one per wall at 1.3 m and a
# small one on the east wall, the wall the drone faces at the start (yaw 0 = east).
QUAD330_SCENE_MARKERS: dict[int, MapMarker] = {
    0: MapMarker(0, 0.8, (2.99, 0.0, 1.3), (-1.0, 0.0, 0.0)),  # east wall, straight ahead at start
    1: MapMarker(1, 0.8, (0.0, 2.99, 1.3), (0.0, -1.0, 0.0)),  # north wall (left at start)
    2: MapMarker(2, 0.8, (-2.99, 0.0, 1.3), (1.0, 0.0, 0.0)),  # west wall (behind)
    3: MapMarker(3, 0.8, (0.0, -2.99, 1.3), (0.0, 1.0, 0.0)),  # south wall (right)
    4: MapMarker(4, 0.4, (2.99, -0.95, 0.9), (-1.0, 0.0, 0.0)),  # east wall, right of id 0
}


def scene_markers_with(*moved: MapMarker) -> dict[int, MapMarker]:
    """QUAD330_SCENE_MARKERS with some markers replaced (a randomized room: sim.domain_randomization
    hangs marker 0 elsewhere on its wall)."""
    out = dict(QUAD330_SCENE_MARKERS)
    for m in moved:
        if m.id not in out:
            raise ValueError(f"marker {m.id} is not in the scene (ids {sorted(out)})")
        out[m.id] = m
    return out


def quad330_intrinsics(width: int = 320, height: int = 240) -> CameraIntrinsics:
    """The sim FPV camera's intrinsics for a render size (sim.camera.CameraConfig width, height)."""
    return CameraIntrinsics.from_fovy(width, height, QUAD330_FPV_FOVY_DEG)


def scene_detector(width: int = 320, height: int = 240) -> ArucoMarkerDetector:
    """An ArUco detector for the sim's FPV camera and the scene's marker sizes."""
    return ArucoMarkerDetector(quad330_intrinsics(width, height), {m.id: m.size_m for m in QUAD330_SCENE_MARKERS.values()})


class SceneMarkerDetector:
    """scene_detector() sized by the first image it gets (the sim's FPV camera at any render
    size); later images must keep that size."""

    def __init__(self) -> None:
        require_cv2()  # import now (OpenCV's import is slow), not in the vision thread's first step
        self.detector: ArucoMarkerDetector | None = None

    def process(self, image: np.ndarray, t: float = 0.0) -> tuple[Marker, ...]:
        if self.detector is None:
            check_image(image)
            self.detector = scene_detector(image.shape[1], image.shape[0])
        return self.detector.process(image, t)

