"""Sensor noise.

Depth (``default``): the Kinect noise model of C. V. Nguyen, S. Izadi and D. Lovell, "Modeling Kinect Sensor
Noise for Improved 3D Reconstruction and Tracking", 3DIMPVT 2012. Axial noise grows with distance and with the
angle theta between the surface normal and the viewing ray:
``sigma_z(z, theta) = 0.0012 + 0.0019 (z - 0.4)^2 + 0.0001 / sqrt(z) * theta^2 / (pi/2 - theta)^2`` metres.
On top of it: quantisation to 1 mm (the 16-bit millimetre format), dropouts at grazing angles (theta beyond
``GRAZING`` are invalid) and at depth discontinuities (a pixel whose 3x3 neighbourhood spans more than
``EDGE_JUMP`` is dropped with probability ``EDGE_DROP``, as structured-light sensors lose the edges of
foreground objects).

RGB: optional additive Gaussian noise in 8-bit levels.
"""

from __future__ import annotations

import cv2
import numpy as np

GRAZING = np.deg2rad(78.0)
# Depth noise (sigma, metres, facing the camera) beyond which a link's depth is too noisy to learn it from. A
# tower crane at scales of its 6 m jib, seen by the fitted rig: at half, its trolley and hook 2.9 and 3.2 m off
# (13 and 16 mm), right in 2 of 3 seeds; at three quarters, 4.3 and 4.8 m off (30 and 38 mm), 0 of 3 (the hook
# in no body); at full size, 5.7 and 6.4 m off (55 and 69 mm), no track on either.
NOISY = 0.025
EDGE_JUMP = 0.03  # metres
EDGE_DROP = 0.7


def incidence_angle(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Angle (H, W) radians between the surface normal and the viewing ray, from depth (H, W) metres.

    With ``p = z r``, ``r = (x, y, 1)`` the normalised ray, the normal of the surface is proportional to
    ``(-z_u, -z_v, x z_u + y z_v + z / f)`` and its dot product with ``r`` is ``z / f``, so the angle needs only
    the depth gradients ``z_u``, ``z_v`` (per pixel).
    """
    h, w = depth.shape
    z = depth.astype(np.float32)
    f = np.float32(K[1, 1])
    x = ((np.arange(w, dtype=np.float32) - np.float32(K[0, 2])) / np.float32(K[0, 0]))[None, :]
    y = ((np.arange(h, dtype=np.float32) - np.float32(K[1, 2])) / f)[:, None]
    kernel = np.array([[-0.5, 0.0, 0.5]], np.float32)
    zu = cv2.filter2D(z, -1, kernel, borderType=cv2.BORDER_REPLICATE)
    zv = cv2.filter2D(z, -1, kernel.T, borderType=cv2.BORDER_REPLICATE)
    nz = x * zu + y * zv + z / f
    n_norm = np.sqrt(zu * zu + zv * zv + nz * nz)
    r_norm = np.sqrt(x * x + y * y + 1.0)
    cos = np.abs(z / f) / np.maximum(n_norm * r_norm, np.float32(1e-12))
    return np.arccos(np.clip(cos, 0.0, 1.0))


def depth_sigma(z: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Axial standard deviation (metres) of Nguyen et al. at depth ``z`` and incidence ``theta``."""
    theta = np.minimum(theta, np.float32(np.deg2rad(89.0)))
    grazing = theta * theta / (np.float32(np.pi / 2) - theta) ** 2
    return 0.0012 + 0.0019 * (z - 0.4) ** 2 + 0.0001 / np.sqrt(np.maximum(z, 1e-3)) * grazing


def noisy_depth(depth: np.ndarray, K: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Depth (H, W) float32 metres with the default noise, quantised to 1 mm; 0 where invalid."""
    depth = depth.astype(np.float32)
    valid = depth > 0
    theta = incidence_angle(depth, K)
    noise = rng.standard_normal(depth.shape, dtype=np.float32) * depth_sigma(np.where(valid, depth, 1.0), theta)
    out = np.round((depth + noise) * 1000.0) / np.float32(1000.0)
    box = np.ones((3, 3), np.uint8)
    lo = cv2.erode(np.where(valid, depth, np.float32(1e3)), box)
    hi = cv2.dilate(depth, box)
    edge = (hi - lo) > EDGE_JUMP
    drop = ~valid | (theta > GRAZING) | (edge & (rng.random(depth.shape, dtype=np.float32) < EDGE_DROP))
    out[drop] = 0.0
    return out


def noisy_rgb(rgb: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    if sigma <= 0:
        return rgb
    return np.clip(rgb + rng.normal(0.0, sigma, rgb.shape), 0, 255).astype(np.uint8)
