"""What a real RGB-D camera does to a perfect render (all randomised, for domain randomisation).

Depth: noise growing with the square of the distance (structured light and stereo both measure
disparity), flying pixels across depth edges, holes on the side of objects the projector cannot
see and along edges, holes on dark or shiny surfaces, quantisation of the disparity. RGB:
exposure, white balance, vignetting, blur, noise and JPEG blocks.
"""
from __future__ import annotations

import cv2
import numpy as np

from training.synthetic.textures import value_noise

SENSOR_STYLES = ("kinect", "stereo")


def sensor_depth(rng: np.random.Generator, z: np.ndarray, luma: np.ndarray, shine: np.ndarray,
                 style: str = "kinect") -> np.ndarray:
    """Noisy float32 z-depth from the perfect ``z`` (metres); holes are NaN.

    ``luma`` is the surface's albedo brightness and ``shine`` its specular highlight, both in
    [0, 1] per pixel: very dark and very shiny surfaces return no depth.
    """
    if style not in SENSOR_STYLES:
        raise ValueError(f"unknown sensor style {style!r}; choose one of {', '.join(SENSOR_STYLES)}")
    h, w = z.shape
    z = z.astype(np.float32)
    u = rng.uniform
    if style == "kinect":
        k, floor, q = u(0.4e-3, 1.8e-3), u(0.0, 0.4e-3), (u(350.0, 3000.0) if rng.random() < 0.6 else None)
        shadow_px, p_fly, p_edge = int(rng.integers(0, 9)), u(0.0, 0.5), u(0.0, 0.6)
    else:
        k, floor, q = u(0.05e-3, 0.3e-3), u(0.0, 0.2e-3), u(1800.0, 3200.0)
        shadow_px, p_fly, p_edge = int(rng.integers(0, 4)), u(0.0, 0.3), u(0.1, 0.7)

    # Axial noise, part white and part spatially correlated (the sensor's matching window).
    sigma = np.float32(floor) + np.float32(k) * z * z
    white = rng.standard_normal((h, w), dtype=np.float32)
    corr = cv2.GaussianBlur(rng.standard_normal((h, w), dtype=np.float32), (0, 0), u(1.0, 3.0))
    corr /= max(float(corr[::4, ::4].std()), 1e-9)
    mix = np.float32(u(0.2, 0.8))
    noisy = z + sigma * (mix * white + (1 - mix) * corr)

    # Flying pixels: on depth edges, values between the foreground and the background.
    z32 = z
    near = cv2.erode(z32, np.ones((3, 3), np.uint8))
    far = cv2.dilate(z32, np.ones((3, 3), np.uint8))
    edge = (far - near) > (0.006 + 0.01 * z)
    fly = edge & (rng.random((h, w), dtype=np.float32) < p_fly)
    noisy[fly] = near[fly] + rng.random(int(fly.sum()), dtype=np.float32) * (far[fly] - near[fly])

    holes = np.zeros((h, w), bool)
    # Projector shadow: background just beside (on one side of) a nearer surface is not lit.
    if shadow_px > 0:
        kernel = np.zeros((1, 2 * shadow_px + 1), np.uint8)
        if rng.random() < 0.5:
            kernel[0, :shadow_px] = 1      # nearest surface among the pixels to the left
        else:
            kernel[0, shadow_px + 1:] = 1  # ... or to the right
        side_near = cv2.erode(z32, kernel, borderType=cv2.BORDER_REPLICATE)
        holes |= (z - side_near) > (0.01 + 0.01 * z)
    # Ragged holes along edges.
    edge_wide = cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    holes |= edge_wide & (rng.random((h, w), dtype=np.float32) < p_edge)
    # Dark and shiny surfaces, in blobs rather than single pixels.
    blob = value_noise(rng, (h, w), u(4.0, 20.0), 2)
    holes |= (luma < u(0.02, 0.12)) & (blob > u(-0.5, 0.5))
    holes |= (shine > u(0.5, 0.9)) & (blob > u(-0.8, 0.3))
    # A few random dropouts, and sometimes a dead band at the left border (Kinect v1 has one).
    for _ in range(int(rng.poisson(0.7))):
        mask = np.zeros((h, w), np.uint8)
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        axes = (int(rng.integers(2, max(3, w // 30))), int(rng.integers(2, max(3, h // 30))))
        cv2.ellipse(mask, centre, axes, float(u(0, 180)), 0, 360, 1, -1)
        holes |= mask > 0
    if style == "kinect" and rng.random() < 0.3:
        holes[:, : int(rng.integers(1, 10))] = True

    if q is not None:  # disparity quantisation: steps of z^2 / q metres
        q32 = np.float32(q)
        noisy = q32 / np.maximum(np.rint(q32 / np.maximum(noisy, np.float32(1e-3))), np.float32(1.0))
    noisy[holes | ~np.isfinite(z)] = np.nan
    return noisy.astype(np.float32)


def camera_rgb(rng: np.random.Generator, linear: np.ndarray) -> np.ndarray:
    """uint8 RGB from linear radiance ``H x W x 3`` (roughly [0, 1]; brighter saturates)."""
    h, w, _ = linear.shape
    u = rng.uniform
    img = linear.astype(np.float32) * (u(0.8, 1.35) * (1 + rng.normal(0, 0.06, 3))).astype(np.float32)  # exposure, white balance
    if rng.random() < 0.5:  # vignetting
        r2 = (((np.arange(h, dtype=np.float32) - h / 2) / h) ** 2)[:, None] + (((np.arange(w, dtype=np.float32) - w / 2) / w) ** 2)[None, :]
        img *= (1 - np.float32(u(0.1, 0.5)) * r2)[..., None]
    img = np.clip(img, 0, 1) ** np.float32(1 / u(1.8, 2.4))
    img = img * np.float32(1 - u(0.0, 0.08)) + np.float32(u(0.0, 0.05))  # lifted blacks / flare
    sigma = u(0.0, 1.3)
    if sigma > 0.3:
        img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), sigma)
    img = img + np.float32(u(0.003, 0.025)) * rng.standard_normal((h, w, 1), dtype=np.float32)
    # Colour noise is coarser than the pixels (demosaicing spreads it): draw it at half size.
    chroma = rng.standard_normal(((h + 1) // 2, (w + 1) // 2, 3), dtype=np.float32)
    img = img + np.float32(u(0.0, 0.012)) * cv2.resize(chroma, (w, h), interpolation=cv2.INTER_LINEAR)
    out = np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8)
    if rng.random() < 0.5:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(55, 96))])
        if ok:
            out = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    return out
