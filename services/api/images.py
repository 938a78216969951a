"""The image files of ``POST /v1/estimate``: which camera each belongs to, and their decoding.

A file's dimensions are read from its header (PNG ``IHDR``, JPEG start-of-frame) and checked against its camera
before anything is decoded, so a small file declaring a huge image costs nothing. RGB images are 8-bit colour
PNG or JPEG, decoded straight to grey (the keypoint search works on intensities); depth images are single-channel
16-bit PNG in millimetres.
"""

from __future__ import annotations

import struct

import cv2
import numpy as np

from services.api.errors import GatewayError, TooLarge, WrongType
from shared.dataset import PNG_SIGNATURE
from shared.rig import Camera

IMAGE_TYPES = {"rgb": ("image/png", "image/jpeg"), "depth": ("image/png",)}
PNG_COLOURS = {0: "grey", 2: "RGB", 3: "palette", 4: "grey-alpha", 6: "RGBA"}  # IHDR colour types
JPEG_FRAMES = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}  # SOF markers


def image_pairs(
    files: dict[str, tuple[bytes, str | None]], cameras: dict[str, Camera], max_file_bytes: int
) -> dict[str, dict[str, bytes]]:
    """``files[field] = (bytes, content type)`` with fields ``rgb_<camera_id>`` and ``depth_<camera_id>`` -> per
    camera its two files, checked against ``cameras`` (by id), the per-file limit and the content types."""
    pairs: dict[str, dict[str, tuple[bytes, str | None]]] = {}
    for field, item in files.items():
        kind, _, cid = field.partition("_")
        if kind not in IMAGE_TYPES or not cid:
            raise GatewayError(f"unexpected field {field!r}: send rgb_<camera_id> and depth_<camera_id> files")
        if cid not in cameras:
            raise GatewayError(f"unknown camera {cid!r}; the model has {sorted(cameras)}")
        pairs.setdefault(cid, {})[kind] = item
    if not pairs:
        raise GatewayError("no images: send rgb_<camera_id> and depth_<camera_id> files for the model's cameras")
    for cid, got in pairs.items():
        for kind in IMAGE_TYPES:
            if kind not in got:
                raise GatewayError(f"camera {cid}: {'rgb' if kind == 'depth' else 'depth'}_{cid} without {kind}_{cid}")
        for kind, (data, ctype) in got.items():
            if len(data) > max_file_bytes:
                raise TooLarge(f"{kind}_{cid} is {len(data)} bytes, over the {max_file_bytes}-byte limit")
            if ctype and ctype not in IMAGE_TYPES[kind]:
                raise WrongType(f"{kind}_{cid} is {ctype}; it must be one of {', '.join(IMAGE_TYPES[kind])}")
    return {cid: {kind: data for kind, (data, _) in got.items()} for cid, got in pairs.items()}


def png_header(data: bytes) -> tuple[int, int, int, int] | None:
    """Width, height, bit depth and colour type from a PNG's ``IHDR`` (None for anything else)."""
    if len(data) < 26 or not data.startswith(PNG_SIGNATURE) or data[12:16] != b"IHDR":
        return None
    width, height = struct.unpack(">II", data[16:24])
    return width, height, data[24], data[25]


def jpeg_size(data: bytes) -> tuple[int, int] | None:
    """Width and height from a JPEG's start-of-frame segment (None for anything else)."""
    if not data.startswith(b"\xff\xd8"):
        return None
    i = 2
    while i + 9 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # markers without a length
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if marker in JPEG_FRAMES:
            height, width = struct.unpack(">HH", data[i + 5 : i + 9])
            return width, height
        i += 2 + length
    return None


def _check_size(name: str, size: tuple[int, int], camera: Camera) -> None:
    if size != (camera.width, camera.height):
        raise GatewayError(f"{name} is {size[0]}x{size[1]}; camera {camera.id} is {camera.width}x{camera.height}")


def decode_pair(camera: Camera, pair: dict[str, bytes]) -> tuple[np.ndarray, np.ndarray]:
    """One camera's (image (H, W) uint8 grey, depth (H, W) uint16 mm), checked against the camera from the files'
    headers first, then decoded."""
    cid = camera.id
    rgb, depth = pair["rgb"], pair["depth"]
    png = png_header(rgb)
    if png is not None:
        if png[2] != 8 or png[3] not in (2, 3, 6):
            colour = PNG_COLOURS.get(png[3], f"colour type {png[3]}")
            raise GatewayError(
                f"rgb_{cid} must be an 8-bit colour image; this PNG is {colour}, {png[2]} bits per sample"
            )
        _check_size(f"rgb_{cid}", png[:2], camera)
    else:
        size = jpeg_size(rgb)
        if size is None:
            raise GatewayError(f"rgb_{cid} is not a readable image: neither a PNG nor a JPEG header")
        _check_size(f"rgb_{cid}", size, camera)
    header = png_header(depth)
    if header is None:
        raise GatewayError(f"depth_{cid} is not a readable image: depth must be a 16-bit PNG")
    if header[2] != 16 or header[3] != 0:
        colour = PNG_COLOURS.get(header[3], f"colour type {header[3]}")
        raise GatewayError(
            f"depth_{cid} must be a single-channel 16-bit PNG in millimetres; this PNG is {colour}, {header[2]} bits"
        )
    _check_size(f"depth_{cid}", header[:2], camera)
    image = cv2.imdecode(np.frombuffer(rgb, np.uint8), cv2.IMREAD_GRAYSCALE)
    if image is None or image.shape != (camera.height, camera.width):
        raise GatewayError(f"rgb_{cid} is not a readable image")
    depth_mm = cv2.imdecode(np.frombuffer(depth, np.uint8), cv2.IMREAD_UNCHANGED)
    if depth_mm is None or depth_mm.dtype != np.uint16 or depth_mm.shape != (camera.height, camera.width):
        raise GatewayError(f"depth_{cid} is not a readable image")
    return image, depth_mm
