"""Loading user images for the sketch networks: one BGR uint8 array, or a clear InputError.

Handles what people feed a sketch tool: scans, phone photos of a page (big, EXIF-rotated),
PNGs with transparency (composited on white), grey or 16-bit files, GIFs (the first frame of
an animation). Refuses what would only
produce a confusing failure later: missing, unreadable, corrupt, empty (one flat colour) or
absurdly large images.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import InputError

MAX_FILE_BYTES = 100 * 1024 * 1024      # 100 MB on disk
MAX_PIXELS = 50_000_000                 # 50 Mpix decoded
MIN_SIDE = 16                           # smaller than this is not a drawing
WORK_MAX_SIDE = 2048                    # big photos are reduced to this before framing


def _cv2():
    import cv2  # imported lazily: the core must stay importable without OpenCV installed
    return cv2


def _check_header_size(data: bytes, name: str) -> None:
    """Refuse huge images from their header before decoding them (no 50k x 50k allocation)."""
    w = h = None
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24 and data[12:16] == b"IHDR":
        w, h = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    elif data[:4] == b"GIF8" and len(data) >= 10:
        w, h = int.from_bytes(data[6:8], "little"), int.from_bytes(data[8:10], "little")
    if w is not None and w * h > MAX_PIXELS:
        raise InputError(f"{name}: image is too large ({w}x{h} = {w * h / 1e6:.0f} Mpix; "
                         f"the limit is {MAX_PIXELS / 1e6:.0f} Mpix)")


def to_bgr(image: np.ndarray, name: str = "image") -> np.ndarray:
    """Any decoded array (grey, grey+alpha, BGR, BGRA; uint8/uint16/float) -> BGR uint8,
    transparency composited on white."""
    img = np.asarray(image)
    if img.ndim not in (2, 3) or img.size == 0:
        raise InputError(f"{name}: not an image array (shape {img.shape})")
    if img.dtype == np.uint16:
        img = (img // 257).astype(np.uint8)
    elif img.dtype.kind == "f":
        img = np.clip(img * (255.0 if img.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
    elif img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    if img.ndim == 2:
        img = img[:, :, None]
    c = img.shape[2]
    if c == 1:
        return np.repeat(img, 3, axis=2)
    if c == 2:  # grey + alpha
        a = img[:, :, 1:2].astype(np.float32) / 255.0
        g = img[:, :, :1].astype(np.float32) * a + 255.0 * (1.0 - a)
        return np.repeat(np.clip(g + 0.5, 0, 255).astype(np.uint8), 3, axis=2)
    if c == 4:
        a = img[:, :, 3:4].astype(np.float32) / 255.0
        bgr = img[:, :, :3].astype(np.float32) * a + 255.0 * (1.0 - a)
        return np.clip(bgr + 0.5, 0, 255).astype(np.uint8)
    if c == 3:
        return np.ascontiguousarray(img)
    raise InputError(f"{name}: unsupported channel count {c}")


def load_image(path, max_side: int | None = None) -> np.ndarray:
    """Read an image file into a BGR uint8 array (H, W, 3).

    Raises InputError (one line, naming the file) for a missing, unreadable, corrupt, empty,
    tiny or huge image. ``max_side`` optionally shrinks the result (keeping aspect ratio).
    """
    cv2 = _cv2()
    p = Path(os.fspath(path))
    name = p.name
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if not p.is_file():
        raise InputError(f"{p}: not a file")
    size = p.stat().st_size
    if size == 0:
        raise InputError(f"{name}: the file is empty")
    if size > MAX_FILE_BYTES:
        raise InputError(f"{name}: file is too large ({size / 1e6:.0f} MB; "
                         f"the limit is {MAX_FILE_BYTES / 1e6:.0f} MB)")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(f"{name}: cannot read the file ({exc.strerror or exc})") from None
    _check_header_size(data, name)
    buf = np.frombuffer(data, np.uint8)
    img = None
    try:
        # IMREAD_UNCHANGED keeps alpha and 16 bits; EXIF orientation is applied separately.
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    except cv2.error:
        img = None
    if img is None and data[:4] == b"GIF8":
        img = _gif_first_frame(p)
    if img is None:
        raise InputError(f"{name}: not a readable image (corrupt file or unsupported format)")
    h, w = img.shape[:2]
    if h * w > MAX_PIXELS:
        raise InputError(f"{name}: image is too large ({w}x{h} = {w * h / 1e6:.0f} Mpix; "
                         f"the limit is {MAX_PIXELS / 1e6:.0f} Mpix)")
    if min(h, w) < MIN_SIDE:
        raise InputError(f"{name}: image is too small ({w}x{h}; at least {MIN_SIDE} px a side)")
    img = _apply_exif_orientation(img, data)
    bgr = to_bgr(img, name)
    if int(bgr.max()) - int(bgr.min()) < 8:
        raise InputError(f"{name}: the image is empty (a single flat colour, nothing drawn)")
    if max_side is not None and max(bgr.shape[:2]) > max_side:
        s = max_side / max(bgr.shape[:2])
        bgr = cv2.resize(bgr, (max(1, round(bgr.shape[1] * s)), max(1, round(bgr.shape[0] * s))),
                         interpolation=cv2.INTER_AREA)
    return bgr


def _gif_first_frame(path: Path):
    """The first frame of a GIF (still or animated), BGR, or None. OpenCV's image codecs do
    not read GIF; its FFmpeg video reader does."""
    cv2 = _cv2()
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    try:
        ok, frame = cap.read() if cap.isOpened() else (False, None)
    except cv2.error:
        ok, frame = False, None
    finally:
        cap.release()
    return frame if ok and frame is not None and frame.size else None


def exif_orientation(data: bytes) -> int:
    """The EXIF orientation tag (1-8) of a JPEG file's bytes; 1 when there is none."""
    if data[:2] != b"\xff\xd8":
        return 1
    i = 2
    while i + 4 <= len(data) and data[i] == 0xFF:
        kind = data[i + 1]
        if kind == 0xDA:                      # start of scan: no more metadata
            break
        if kind in (0x01, 0xD8) or 0xD0 <= kind <= 0xD7:
            i += 2
            continue
        size = int.from_bytes(data[i + 2:i + 4], "big")
        seg = data[i + 4:i + 2 + size]
        if kind == 0xE1 and seg[:6] == b"Exif\0\0":
            tiff = seg[6:]
            order = {b"II": "little", b"MM": "big"}.get(tiff[:2])
            if order is None or len(tiff) < 8:
                return 1
            ifd = int.from_bytes(tiff[4:8], order)
            if ifd + 2 > len(tiff):
                return 1
            for k in range(int.from_bytes(tiff[ifd:ifd + 2], order)):
                e = tiff[ifd + 2 + 12 * k:ifd + 14 + 12 * k]
                if len(e) == 12 and int.from_bytes(e[:2], order) == 0x0112:
                    v = int.from_bytes(e[8:10], order)
                    return v if 1 <= v <= 8 else 1
            return 1
        i += 2 + size
    return 1


def _apply_exif_orientation(img: np.ndarray, data: bytes) -> np.ndarray:
    """Phone photos store rotation in EXIF; IMREAD_UNCHANGED ignores it, so apply it here."""
    orient = exif_orientation(data)
    if orient == 1:
        return img
    cv2 = _cv2()
    if orient in (5, 6, 7, 8):                # 90 degree turns (5, 7: with a mirror)
        img = cv2.rotate(img, cv2.ROTATE_90_CLOCKWISE if orient in (5, 6)
                         else cv2.ROTATE_90_COUNTERCLOCKWISE)
        return cv2.flip(img, 1) if orient in (5, 7) else img
    if orient == 3:
        return cv2.rotate(img, cv2.ROTATE_180)
    return cv2.flip(img, 1 if orient == 2 else 0)   # 2: mirrored, 4: upside-down mirror
