"""Tests of gwcnet.data.io: PFM, KITTI PNG, Middlebury calib and image readers/writers."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest
from data_trees import MIDDLEBURY_CALIB_SAMPLE
from PIL import Image

from gwcnet.data import io


def _pfm_bytes(kind: bytes, width: int, height: int, rows_bottom_up: list[list[float]],
               big_endian: bool, header: bytes | None = None) -> bytes:
    """A PFM file assembled by hand, independently of write_pfm."""
    scale = b"1.0" if big_endian else b"-1.0"
    head = header if header is not None else kind + b"\n%d %d\n" % (width, height) + scale + b"\n"
    fmt = ">f" if big_endian else "<f"
    body = b"".join(struct.pack(fmt, v) for row in rows_bottom_up for v in row)
    return head + body


# ------------------------------------------------------------------------------------------ PFM


@pytest.mark.parametrize("big_endian", [False, True])
def test_read_pfm_row_order_and_endianness(tmp_path, big_endian):
    # Rows are stored bottom-to-top: the first stored row is the image's last row.
    path = tmp_path / "a.pfm"
    path.write_bytes(_pfm_bytes(b"Pf", 3, 2, [[1, 2, 3], [4, 5, 6]], big_endian))
    out = io.read_pfm(path)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, [[4, 5, 6], [1, 2, 3]])


def test_read_pfm_colour(tmp_path):
    path = tmp_path / "c.pfm"
    # width 2, height 1, three channels interleaved per pixel.
    path.write_bytes(_pfm_bytes(b"PF", 2, 1, [[1, 2, 3, 4, 5, 6]], big_endian=False))
    out = io.read_pfm(path)
    assert out.shape == (1, 2, 3)
    np.testing.assert_array_equal(out[0], [[1, 2, 3], [4, 5, 6]])


@pytest.mark.parametrize("header", [
    b"Pf 3 2 -1.0\n",                       # everything on one line
    b"Pf\r\n3 2\r\n-1.0\r\n",               # CRLF line ends
    b"Pf\n3\n2\n-1\n",                      # width and height on separate lines
    b"Pf\n# written by some tool\n3 2\n-1.0\n",  # comment line
    b"Pf\n  3   2 \n-0.5\n",                 # extra blanks, non-unit scale
])
def test_read_pfm_header_variants(tmp_path, header):
    path = tmp_path / "h.pfm"
    path.write_bytes(_pfm_bytes(b"Pf", 3, 2, [[1, 2, 3], [4, 5, 6]], False, header=header))
    np.testing.assert_array_equal(io.read_pfm(path), [[4, 5, 6], [1, 2, 3]])


@pytest.mark.parametrize("shape", [(4, 5), (3, 2, 3)])
def test_pfm_round_trip(tmp_path, shape):
    rng = np.random.default_rng(0)
    data = rng.normal(size=shape).astype(np.float32)
    data.flat[0] = np.inf
    path = tmp_path / "r.pfm"
    io.write_pfm(path, data)
    raw = path.read_bytes()
    assert raw.startswith(b"Pf\n5 4\n-1\n" if len(shape) == 2 else b"PF\n2 3\n-1\n")
    np.testing.assert_array_equal(io.read_pfm(path), data)


def test_write_pfm_rejects_bad_shape(tmp_path):
    with pytest.raises(ValueError, match=r"\[H, W\] or \[H, W, 3\]"):
        io.write_pfm(tmp_path / "x.pfm", np.zeros((2, 2, 2)))


@pytest.mark.parametrize("content, message", [
    (b"P6\n3 2\n255\n" + bytes(18), "magic"),
    (b"Pf\n3 x\n-1\n" + bytes(24), "two integers"),
    (b"Pf\n3 0\n-1\n", "positive"),
    (b"Pf\n3 2\nabc\n" + bytes(24), "scale must be a number"),
    (b"Pf\n3 2\n0\n" + bytes(24), "non-zero"),
    (b"Pf\n3 2\n-1\n" + bytes(20), "truncated"),
    (b"Pf\n3 2\n-1\n" + b"junk" + bytes(24), "unexpected bytes"),
    (b"Pf\n3", "header ends"),
    (b"", "header ends"),
])
def test_read_pfm_malformed(tmp_path, content, message):
    path = tmp_path / "bad.pfm"
    path.write_bytes(content)
    with pytest.raises(io.DisparityFileError, match=message) as info:
        io.read_pfm(path)
    assert str(path) in str(info.value)
    assert isinstance(info.value, ValueError)


def test_read_pfm_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        io.read_pfm(tmp_path / "nope.pfm")


# ------------------------------------------------------------------------------------ KITTI PNG


def test_kitti_known_values(tmp_path):
    raw = np.array([[0, 256, 1], [65535, 512 + 128, 0]], dtype=np.uint16)
    path = tmp_path / "k.png"
    Image.fromarray(raw).save(path)
    disp, valid = io.read_kitti_disparity(path)
    assert disp.dtype == np.float32 and valid.dtype == bool
    np.testing.assert_array_equal(valid, raw > 0)
    np.testing.assert_allclose(disp, raw / 256.0)


def test_kitti_write_encoding(tmp_path):
    d = np.array([[0.0, 1.0, 2.5, 300.0, np.nan, -1.0, 1 / 512 - 1e-6, 10.001]])
    path = tmp_path / "w.png"
    io.write_kitti_disparity(path, d)
    raw = np.array(Image.open(path))
    assert raw.dtype == np.uint16
    # 0 is valid and clipped up to 1; >255.996 saturates; NaN and negative are invalid (0).
    np.testing.assert_array_equal(raw, [[1, 256, 640, 65535, 0, 0, 1, 2560]])


def test_kitti_round_trip_with_mask(tmp_path):
    rng = np.random.default_rng(1)
    d = rng.uniform(0, 200, size=(7, 9))
    valid = rng.random((7, 9)) > 0.3
    path = tmp_path / "rt.png"
    io.write_kitti_disparity(path, d, valid)
    back, back_valid = io.read_kitti_disparity(path)
    np.testing.assert_array_equal(back_valid, valid)
    assert np.abs(back - d)[valid].max() <= 1 / 512 + 1e-6
    assert (back[~valid] == 0).all()


def test_kitti_write_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match=r"\[H, W\]"):
        io.write_kitti_disparity(tmp_path / "a.png", np.zeros((2, 2, 3)))
    with pytest.raises(ValueError, match="valid has shape"):
        io.write_kitti_disparity(tmp_path / "a.png", np.zeros((2, 2)), np.ones((3, 2), bool))


def test_kitti_rejects_8bit_and_garbage(tmp_path):
    rgb = tmp_path / "rgb.png"
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(rgb)
    with pytest.raises(io.DisparityFileError, match="16-bit single-channel"):
        io.read_kitti_disparity(rgb)
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not a png at all")
    with pytest.raises(io.DisparityFileError, match="not a readable image"):
        io.read_kitti_disparity(junk)


def test_read_disparity_dispatch(tmp_path):
    pfm = tmp_path / "gt.pfm"
    io.write_pfm(pfm, np.array([[1.5, np.inf], [0.0, np.nan]], np.float32))
    disp, valid = io.read_disparity(pfm)
    np.testing.assert_array_equal(valid, [[True, False], [False, False]])
    np.testing.assert_array_equal(disp, [[1.5, 0], [0, 0]])

    png = tmp_path / "GT.PNG"
    io.write_kitti_disparity(png, np.array([[3.0, np.nan]]))
    disp, valid = io.read_disparity(png)
    np.testing.assert_array_equal(disp, [[3.0, 0.0]])
    np.testing.assert_array_equal(valid, [[True, False]])

    colour = tmp_path / "c.pfm"
    io.write_pfm(colour, np.zeros((2, 2, 3), np.float32))
    with pytest.raises(io.DisparityFileError, match="1 channel"):
        io.read_disparity(colour)
    with pytest.raises(io.DisparityFileError, match="unknown disparity format"):
        io.read_disparity(tmp_path / "d.npy")


# ------------------------------------------------------------------------------- calib.txt

# Followed by a blank line, as files in the wild are.
CALIB = MIDDLEBURY_CALIB_SAMPLE + "\n"


def test_read_middlebury_calib(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text(CALIB + "note=hello\n")
    calib = io.read_middlebury_calib(path)
    assert calib.cam0.shape == (3, 3) and calib.cam1[0, 2] == pytest.approx(1307.839)
    assert calib.focal == pytest.approx(3997.684)
    assert (calib.width, calib.height, calib.ndisp, calib.isint) == (2964, 1988, 280, 0)
    assert calib.doffs == pytest.approx(131.111) and calib.baseline == pytest.approx(193.001)
    assert (calib.vmin, calib.vmax) == (31.0, 257.0)
    assert calib.dyavg == pytest.approx(0.918) and calib.dymax == pytest.approx(1.516)
    assert calib.extra == {"note": "hello"}
    # Z = baseline * f / (d + doffs)
    assert calib.depth_from_disparity(100.0) == pytest.approx(193.001 * 3997.684 / 231.111)


def test_read_middlebury_calib_optional_keys_absent(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text("\n".join(CALIB.splitlines()[:7]) + "\n")
    calib = io.read_middlebury_calib(path)
    assert calib.vmin is None and calib.isint is None and calib.extra == {}


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("ndisp=280\n", ""), r"missing required keys \['ndisp'\]"),
    (lambda t: t.replace("width=2964", "width=29.5"), "width must be an integer"),
    (lambda t: t.replace("doffs=131.111", "doffs=abc"), "doffs must be a number"),
    (lambda t: t.replace("0 0 1]\ncam1", "0 0]\ncam1"), "cam0 must be 3x3"),
    (lambda t: t.replace("cam1=[", "cam1=("), "cam1 must be a bracketed"),
    (lambda t: t.replace("0 0 1]\ndoffs", "0 x 1]\ndoffs"), "cam1 has a non-numeric"),
    (lambda t: t + "garbage line\n", "not 'key=value'"),
])
def test_read_middlebury_calib_malformed(tmp_path, edit, message):
    path = tmp_path / "calib.txt"
    path.write_text(edit(CALIB))
    with pytest.raises(io.CalibFileError, match=message) as info:
        io.read_middlebury_calib(path)
    assert str(path) in str(info.value)


# ------------------------------------------------------------------------------------- images


def test_read_image_modes(tmp_path):
    rng = np.random.default_rng(2)
    rgb = rng.integers(0, 256, size=(5, 6, 3), dtype=np.uint8)
    io.write_image(tmp_path / "rgb.png", rgb)
    np.testing.assert_array_equal(io.read_image(tmp_path / "rgb.png"), rgb)

    grey = rgb[..., 0]
    io.write_image(tmp_path / "grey.png", grey)
    out = io.read_image(tmp_path / "grey.png")
    assert out.shape == (5, 6, 3) and (out == grey[..., None]).all()

    Image.fromarray(np.dstack([rgb, np.full((5, 6), 7, np.uint8)])).save(tmp_path / "rgba.png")
    np.testing.assert_array_equal(io.read_image(tmp_path / "rgba.png"), rgb)

    io.write_image(tmp_path / "img.jpg", rgb)
    jpg = io.read_image(tmp_path / "img.jpg")
    assert jpg.shape == (5, 6, 3) and jpg.dtype == np.uint8


def _png_bytes(width: int, height: int, colour_type: int, rows: bytes) -> bytes:
    """A PNG assembled by hand (bit depth 16 unless the rows are empty), independently of
    Pillow, which cannot write 16-bit colour."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    header = struct.pack(">IIBBBBB", width, height, 16, colour_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(rows))
            + chunk(b"IEND", b""))


def test_16_bit_greyscale_and_colour_are_read_alike(tmp_path):
    """Both keep their high byte (Pillow's own reduction of 16-bit colour)."""
    values = np.array([[0, 255, 256, 1000], [30000, 65280, 65535, 12345]], dtype=">u2")
    rows = b"".join(b"\x00" + row.tobytes() for row in values)
    (tmp_path / "grey16.png").write_bytes(_png_bytes(4, 2, 0, rows))
    rgb16 = np.repeat(values[..., None], 3, axis=2)
    rows = b"".join(b"\x00" + row.tobytes() for row in rgb16)
    (tmp_path / "rgb16.png").write_bytes(_png_bytes(4, 2, 2, rows))
    expected = np.repeat((values >> 8).astype(np.uint8)[..., None], 3, axis=2)
    np.testing.assert_array_equal(io.read_image(tmp_path / "grey16.png"), expected)
    np.testing.assert_array_equal(io.read_image(tmp_path / "rgb16.png"), expected)
    assert io.image_size(tmp_path / "grey16.png") == io.image_size(tmp_path / "rgb16.png") == (2, 4)


def test_read_image_errors(tmp_path):
    Image.fromarray(np.zeros((3, 3), np.float32)).save(tmp_path / "float.tiff")
    with pytest.raises(io.ImageFileError, match="floating-point image"):
        io.read_image(tmp_path / "float.tiff")
    with pytest.raises(io.ImageFileError, match="is a folder"):
        io.image_size(tmp_path)
    (tmp_path / "empty.png").write_bytes(_png_bytes(0, 5, 2, b""))
    with pytest.raises(io.ImageFileError, match=str(tmp_path / "empty.png")):
        io.read_image(tmp_path / "empty.png")
    (tmp_path / "junk.png").write_bytes(b"\x00garbage")
    with pytest.raises(io.ImageFileError, match="decode"):
        io.read_image(tmp_path / "junk.png")
    good = tmp_path / "good.png"
    io.write_image(good, np.zeros((64, 64, 3), np.uint8))
    truncated = tmp_path / "trunc.png"
    truncated.write_bytes(good.read_bytes()[:60])
    with pytest.raises(io.ImageFileError, match=str(truncated)):
        io.read_image(truncated)
    with pytest.raises(FileNotFoundError):
        io.read_image(tmp_path / "missing.png")


def test_write_image_errors(tmp_path):
    with pytest.raises(ValueError, match="uint8"):
        io.write_image(tmp_path / "a.png", np.zeros((2, 2, 3), np.float32))
    with pytest.raises(ValueError, match="unknown extension"):
        io.write_image(tmp_path / "a.tiffx", np.zeros((2, 2, 3), np.uint8))
