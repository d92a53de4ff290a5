"""A sweep's report.pdf written directly: pages of monospaced text in Courier, then one page per
plot holding its PNG's own compressed pixels.

Why not matplotlib's PDF backend for all of it (it remains the fallback,
:func:`railvbi.sweeps.report._matplotlib_pdf`): it encodes every plot's pixels a second time
(PNG at zlib level 6 inside the PDF, after the plot's own PNG) and, for text, subsets and embeds
a font; on the 610-analysis sweep that was 0.6-0.7 s, one process alone at the end of the run,
on a loaded 2-core machine. Here a plot's page takes the image data (IDAT) of its PNG as it is:
a PDF image with the FlateDecode filter and the PNG predictors (PDF 1.4, section 3.3.3) is the
same byte stream. The text uses Courier with WinAnsiEncoding (cp1252), one of the 14 fonts every
PDF reader provides, so nothing is embedded; text outside cp1252 is refused (:class:`PdfTextError`)
and the caller falls back to matplotlib.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable
from datetime import UTC, datetime

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
A4 = (595.28, 841.89)  # [pt]
FONT_SIZE = 7.0  # [pt]
LEADING = 1.2 * FONT_SIZE  # [pt] between baselines
MARGIN_LEFT = 0.06 * A4[0]  # [pt]
TOP = 0.96 * A4[1]  # [pt] top of the first line


class PdfTextError(ValueError):
    """Text that Courier's encoding (cp1252) cannot show."""


class PngError(ValueError):
    """A PNG that cannot go into the PDF as it is (not 8-bit RGB, interlaced, damaged)."""


def png_image(png: bytes) -> tuple[int, int, bytes]:
    """(width, height, the concatenated IDAT data) of an 8-bit RGB, non-interlaced PNG; each
    chunk's CRC is checked. Raises :class:`PngError` otherwise."""
    if not png.startswith(PNG_SIGNATURE):
        raise PngError("not a PNG")
    pos, header, idat = len(PNG_SIGNATURE), None, []
    while pos + 8 <= len(png):
        length, kind = struct.unpack(">I4s", png[pos : pos + 8])
        data = png[pos + 8 : pos + 8 + length]
        crc = png[pos + 8 + length : pos + 12 + length]
        if len(data) != length or len(crc) != 4:
            raise PngError("truncated chunk")
        if struct.unpack(">I", crc)[0] != zlib.crc32(kind + data):
            raise PngError(f"bad CRC in chunk {kind!r}")
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", data)
        elif kind == b"IDAT":
            idat.append(data)
        elif kind == b"IEND":
            break
        pos += 12 + length
    if header is None or not idat:
        raise PngError("no IHDR or no IDAT")
    width, height, depth, color, _, _, interlace = header
    if depth != 8 or color != 2 or interlace != 0:
        raise PngError(f"bit depth {depth}, colour type {color}, interlace {interlace}: not 8-bit RGB")
    return width, height, b"".join(idat)


def _text(s: str) -> bytes:
    """A PDF literal string of ``s`` in cp1252 (backslash and parentheses escaped)."""
    try:
        raw = s.encode("cp1252")
    except UnicodeEncodeError as exc:
        raise PdfTextError(f"{s[exc.start : exc.end]!r} is not in Courier's encoding") from None
    return b"(" + raw.replace(b"\\", b"\\\\").replace(b"(", b"\\(").replace(b")", b"\\)") + b")"


def _date(now: datetime) -> bytes:
    return now.strftime("D:%Y%m%d%H%M%SZ").encode()


def write_pdf(
    title: str,
    text_pages: Iterable[list[str]],
    pngs: Iterable[bytes],
    dpi: float,
    producer: str,
    now: datetime | None = None,
) -> bytes:
    """The PDF: one A4 page per list of lines in ``text_pages`` (Courier 7 pt), then one page per
    PNG of ``pngs`` at ``dpi`` (taken one by one, as they come: a PNG that is not 8-bit RGB
    raises :class:`PngError` when it is reached). Text outside cp1252 raises
    :class:`PdfTextError` before anything is returned."""
    objects: list[bytes | None] = [None, None, None, None]  # 1 catalog, 2 pages, 3 font, 4 info

    def add(body: bytes) -> int:
        objects.append(body)
        return len(objects)

    def stream(head: bytes, data: bytes) -> bytes:
        return head[:-2] + b" /Length %d >>\nstream\n" % len(data) + data + b"\nendstream"

    pages: list[int] = []
    for lines in text_pages:
        start = (FONT_SIZE, LEADING, MARGIN_LEFT, TOP - FONT_SIZE)
        ops = [b"BT /F1 %.1f Tf %.2f TL %.2f %.2f Td" % start]
        ops += [_text(line) + b" Tj T*" for line in lines]
        ops.append(b"ET")
        content = add(stream(b"<< /Filter /FlateDecode >>", zlib.compress(b"\n".join(ops), 6)))
        pages.append(
            add(
                b"<< /Type /Page /Parent 2 0 R /MediaBox [0 0 %.2f %.2f] "
                b"/Resources << /Font << /F1 3 0 R >> >> /Contents %d 0 R >>" % (*A4, content)
            )
        )
    for png in pngs:
        width, height, data = png_image(png)
        w, h = width * 72.0 / dpi, height * 72.0 / dpi
        image = add(
            stream(
                b"<< /Type /XObject /Subtype /Image /Width %d /Height %d /ColorSpace /DeviceRGB "
                b"/BitsPerComponent 8 /Filter /FlateDecode /DecodeParms << /Predictor 15 "
                b"/Colors 3 /BitsPerComponent 8 /Columns %d >> >>" % (width, height, width),
                data,
            )
        )
        content = add(stream(b"<< >>", b"q %.4f 0 0 %.4f 0 0 cm /Im0 Do Q" % (w, h)))
        pages.append(
            add(
                b"<< /Type /Page /Parent 2 0 R /MediaBox [0 0 %.4f %.4f] "
                b"/Resources << /XObject << /Im0 %d 0 R >> >> /Contents %d 0 R >>"
                % (w, h, image, content)
            )
        )
    stamp = _date(now or datetime.now(UTC))
    objects[0] = b"<< /Type /Catalog /Pages 2 0 R >>"
    objects[1] = b"<< /Type /Pages /Kids [%s] /Count %d >>" % (
        b" ".join(b"%d 0 R" % p for p in pages),
        len(pages),
    )
    objects[2] = b"<< /Type /Font /Subtype /Type1 /BaseFont /Courier /Encoding /WinAnsiEncoding >>"
    objects[3] = b"<< /Title %s /Producer %s /CreationDate (%s) >>" % (
        _text(title),
        _text(producer),
        stamp,
    )
    out = [b"%PDF-1.4\n%\xe2\xe3\xcf\xd3\n"]
    offsets: list[int] = []
    size = len(out[0])
    for i, body in enumerate(objects, start=1):
        assert body is not None
        chunk = b"%d 0 obj\n" % i + body + b"\nendobj\n"
        offsets.append(size)
        out.append(chunk)
        size += len(chunk)
    xref = [b"xref\n0 %d\n" % (len(objects) + 1), b"0000000000 65535 f \n"]
    xref += [b"%010d 00000 n \n" % off for off in offsets]
    out += xref
    out.append(
        b"trailer\n<< /Size %d /Root 1 0 R /Info 4 0 R >>\nstartxref\n%d\n%%%%EOF\n"
        % (len(objects) + 1, size)
    )
    return b"".join(out)
