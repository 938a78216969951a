import asyncio

import httpx
import pytest

from services.api.multipart import MAX_PARTS, FormError, form_files


def _body(files=None, data=None) -> tuple[str, bytes]:
    request = httpx.Request("POST", "http://127.0.0.1/v1/estimate", files=files, data=data)
    return request.headers["content-type"], request.read()


def _parse(content_type: str, body: bytes, chunk: int = 1 << 16) -> dict:
    async def chunks():
        for i in range(0, len(body), chunk):
            yield body[i : i + chunk]

    return asyncio.run(form_files(content_type, chunks()))


def test_the_files_come_back_as_sent_however_the_body_is_cut():
    """Every part's bytes and content type, whether the body streams in whole or in pieces that cut boundaries
    and headers (7 bytes at a time), for files that hold the boundary's own characters and CRLFs."""
    rgb = bytes(range(256)) * 300 + b"\r\n--\r\n"
    files = {"rgb_cam0": ("a.png", rgb, "image/png"), "depth_cam0": ("b.png", b"\r\n" * 50, None)}
    ctype, body = _body(files)
    for chunk in (1 << 16, 7):
        got = _parse(ctype, body, chunk)
        assert got["rgb_cam0"] == (rgb, "image/png")
        assert got["depth_cam0"][0] == b"\r\n" * 50


def test_empty_form_has_no_files():
    assert _parse("multipart/form-data; boundary=x", b"") == {}


@pytest.mark.parametrize(
    ("files", "data", "message"),
    [
        ({"depth_cam0": ("b.png", b"1", "image/png")}, {"rgb_cam0": "not a file"}, "must be a file"),
        ([("rgb_cam0", ("a.png", b"1", "image/png")), ("rgb_cam0", ("b.png", b"2", "image/png"))], None, "twice"),
        ([(f"f{i}", ("a.png", b"1", "image/png")) for i in range(MAX_PARTS + 1)], None, f"more than {MAX_PARTS}"),
    ],
)
def test_forms_that_are_not_one_file_per_field_are_refused(files, data, message):
    ctype, body = _body(files, data)
    with pytest.raises(FormError, match=message):
        _parse(ctype, body)


def test_a_body_without_boundary_or_not_multipart_is_refused():
    with pytest.raises(FormError, match="no boundary"):
        _parse("multipart/form-data", b"--x\r\n")
    with pytest.raises(FormError, match="not a readable multipart body"):
        _parse("multipart/form-data; boundary=x", b"this is not a form at all\r\n--y\r\n\r\n")
