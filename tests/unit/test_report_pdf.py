"""railvbi.sweeps.pdf: report.pdf written directly. Read back here by an independent reader of
its own: the cross-reference table points at every object, each plot's page decodes (zlib, then
the PNG row filters undone here) to exactly the pixels PIL reads from the PNG, the text pages
hold the lines; text outside Courier's encoding and PNGs that are not 8-bit RGB are refused."""

from __future__ import annotations

import io
import re
import zlib

import numpy as np
import pytest
from PIL import Image

from railvbi.sweeps.pdf import PdfTextError, PngError, png_image, write_pdf


def png_of(px: np.ndarray, level: int = 1) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(px).save(buf, format="png", compress_level=level)
    return buf.getvalue()


def unfilter(data: bytes, width: int, height: int, bpp: int = 3) -> np.ndarray:
    """PNG scanline filters undone (PNG spec 9.2: None, Sub, Up, Average, Paeth)."""
    stride = width * bpp
    out = np.zeros((height, stride), dtype=np.int64)
    rows = np.frombuffer(data, dtype=np.uint8).reshape(height, stride + 1)
    for y in range(height):
        f, line = rows[y, 0], rows[y, 1:].astype(np.int64)
        prev = out[y - 1] if y else np.zeros(stride, dtype=np.int64)
        cur = out[y]
        for x in range(stride):
            a = cur[x - bpp] if x >= bpp else 0
            b = prev[x]
            c = prev[x - bpp] if x >= bpp else 0
            if f == 0:
                pred = 0
            elif f == 1:
                pred = a
            elif f == 2:
                pred = b
            elif f == 3:
                pred = (a + b) // 2
            else:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
            cur[x] = (line[x] + pred) % 256
    return out.reshape(height, width, bpp).astype(np.uint8)


def objects(pdf: bytes) -> dict[int, bytes]:
    """Every object by the cross-reference table (each offset must start 'N 0 obj')."""
    start = int(re.search(rb"startxref\n(\d+)\n%%EOF\n$", pdf).group(1))
    assert pdf[start:].startswith(b"xref\n0 ")
    lines = pdf[start:].split(b"\n")
    n = int(lines[1].split()[1])
    out = {}
    for i in range(1, n):
        off = int(lines[2 + i][:10])
        head = f"{i} 0 obj\n".encode()
        assert pdf[off:].startswith(head), i
        out[i] = pdf[off + len(head) : pdf.index(b"\nendobj\n", off)]
    return out


def stream_of(body: bytes) -> bytes:
    length = int(re.search(rb"/Length (\d+)", body).group(1))
    data = body[body.index(b"stream\n") + 7 :]
    assert data[length:] == b"\nendstream"
    return data[:length]


@pytest.fixture
def plots():
    rng = np.random.default_rng(3)
    smooth = np.zeros((40, 60, 3), dtype=np.uint8)
    smooth[..., 0] = np.arange(60, dtype=np.uint8)[None, :] * 4
    smooth[..., 1] = np.arange(40, dtype=np.uint8)[:, None] * 6
    noisy = rng.integers(0, 256, size=(25, 33, 3), dtype=np.uint8)
    return [smooth, noisy]


def test_pages_text_and_pixels_read_back(plots):
    pages = [["Verdict: fail", "a (b) c \\ d", "m/s\u00b2 \u00e9"], ["second page"]]
    pdf = write_pdf("t (x)", pages, (png_of(p) for p in plots), 110.0, "railvbi test")
    assert pdf.startswith(b"%PDF-1.4\n")
    objs = objects(pdf)
    kids = re.search(rb"/Kids \[([^\]]*)\] /Count (\d+)", objs[2])
    assert int(kids.group(2)) == 4
    page_ids = [int(k) for k in kids.group(1).split()[::3]]
    texts = [
        zlib.decompress(stream_of(objs[int(re.search(rb"/Contents (\d+)", objs[p]).group(1))]))
        for p in page_ids[:2]
    ]
    assert b"(Verdict: fail) Tj" in texts[0]
    assert b"(a \\(b\\) c \\\\ d) Tj" in texts[0]
    assert "(m/s\u00b2 \u00e9) Tj".encode("cp1252") in texts[0]
    assert b"(second page) Tj" in texts[1]
    assert b"/BaseFont /Courier" in objs[3] and b"/FontFile" not in pdf
    for p, px in zip(page_ids[2:], plots, strict=True):
        im = int(re.search(rb"/Im0 (\d+) 0 R", objs[p]).group(1))
        h, w = px.shape[:2]
        assert re.search(rb"/Width %d /Height %d " % (w, h), objs[im])
        box = [float(v) for v in re.search(rb"/MediaBox \[([^\]]*)\]", objs[p]).group(1).split()]
        assert box == pytest.approx([0, 0, w * 72 / 110, h * 72 / 110], abs=1e-3)
        got = unfilter(zlib.decompress(stream_of(objs[im])), w, h)
        assert np.array_equal(got, px)


def test_what_cannot_go_in_as_it_is_is_refused(plots):
    with pytest.raises(PdfTextError, match="not in Courier's encoding"):
        write_pdf("t", [["\u03bb = 18 m"]], [], 110.0, "p")
    rgba = np.dstack([plots[0], np.full(plots[0].shape[:2], 128, dtype=np.uint8)])
    with pytest.raises(PngError, match="colour type 6"):
        write_pdf("t", [["x"]], [png_of(rgba)], 110.0, "p")
    good = bytearray(png_of(plots[1]))
    good[-20] ^= 0xFF  # (inside the last IDAT chunk or its CRC)
    with pytest.raises(PngError):
        png_image(bytes(good))
    with pytest.raises(PngError, match="not a PNG"):
        png_image(b"GIF89a")


def test_a_plot_that_never_comes_is_a_named_error(monkeypatch):
    """write_report waits for a plot drawn elsewhere at most PLOT_TIMEOUT, then names it."""
    import multiprocessing

    from railvbi.errors import RunError
    from railvbi.sweeps import report

    waited = []

    class Never:
        def get(self, timeout=None):
            waited.append(timeout)
            raise multiprocessing.TimeoutError

    with pytest.raises(RunError, match=r"plots/monitor-5\.0\.png: not drawn within 600 s"):
        report._plot_from(Never(), "monitor-5.0.png")
    assert waited == [report.PLOT_TIMEOUT] == [600.0]
