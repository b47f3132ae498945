"""RGB8 numpy arrays <-> ``pelican.v1.Image`` / ``Video`` messages.

The API's images are RGB, 8 bits per channel, row-major with a top-left origin
(``common.proto``). Requests carry them as ``RawImage`` (exact bytes with an explicit shape,
nothing to decode on the server) unless the caller asks for PNG, which this module writes
itself with :mod:`zlib` so that no imaging library is needed to send images. Frames the server
returns are requested as raw RGB8 by default; PNG or JPEG frames are decoded with Pillow when
it is installed (``pip install pelican-client[png]``).
"""

from __future__ import annotations

import io
import struct
import zlib
from typing import Literal, Sequence

import numpy as np

from pelican_client.v1 import common_pb2

__all__ = [
    "ImageEncoding",
    "check_rgb8",
    "check_video",
    "image_to_proto",
    "video_to_proto",
    "image_from_proto",
    "encode_png",
]

ImageEncoding = Literal["raw", "png"]

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# IHDR: 8 bits per sample, colour type 2 (RGB), deflate, adaptive filtering, no interlace.
_PNG_BIT_DEPTH = 8
_PNG_COLOUR_RGB = 2


def _describe(array: object) -> str:
    if isinstance(array, np.ndarray):
        return f"an array of shape {array.shape} and dtype {array.dtype}"
    return f"a {type(array).__name__}"


def check_rgb8(name: str, image: object) -> np.ndarray:
    """Returns ``image`` as a C-contiguous uint8 array of shape [H, W, 3], or raises ValueError.

    Other dtypes are refused rather than converted: whether floats mean [0, 1] or [0, 255] is the
    caller's knowledge, and a silent guess would corrupt the observation.
    """
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{name} must be a numpy array of shape [H, W, 3], got {_describe(image)}")
    if image.dtype != np.uint8:
        raise ValueError(
            f"{name} must have dtype uint8 (RGB8), got {image.dtype}; convert explicitly, "
            "e.g. (x * 255).round().astype(np.uint8) for floats in [0, 1]"
        )
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"{name} must have shape [H, W, 3] (RGB), got {image.shape}")
    if image.shape[0] < 1 or image.shape[1] < 1:
        raise ValueError(f"{name} must be at least 1x1 pixels, got shape {image.shape}")
    return np.ascontiguousarray(image)


def check_video(name: str, video: object) -> np.ndarray:
    """Returns ``video`` as uint8 [T, H, W, 3] with T >= 1, or raises ValueError."""
    if not isinstance(video, np.ndarray):
        raise ValueError(
            f"{name} must be a numpy array of shape [T, H, W, 3], got {_describe(video)}"
        )
    if video.dtype != np.uint8:
        raise ValueError(f"{name} must have dtype uint8 (RGB8), got {video.dtype}")
    if video.ndim != 4 or video.shape[3] != 3:
        raise ValueError(f"{name} must have shape [T, H, W, 3] (RGB frames), got {video.shape}")
    if video.shape[0] < 1 or video.shape[1] < 1 or video.shape[2] < 1:
        raise ValueError(f"{name} must hold at least one frame of at least 1x1, got {video.shape}")
    return np.ascontiguousarray(video)


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    crc = zlib.crc32(kind + data) & 0xFFFFFFFF
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)


def encode_png(rgb: np.ndarray, level: int = 6) -> bytes:
    """A PNG file of an RGB8 [H, W, 3] array (filter type 0 on every row)."""
    rgb = check_rgb8("image", rgb)
    height, width, _ = rgb.shape
    header = struct.pack(">IIBBBBB", width, height, _PNG_BIT_DEPTH, _PNG_COLOUR_RGB, 0, 0, 0)
    rows = np.empty((height, 1 + width * 3), dtype=np.uint8)
    rows[:, 0] = 0  # filter type None
    rows[:, 1:] = rgb.reshape(height, width * 3)
    return (
        PNG_SIGNATURE
        + _png_chunk(b"IHDR", header)
        + _png_chunk(b"IDAT", zlib.compress(rows.tobytes(), level))
        + _png_chunk(b"IEND", b"")
    )


def image_to_proto(name: str, image: object, encoding: ImageEncoding = "raw") -> common_pb2.Image:
    """An ``Image`` message: ``RawImage`` by default, or a PNG file in ``encoded``."""
    rgb = check_rgb8(name, image)
    if encoding == "raw":
        height, width, _ = rgb.shape
        return common_pb2.Image(
            raw=common_pb2.RawImage(width=width, height=height, rgb8=rgb.tobytes())
        )
    if encoding == "png":
        return common_pb2.Image(encoded=encode_png(rgb))
    raise ValueError(f"image encoding must be 'raw' or 'png', got {encoding!r}")


def video_to_proto(
    name: str, video: object, fps: float = 0.0, encoding: ImageEncoding = "raw"
) -> common_pb2.Video:
    """A ``Video`` message from a [T, H, W, 3] uint8 array, one ``Image`` per frame."""
    frames = check_video(name, video)
    if not np.isfinite(fps) or fps < 0:
        raise ValueError(f"fps of {name} must be finite and >= 0 (0 = unknown), got {fps}")
    return common_pb2.Video(
        frames=[image_to_proto(f"{name}[{t}]", frame, encoding) for t, frame in enumerate(frames)],
        fps=fps,
    )


def image_from_proto(image: common_pb2.Image) -> np.ndarray:
    """The RGB8 [H, W, 3] array of an ``Image`` the server returned."""
    kind = image.WhichOneof("data")
    if kind == "raw":
        raw = image.raw
        expected = raw.width * raw.height * 3
        if len(raw.rgb8) != expected:
            raise ValueError(
                f"server sent a {raw.width}x{raw.height} raw image with {len(raw.rgb8)} bytes, "
                f"expected {expected}"
            )
        return np.frombuffer(raw.rgb8, dtype=np.uint8).reshape(raw.height, raw.width, 3)
    if kind == "encoded":
        return _decode_with_pillow(image.encoded)
    raise ValueError("server sent an image with neither raw nor encoded data")


def _decode_with_pillow(data: bytes) -> np.ndarray:
    try:
        from PIL import Image as PilImage
    except ImportError as missing:
        raise RuntimeError(
            "decoding PNG/JPEG frames needs Pillow (pip install pelican-client[png]); "
            "or ask for raw frames (frame_format='raw', the default)"
        ) from missing
    with PilImage.open(io.BytesIO(data)) as decoded:
        return np.asarray(decoded.convert("RGB"), dtype=np.uint8)


def images_from_proto(images: Sequence[common_pb2.Image]) -> list[np.ndarray]:
    return [image_from_proto(image) for image in images]
