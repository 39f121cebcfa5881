"""PNG files of the dataset format: a deterministic encoder and a checking reader.

The encoder is minimal (one IDAT chunk, fixed zlib level, no ancillary chunks, no
timestamps), so the same array always gives the same bytes; any PNG reader (Pillow here)
reads its output.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

__all__ = ["encode_png", "write_png", "read_png", "PNG_COMPRESS_LEVEL"]

# Fixed PNG settings: same arrays -> same bytes. Level 1 because zlib dominates write time
# and the depth/instance images compress well anyway.
PNG_COMPRESS_LEVEL = 1


def encode_png(array: np.ndarray) -> bytes:
    """PNG bytes of an 8-bit RGB (H,W,3) or 16-bit grey (H,W) array.

    A minimal encoder (one IDAT chunk, fixed zlib level, no ancillary chunks): the same array
    gives the same bytes, and it is ~2.5x faster than Pillow's adaptive-filter encoder on
    640x480 frames. RGB rows use filter 0 (none), 16-bit rows filter 2 (up), which suits
    smooth depth. Any PNG reader (Pillow here) reads the result.
    """
    a = np.asarray(array)
    if a.ndim == 3 and a.shape[2] == 3:
        a = np.ascontiguousarray(a, dtype=np.uint8)
        H, W = a.shape[:2]
        rows = a.reshape(H, W * 3)
        colour_type, depth, filt = 2, 8, 0
    elif a.ndim == 2:
        H, W = a.shape
        rows = np.ascontiguousarray(a, dtype=">u2").view(np.uint8).reshape(H, W * 2)
        colour_type, depth, filt = 0, 16, 2
    else:
        raise ValueError(f"encode_png: expected (H,W,3) uint8 or (H,W) uint16, got shape {a.shape}")
    raw = np.empty((H, rows.shape[1] + 1), dtype=np.uint8)
    raw[:, 0] = filt
    if filt == 2:
        raw[0, 1:] = rows[0]
        np.subtract(rows[1:], rows[:-1], out=raw[1:, 1:])  # uint8 arithmetic wraps mod 256
    else:
        raw[:, 1:] = rows

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", W, H, depth, colour_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
            + chunk(b"IDAT", zlib.compress(raw.tobytes(), PNG_COMPRESS_LEVEL)) + chunk(b"IEND", b""))


def write_png(path: str, array: np.ndarray) -> bytes:
    """Write an 8-bit RGB (H,W,3) or a 16-bit grey (H,W) PNG (see :func:`encode_png`);
    returns the bytes written."""
    data = encode_png(array)
    try:
        with open(path, "wb") as f:
            f.write(data)
    except OSError as exc:
        from .atomic import named_os_error

        raise named_os_error(exc, path) from None
    return data


def read_png(path: str, kind: str, size: tuple | None = None) -> np.ndarray:
    """Read rgb (H,W,3 uint8) or a 16-bit image (H,W uint16); errors name the file.

    ``size`` ``(width, height)``: the size the image must have, checked from its header
    before a pixel is decoded (a corrupt header cannot make the decoder allocate a giant
    image)."""
    from PIL import Image  # Pillow only where a PNG is read

    try:
        with Image.open(path) as img:
            if img.format != "PNG":
                raise ValueError(f"{path}: not a PNG file (Pillow reads it as {img.format})")
            if size is not None and tuple(img.size) != tuple(size):
                raise ValueError(f"{path}: size {img.size[0]}x{img.size[1]} differs from the expected "
                                 f"{size[0]}x{size[1]}")
            img.load()
            mode = img.mode
            arr = np.asarray(img)
    except FileNotFoundError:
        raise OSError(f"{path}: file missing") from None
    # OSError: unreadable or truncated data; SyntaxError: Pillow's error for broken chunks;
    # DecompressionBombError: declared size beyond Pillow's own limit; zlib/struct errors
    except (OSError, SyntaxError, Image.DecompressionBombError, zlib.error, struct.error, EOFError) as exc:
        raise OSError(f"{path}: cannot read PNG ({exc})") from None
    except ValueError as exc:  # Pillow's own for some broken chunks ("Truncated IHDR chunk")
        if str(path) in str(exc):
            raise
        raise ValueError(f"{path}: cannot read PNG ({exc})") from None
    if kind == "rgb":
        if mode == "RGBA":
            arr = arr[..., :3]
        elif mode == "L":
            arr = np.repeat(arr[..., None], 3, axis=2)
        elif mode != "RGB":
            raise ValueError(f"{path}: expected an 8-bit RGB PNG, got mode {mode}")
        return np.ascontiguousarray(arr, dtype=np.uint8)
    # 16-bit grey: Pillow gives I;16 (or I, 32-bit, in older versions / some encoders)
    if mode not in ("I;16", "I;16B", "I;16L", "I", "L"):
        raise ValueError(f"{path}: expected a 16-bit grey PNG, got mode {mode}")
    if arr.ndim != 2:
        raise ValueError(f"{path}: expected a single-channel image, got shape {arr.shape}")
    if mode == "I" and (arr.min(initial=0) < 0 or arr.max(initial=0) > 65535):
        raise ValueError(f"{path}: values outside uint16 range")
    return np.ascontiguousarray(arr.astype(np.uint16))
