"""Filmstrip of one trial: a frame at the end of each phase, side by side, as PNG bytes.

MuJoCo renders offscreen through EGL or OSMesa, chosen by ``MUJOCO_GL`` before ``mujoco`` is
first imported; :func:`renderer` sets ``MUJOCO_GL=egl`` when nothing is set and no display is
available. The Debian packages it needs: ``libegl1 libegl-mesa0 libgl1-mesa-dri`` for EGL
(software rendering by llvmpipe when there is no GPU), or ``libosmesa6`` with ``MUJOCO_GL=osmesa``.
When rendering is not available, :func:`renderer` returns ``(None, reason)`` and everything else
works as before.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Sequence
from typing import Any

import numpy as np


def renderer(model: Any, width: int, height: int) -> tuple[Any, str]:
    """A ``mujoco.Renderer`` for ``model``, or ``(None, reason)`` when none can be made."""
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"  # only effective before mujoco's first import
    try:
        import mujoco

        return mujoco.Renderer(model, height=height, width=width), "ok"
    except Exception as exc:  # no GL library, no device, buffer too small ...
        return None, f"rendering unavailable ({type(exc).__name__}: {exc})".strip()


def png_bytes(image: np.ndarray) -> bytes:
    """Encode an (h, w, 3) uint8 RGB image as PNG (zlib only, no imaging library)."""
    img = np.ascontiguousarray(image, dtype=np.uint8)
    h, w = img.shape[:2]
    raw = b"".join(b"\x00" + img[r].tobytes() for r in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


def filmstrip(frames: Sequence[np.ndarray], gap: int = 4) -> bytes:
    """Frames (each (h, w, 3) uint8) side by side with a white gap, as PNG bytes."""
    if not frames:
        raise ValueError("no frames")
    h = max(f.shape[0] for f in frames)
    parts = []
    for i, f in enumerate(frames):
        pad = np.full((h, f.shape[1], 3), 255, np.uint8)
        pad[: f.shape[0]] = f
        parts.append(pad)
        if i < len(frames) - 1:
            parts.append(np.full((h, gap, 3), 255, np.uint8))
    return png_bytes(np.concatenate(parts, axis=1))
