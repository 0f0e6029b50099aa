"""Calibration boards (ChArUco or checkerboard) and finding their corners in an image.

Board coordinates are OpenCV's: corner ``k`` of the inner chessboard grid lies at
``board.object_points_m[k]`` on the plane ``z = 0``, x along the rows, y down the printed image;
the board's +z points into the board (away from a camera that sees the printed face).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from spinemocap.errors import UsageError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
DICTIONARIES = {name.removeprefix("DICT_"): getattr(cv2.aruco, name) for name in dir(cv2.aruco)
                if name.startswith("DICT_") and name.count("_") >= 2}


@dataclass(frozen=True, slots=True)
class BoardSpec:
    """A printed board.

    kind : ``"charuco"`` or ``"checkerboard"``; squares_x, squares_y : squares along x and y;
    square_m : square side; marker_m : ArUco marker side (ChArUco); dictionary : ArUco dictionary name
    (e.g. ``4X4_50``), ChArUco only.
    """

    kind: Literal["charuco", "checkerboard"] = "charuco"
    squares_x: int = 7
    squares_y: int = 5
    square_m: float = 0.06
    marker_m: float = 0.045
    dictionary: str = "4X4_50"

    def __post_init__(self) -> None:
        if self.kind not in ("charuco", "checkerboard"):
            raise UsageError(f"board kind {self.kind!r}; choose one of: charuco, checkerboard")
        if not (2 <= self.squares_x <= 100 and 2 <= self.squares_y <= 100):
            raise UsageError("a board has 2..100 squares along each side")
        if not 0 < self.square_m < 10:
            raise UsageError(f"board square side {self.square_m} m is not plausible")
        if self.kind == "charuco":
            if not 0 < self.marker_m < self.square_m:
                raise UsageError("the ArUco marker must be smaller than the square")
            if self.dictionary not in DICTIONARIES:
                raise UsageError(f"unknown ArUco dictionary {self.dictionary!r}; choose one of: "
                                 + ", ".join(sorted(DICTIONARIES)))

    @classmethod
    def default_for(cls, size_px: tuple[int, int], focal_px: float, distance_m: float) -> BoardSpec:
        """A 7×5 ChArUco board about 45 % of the image wide at ``distance_m`` (squares to 5 mm)."""
        width_m = 0.45 * size_px[0] / focal_px * distance_m
        square = max(0.01, round(width_m / 7 / 0.005) * 0.005)
        return cls(square_m=square, marker_m=round(square * 0.75, 6))

    @property
    def n_corners(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)

    @property
    def object_points_m(self) -> FloatArray:
        """Inner corners ``(K, 3)`` in board coordinates, row by row (OpenCV's ChArUco corner ids)."""
        j, i = np.mgrid[1:self.squares_y, 1:self.squares_x]
        return np.stack([i.ravel() * self.square_m, j.ravel() * self.square_m, np.zeros(i.size)], axis=-1)

    def opencv_board(self) -> Any:
        if self.kind != "charuco":
            raise ValueError("only ChArUco boards have an OpenCV board object here")
        dictionary = cv2.aruco.getPredefinedDictionary(DICTIONARIES[self.dictionary])
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, dictionary)

    def describe(self) -> dict[str, object]:
        out: dict[str, object] = {"kind": self.kind, "squares": [self.squares_x, self.squares_y],
                                  "square_m": self.square_m}
        if self.kind == "charuco":
            out |= {"marker_m": self.marker_m, "dictionary": self.dictionary}
        return out


@dataclass(frozen=True, slots=True, eq=False)
class BoardDetection:
    """Corners of one board in one image: ``ids (K,)`` into :attr:`BoardSpec.object_points_m`, ``pixels (K, 2)``."""

    ids: IntArray
    pixels: FloatArray

    def __len__(self) -> int:
        return len(self.ids)


class BoardDetector:
    """Finds a board's corners, refined to sub-pixel accuracy; reuse one per board."""

    def __init__(self, board: BoardSpec, *, min_corners: int = 6) -> None:
        self.board = board
        self.min_corners = min_corners
        if board.kind == "charuco":
            params = cv2.aruco.CharucoParameters()
            params.minMarkers = 2
            marker_params = cv2.aruco.DetectorParameters()
            marker_params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
            self._charuco = cv2.aruco.CharucoDetector(board.opencv_board(), params, marker_params)

    def detect(self, image: NDArray[np.uint8]) -> BoardDetection | None:
        """Corners in an RGB or gray image, or None when fewer than ``min_corners`` are found."""
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        if self.board.kind == "charuco":
            corners, ids, _, _ = self._charuco.detectBoard(gray)
            if ids is None or len(ids) < self.min_corners:
                return None
            pixels = np.asarray(corners, dtype=np.float32).reshape(-1, 2)
            # ChArUco corners are interpolated from the markers; refine them on the chessboard itself
            window = _refine_window(self.board, pixels, np.asarray(ids).reshape(-1))
            criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
            refined = cv2.cornerSubPix(gray, pixels.reshape(-1, 1, 2).copy(), (window, window), (-1, -1), criteria)
            return BoardDetection(ids=np.asarray(ids, dtype=np.int64).reshape(-1),
                                  pixels=np.asarray(refined, dtype=float).reshape(-1, 2))
        pattern = (self.board.squares_x - 1, self.board.squares_y - 1)
        found, corners = cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_ACCURACY)
        if not found:
            return None
        return BoardDetection(ids=np.arange(self.board.n_corners, dtype=np.int64),
                              pixels=np.asarray(corners, dtype=float).reshape(-1, 2))


def _refine_window(board: BoardSpec, pixels: NDArray[np.float32], ids: NDArray[np.int64]) -> int:
    """Half-window for cornerSubPix: inside the white margin around a ChArUco marker (or a third of a
    checkerboard square) of the smallest square seen, between 2 and 15 px."""
    if len(ids) < 2:
        return 3
    obj = board.object_points_m[ids][:, :2]
    d_px = np.linalg.norm(pixels[:, None] - pixels[None], axis=-1)
    d_m = np.linalg.norm(obj[:, None] - obj[None], axis=-1)
    ok = d_m > 0
    px_per_square = float(np.min(d_px[ok] / d_m[ok])) * board.square_m
    share = (1 - board.marker_m / board.square_m) / 2 * 0.9 if board.kind == "charuco" else 1 / 3
    return int(np.clip(px_per_square * share, 2, 15))
