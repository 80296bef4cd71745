"""Photo files read before Blender decodes them: the size in the header, the EXIF focal length."""

import sys
from pathlib import Path

import pytest

from anthropose_addon.blender.photo_file import focal_35mm, header_size

sys.path.insert(0, str(Path(__file__).parent / "blender"))
from jpeg_exif import exif_segment, jpeg  # noqa: E402


@pytest.mark.parametrize("order", ["<", ">"])
@pytest.mark.parametrize("tag_type", [3, 4])
def test_the_exif_focal_length_is_read_in_either_byte_order(tmp_path, order, tag_type):
    f = tmp_path / "p.jpg"
    f.write_bytes(jpeg(b"\xff\xe0\x00\x10JFIF\x00\x01\x01\x00\x00\x01\x00\x01\x00\x00", exif_segment(26, order, tag_type)))
    assert focal_35mm(f) == 26.0
    assert header_size(f) == (640, 480)          # the walk past the EXIF still finds the frame header


def test_no_focal_length_is_none_never_an_error(tmp_path):
    cases = {"no_exif.jpg": jpeg(), "zero.jpg": jpeg(exif_segment(0)), "png.png": b"\x89PNG\r\n\x1a\n" + b"\x00" * 30,
             "cut.jpg": jpeg(exif_segment(26))[:40], "garbage.jpg": b"\xff\xd8\xff\xe1\x00\x20Exif\x00\x00MM\x00\x2a" + b"\xff" * 40,
             "empty.jpg": b""}
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        assert focal_35mm(tmp_path / name) is None, name
    assert focal_35mm(tmp_path / "missing.jpg") is None
    assert header_size(tmp_path / "no_exif.jpg") == (640, 480)
