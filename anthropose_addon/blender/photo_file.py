"""What a photo file says about itself before Blender decodes it: its size (PNG, JPEG headers) and the focal
length its camera recorded (JPEG EXIF, ``FocalLengthIn35mmFilm``).  Plain Python, no ``bpy``: read by Load Photo.
"""

from __future__ import annotations

import struct

__all__ = ["header_size", "focal_35mm"]

#: Bytes of an EXIF segment read at most (the format caps a segment at 64 KB).
MAX_EXIF_BYTES = 65535
_EXIF_IFD_POINTER, _FOCAL_35MM = 0x8769, 0xA405


def _jpeg_segments(f):
    """``(marker, payload offset, payload length)`` of each JPEG header segment, up to the start of scan."""
    f.seek(2)
    while True:
        b = f.read(1)
        while b == b"\xff":
            b = f.read(1)
        if not b:
            return
        marker = b[0]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            continue  # markers without a length
        seg = f.read(2)
        if len(seg) < 2:
            return
        n = struct.unpack(">H", seg)[0]
        if n < 2:
            return
        pos = f.tell()
        yield marker, pos, n - 2
        if marker == 0xDA:  # start of scan: the image data follows, no more headers
            return
        f.seek(pos + n - 2)


def header_size(path):
    """(width, height) from a PNG or JPEG file's header without decoding it, or None for other files.

    Lets Load Photo refuse a huge photo before Blender decodes its pixels.
    """
    try:
        with open(path, "rb") as f:
            head = f.read(26)
            if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
                return struct.unpack(">II", head[16:24])
            if head[:2] != b"\xff\xd8":
                return None
            for marker, pos, n in _jpeg_segments(f):
                if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC) and n >= 5:  # frame header
                    f.seek(pos)
                    sof = f.read(5)
                    if len(sof) < 5:
                        return None
                    h, w = struct.unpack(">HH", sof[1:5])
                    return w, h
    except OSError:
        return None
    return None


def focal_35mm(path) -> float | None:
    """The 35 mm-equivalent focal length (mm) a JPEG's EXIF records (``FocalLengthIn35mmFilm``), or None: not a
    JPEG, no EXIF, no such tag, 0 (unknown), or a malformed block (never an exception)."""
    try:
        with open(path, "rb") as f:
            if f.read(2) != b"\xff\xd8":
                return None
            for marker, pos, n in _jpeg_segments(f):
                if marker == 0xE1:
                    f.seek(pos)
                    data = f.read(min(n, MAX_EXIF_BYTES))
                    if data[:6] == b"Exif\x00\x00":
                        return _tiff_focal_35mm(data[6:])
    except OSError:
        return None
    return None


def _tiff_focal_35mm(tiff: bytes) -> float | None:
    """``FocalLengthIn35mmFilm`` of the EXIF IFD of a TIFF block (IFD0 -> ExifIFDPointer -> tag 0xA405)."""
    end = {b"II": "<", b"MM": ">"}.get(tiff[:2])
    if end is None:
        return None
    try:
        def u16(o):
            return struct.unpack_from(end + "H", tiff, o)[0]

        def u32(o):
            return struct.unpack_from(end + "I", tiff, o)[0]

        def entry(ifd, tag):
            """Offset of the value field of ``tag`` in the IFD at ``ifd``, with its type, or None."""
            for k in range(min(u16(ifd), 1000)):
                e = ifd + 2 + 12 * k
                if u16(e) == tag:
                    return e + 8, u16(e + 2)
            return None

        if u16(2) != 42:
            return None
        ptr = entry(u32(4), _EXIF_IFD_POINTER)
        if ptr is None:
            return None
        tag = entry(u32(ptr[0]), _FOCAL_35MM)
        if tag is None:
            return None
        value = u16(tag[0]) if tag[1] == 3 else u32(tag[0]) if tag[1] == 4 else 0   # SHORT (the standard) or LONG
        return float(value) if 0 < value < 5000 else None
    except struct.error:  # an offset past the block's end
        return None
