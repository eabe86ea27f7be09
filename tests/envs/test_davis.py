"""``python -m envs.davis fetch``: download, resume, verify and unpack, against a local HTTP server.

The server listens on 127.0.0.1 only and serves a miniature archive in the DAVIS 2017 layout (every one of
the 90 official videos, one tiny JPEG each); it can cut a response short, ignore Range requests, or flip a
byte, so that complete, resumed, truncated and corrupted downloads are all exercised for real.
"""

from __future__ import annotations

import hashlib
import http.server
import io
import threading
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from envs import davis as D
from envs import videos as V


def _mini_archive() -> bytes:
    buffer = io.BytesIO()
    rng = np.random.default_rng(0)
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_STORED) as zf:
        for name in V.DAVIS17_TRAINING_VIDEOS + V.DAVIS17_VALIDATION_VIDEOS:
            image = cv2.resize(rng.integers(0, 256, (3, 4, 3), dtype=np.uint8), (16, 12))
            ok, jpeg = cv2.imencode(".jpg", image)
            assert ok
            zf.writestr(f"DAVIS/JPEGImages/480p/{name}/00000.jpg", jpeg.tobytes())
        zf.writestr("DAVIS/ImageSets/2017/train.txt", "\n".join(V.DAVIS17_TRAINING_VIDEOS))
        zf.writestr("DAVIS/ImageSets/2017/val.txt", "\n".join(V.DAVIS17_VALIDATION_VIDEOS))
    return buffer.getvalue()


ARCHIVE = _mini_archive()
SHA = hashlib.sha256(ARCHIVE).hexdigest()


class _Handler(http.server.BaseHTTPRequestHandler):
    def log_message(self, *args) -> None:  # keep the test output clean
        pass

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        server = self.server
        server.ranges.append(self.headers.get("Range"))
        body = bytearray(ARCHIVE)
        if server.corrupt:
            body[len(body) // 2] ^= 0xFF
        start = 0
        header = self.headers.get("Range")
        if header and server.honour_range:
            start = int(header.removeprefix("bytes=").split("-")[0])
            self.send_response(206)
            self.send_header("Content-Range", f"bytes {start}-{len(body) - 1}/{len(body)}")
        else:
            self.send_response(200)
        payload = bytes(body[start:])
        self.send_header("Content-Length", str(len(payload)))
        self.end_headers()
        if server.cut_after is not None:  # announce everything, send part of it, hang up
            payload, server.cut_after = payload[: server.cut_after], None
        self.wfile.write(payload)


@pytest.fixture()
def server():
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Handler)  # loopback only
    httpd.ranges, httpd.corrupt, httpd.honour_range, httpd.cut_after = [], False, True, None
    thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    httpd.url = f"http://127.0.0.1:{httpd.server_address[1]}/{D.ARCHIVE_NAME}"
    yield httpd
    httpd.shutdown()
    httpd.server_close()


def _fetch(root: Path, server, **kwargs) -> Path:
    return D.fetch(root, url=server.url, size=len(ARCHIVE), sha256=SHA, timeout=10, log=lambda _: None, **kwargs)


def _assert_usable(davis: Path, root: Path) -> None:
    assert davis == root.resolve() / "DAVIS"
    assert [s.name for s in V.list_videos("train", davis, num_videos=2)] == ["bear", "bmx-bumps"]
    assert len(V.list_videos("test", davis)) == 30
    assert (root / D.ARCHIVE_NAME).is_file() and not (root / (D.ARCHIVE_NAME + ".part")).exists()
    assert not [p for p in root.iterdir() if p.name.startswith(".DAVIS-unpack-")]


def test_complete_download_unpacks_and_prints_the_export_line(tmp_path, server, capsys):
    code = D.main(["fetch", str(tmp_path), "--url", server.url, "--size", str(len(ARCHIVE)), "--sha256", SHA])
    assert code == 0
    out = capsys.readouterr().out
    assert out.strip().splitlines()[-1] == f"export DAVIS_DIR={tmp_path.resolve() / 'DAVIS'}"
    _assert_usable(tmp_path.resolve() / "DAVIS", tmp_path)
    assert server.ranges == [None]
    _fetch(tmp_path, server)  # done already: no second request
    assert server.ranges == [None]


def test_partial_download_is_resumed_with_a_range_request(tmp_path, server):
    (tmp_path / (D.ARCHIVE_NAME + ".part")).write_bytes(ARCHIVE[:1000])
    _assert_usable(_fetch(tmp_path, server), tmp_path)
    assert server.ranges == ["bytes=1000-"]


def test_server_without_range_support_restarts_from_the_beginning(tmp_path, server):
    server.honour_range = False
    (tmp_path / (D.ARCHIVE_NAME + ".part")).write_bytes(ARCHIVE[:1000])
    _assert_usable(_fetch(tmp_path, server), tmp_path)


def test_truncated_download_is_kept_and_resumed_on_the_next_run(tmp_path, server):
    server.cut_after = 5000
    with pytest.raises(D.DownloadError, match=r"stopped at 5000 of .* run the same command again"):
        _fetch(tmp_path, server, retries=0)
    part = tmp_path / (D.ARCHIVE_NAME + ".part")
    assert part.stat().st_size == 5000 and not (tmp_path / D.ARCHIVE_NAME).exists()
    _assert_usable(_fetch(tmp_path, server), tmp_path)
    assert server.ranges == [None, "bytes=5000-"]
    # With retries, one call gets through a broken connection by itself.
    other = tmp_path / "again"
    server.cut_after, server.ranges = 3000, []
    _assert_usable(_fetch(other, server, retries=1), other)
    assert server.ranges == [None, "bytes=3000-"]


def test_corrupted_download_is_deleted_and_named(tmp_path, server):
    server.corrupt = True
    with pytest.raises(D.DownloadError, match="SHA-256 .* corrupted"):
        _fetch(tmp_path, server)
    assert list(tmp_path.iterdir()) == []  # nothing half-trusted is left behind
    assert D.main(["fetch", str(tmp_path), "--url", server.url, "--size", str(len(ARCHIVE)), "--sha256", SHA]) == 1
    server.corrupt = False
    _assert_usable(_fetch(tmp_path, server), tmp_path)


def test_bad_arguments_and_a_foreign_archive(tmp_path):
    with pytest.raises(ValueError, match="sha256"):
        D.fetch(tmp_path, url="http://127.0.0.1:1/x.zip", size=10, sha256="abc")
    with pytest.raises(ValueError, match="url"):
        D.fetch(tmp_path, url="ftp://127.0.0.1/x.zip", size=10, sha256=SHA)
    foreign = tmp_path / "foreign.zip"
    with zipfile.ZipFile(foreign, "w") as zf:
        zf.writestr("something/else.txt", "x")
    with pytest.raises(D.DownloadError, match="not the DAVIS 2017 archive"):
        D.unpack(foreign, tmp_path)
