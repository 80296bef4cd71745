"""JPEG bytes with an EXIF block, for the photo-file tests of both tiers.  No bpy."""

import struct


def exif_segment(focal, order="<", tag_type=3):
    """An APP1 EXIF segment whose EXIF IFD holds FocalLengthIn35mmFilm = ``focal``."""
    bo = b"II" if order == "<" else b"MM"
    p = lambda fmt, *v: struct.pack(order + fmt, *v)
    # TIFF header, IFD0 at 8 with one entry (ExifIFDPointer -> 26), the EXIF IFD at 26 with one entry
    ifd0 = p("H", 1) + p("HHI", 0x8769, 4, 1) + p("I", 26) + p("I", 0)
    value = p("HH", focal, 0) if tag_type == 3 else p("I", focal)
    exif_ifd = p("H", 1) + p("HHI", 0xA405, tag_type, 1) + value + p("I", 0)
    tiff = bo + p("H", 42) + p("I", 8) + ifd0 + exif_ifd
    body = b"Exif\x00\x00" + tiff
    return b"\xff\xe1" + struct.pack(">H", len(body) + 2) + body


def jpeg(*segments, w=640, h=480):
    sof = b"\xff\xc0" + struct.pack(">HBHHB", 11, 8, h, w, 1) + b"\x01\x11\x00"
    return b"\xff\xd8" + b"".join(segments) + sof + b"\xff\xda\x00\x02" + b"\x00" * 8 + b"\xff\xd9"
