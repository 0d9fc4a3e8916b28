"""Lane-camera polynomials to the road-frame quantities of the model (docs/from-your-car.md).

A lane camera reports the lane centre line in the vehicle frame (ISO 8855: origin at the
centre of gravity, x forward, y left) as ``y(x) = c0 + c1·x + c2·x² + c3·x³``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["TRAVEL", "LaneGeometry", "lane_geometry", "shift_polynomial"]

_KNOTS = 8  # knots of the curvature profile over the camera's range
TRAVEL = 20.0  # m: how far the car may move on one report (a dropout's length at speed)


def shift_polynomial(coefficients: np.ndarray, camera_x: float) -> np.ndarray:
    """Re-express polynomials about the camera (``camera_x`` m ahead of the centre of
    gravity) about the centre of gravity: ``y(x) = p(x − camera_x)``.

    ``coefficients`` has shape ``(n, 4)`` (``c0 … c3``); returns the same shape.
    """
    out = np.zeros_like(coefficients)
    a = -camera_x
    for k in range(4):
        for j in range(k + 1):
            out[:, j] += coefficients[:, k] * math.comb(k, j) * a ** (k - j)
    return out


class LaneGeometry:
    """Road-frame quantities of a set of lane polynomials (arrays, one entry per report).

    Attributes
    ----------
    y_cg : numpy.ndarray
        Lateral offset of the centre of gravity from the lane centre, m (> 0 left of it).
    psi_l : numpy.ndarray
        Heading error, rad (> 0 when the car points left of the lane).
    rho : numpy.ndarray
        Lane curvature at the centre of gravity's foot point, 1/m (> 0 left bend).
    roads : list of Track
        Per report, the road ahead it describes, starting at the foot point of the centre
        of gravity (arc length 0) in its direction: what
        :meth:`~mpc_share.road.Track.tangent_far_angle` takes for the far angle
        (docs/model.md) as the car moves on until the next report.
    """

    def __init__(self, y_cg: np.ndarray, psi_l: np.ndarray, rho: np.ndarray, roads: list):
        self.y_cg, self.psi_l, self.rho, self.roads = y_cg, psi_l, rho, roads


def lane_geometry(coefficients: np.ndarray, lane_width: np.ndarray, view_range: float
                  ) -> LaneGeometry:
    """Offset, heading error, curvature and the road ahead from lane polynomials.

    The centre of gravity is projected onto the polynomial (its foot point ``x*``): the
    offset is the signed distance to it, the heading error ``−atan(y'(x*))`` and the
    curvature ``y''/(1 + y'²)^(3/2)``. The road ahead is the polynomial's curvature
    profile from the foot point to ``view_range`` (m ahead of the centre of gravity), held
    constant beyond it, long enough for the tangent point's search from up to
    :data:`TRAVEL` metres further on.

    Parameters
    ----------
    coefficients : numpy.ndarray
        ``(n, 4)``: ``c0`` (m), ``c1`` (rad), ``c2`` (1/m), ``c3`` (1/m²) per report.
    lane_width : numpy.ndarray
        Lane width per report, m.
    view_range : float
        How far ahead the polynomial describes the road, m.

    Returns
    -------
    LaneGeometry
    """
    from mpc_share.road import FAR_SEARCH, MEASURED_STRAIGHT, track_from_curvature

    c0, c1, c2, c3 = coefficients.T

    def slope(x):
        return c1 + 2 * c2 * x + 3 * c3 * x**2

    def bend(x):
        return 2 * c2 + 6 * c3 * x

    x = np.zeros(c0.size)
    for _ in range(4):  # Newton on d/dx (x² + y²)/2 = x + y·y' = 0
        y = c0 + c1 * x + c2 * x**2 + c3 * x**3
        gradient = x + y * slope(x)
        x = x - gradient / (1.0 + slope(x) ** 2 + y * bend(x))
    y = c0 + c1 * x + c2 * x**2 + c3 * x**3
    direction = np.arctan(slope(x))
    # The car (origin) relative to the foot point, along the lane's left normal.
    y_cg = x * np.sin(direction) - y * np.cos(direction)
    psi_l = -direction
    rho = bend(x) / (1.0 + slope(x) ** 2) ** 1.5
    roads = []
    fraction = np.linspace(0.0, 1.0, _KNOTS)
    for i in range(c0.size):
        xs = x[i] + fraction * max(view_range - x[i], 1.0)
        ys = c1[i] + 2 * c2[i] * xs + 3 * c3[i] * xs**2
        arc = np.sqrt(1.0 + ys**2)
        s = np.concatenate(([0.0], np.cumsum(0.5 * (arc[1:] + arc[:-1]) * np.diff(xs))))
        kappa = (2 * c2[i] + 6 * c3[i] * xs) / arc**3
        if s[-1] < FAR_SEARCH + TRAVEL:
            s = np.append(s, FAR_SEARCH + TRAVEL)
            kappa = np.append(kappa, kappa[-1])
        roads.append(track_from_curvature(s, kappa, float(lane_width[i]), "lane",
                                          MEASURED_STRAIGHT))
    return LaneGeometry(y_cg, psi_l, rho, roads)
