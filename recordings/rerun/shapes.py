"""The shapes and colours the episode's entities are drawn with: oriented boxes as closed outlines
or filled, velocity arrows, covariance ellipses, and colours by belief and by interaction."""

from __future__ import annotations

import math

import numpy as np

EGO_COLOUR = (30, 144, 255)
CAR_COLOUR = (205, 205, 205)
KIND_COLOUR = {"braking": (255, 165, 0), "stopped": (230, 40, 40), "collision": (255, 0, 255)}
CV_COLOUR, CA_COLOUR = np.array([40, 120, 255]), np.array([255, 60, 40])
ELLIPSE_POINTS = 32
SIGMAS = 2.0
MIN_ELLIPSE_RADIUS = 0.6  # m: a belief a few cm wide is drawn this wide, to be seen at the junction's scale
CLOSED_BOX = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1], [1, 1]], float) / 2


def box_strips(boxes: np.ndarray) -> np.ndarray:
    """Closed (n, 5, 2) outlines of oriented rectangles given as rows (x, y, heading, length, width);
    the corners of `intersect.geometry.rectangle_corners`, first corner repeated."""
    x, y, heading, length, width = (boxes[:, i, None] for i in range(5))
    hx, hy = CLOSED_BOX[None, :, 0] * length, CLOSED_BOX[None, :, 1] * width
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([x + hx * c - hy * s, y + hx * s + hy * c], axis=-1)


def box_filled(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Filled oriented rectangles as (n, 2, 2) segments and (n,) radii: a segment along the heading,
    half a width short of each end, drawn with a radius of half the width, covers the rectangle
    (with rounded corners). Rerun's 2D boxes can neither rotate nor fill."""
    x, y, heading, length, width = (boxes[:, i] for i in range(5))
    half = np.maximum(length - width, 0.0) / 2
    dx, dy = half * np.cos(heading), half * np.sin(heading)
    return np.stack([np.stack([x - dx, y - dy], -1), np.stack([x + dx, y + dy], -1)], axis=1), width / 2


VELOCITY_SECONDS = 1.0  # an arrow spans the distance covered in this time at the current speed


def velocity_arrows(boxes: np.ndarray, speeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, 2) origins (the box fronts) and (n, 2) vectors of VELOCITY_SECONDS of travel."""
    x, y, heading, length = (boxes[:, i] for i in range(4))
    c, s = np.cos(heading), np.sin(heading)
    origins = np.stack([x + length / 2 * c, y + length / 2 * s], -1)
    return origins, np.stack([c, s], -1) * (np.asarray(speeds, float) * VELOCITY_SECONDS)[:, None]


def with_alpha(rgb: np.ndarray, alpha: int) -> np.ndarray:
    return np.concatenate([rgb, np.full((len(rgb), 1), alpha, np.uint8)], axis=1)


def covariance_ellipses(centres: np.ndarray, covs: np.ndarray, sigmas: float = SIGMAS,
                        min_radius: float = MIN_ELLIPSE_RADIUS) -> np.ndarray:
    """Closed (n, ELLIPSE_POINTS + 1, 2) outlines of the `sigmas`-sigma ellipses of (n, 2, 2)
    position covariances around (n, 2) centres, no semi-axis shorter than `min_radius`."""
    values, vectors = np.linalg.eigh(0.5 * (covs + np.swapaxes(covs, 1, 2)))
    radii = np.maximum(sigmas * np.sqrt(np.clip(values, 0.0, None)), min_radius)  # (n, 2)
    angle = np.linspace(0.0, 2 * math.pi, ELLIPSE_POINTS + 1)
    unit = np.stack([np.cos(angle), np.sin(angle)])  # (2, P)
    return np.einsum("nij,njp->npi", vectors, radii[:, :, None] * unit[None]) + centres[:, None, :]


def mu_colours(mu_ca: np.ndarray) -> np.ndarray:
    """(n, 3) colours: blue for a track believed constant-velocity, red for constant-acceleration."""
    mix = np.clip(np.asarray(mu_ca, float), 0.0, 1.0)[:, None]
    return (CV_COLOUR + mix * (CA_COLOUR - CV_COLOUR)).astype(np.uint8)


def colours(rgbs: list[tuple[int, int, int]]) -> np.ndarray:
    return np.array(rgbs, np.uint8).reshape(-1, 3)
