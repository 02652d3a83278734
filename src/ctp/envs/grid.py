"""A maze map as rows of characters, shared by the Maze2D and AntMaze layouts."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GridRows:
    """name and rows: one string per maze row i (top to bottom as D4RL writes it), "#" a wall;
    rows[i][j] is cell (i, j). Subclasses give the other characters their meaning."""

    name: str
    rows: tuple[str, ...]

    @property
    def height(self) -> int:
        """H, the number of rows."""
        return len(self.rows)

    @property
    def width(self) -> int:
        """W, the number of columns."""
        return len(self.rows[0])

    @property
    def walls(self) -> np.ndarray:
        """(H, W) bool, True at wall cells; walls[i, j] is row i, column j."""
        return np.array([[c == "#" for c in row] for row in self.rows], dtype=bool)
