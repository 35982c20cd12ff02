"""A static file server with HTTP Range support (Python stdlib only), for the browser tests.

Lichtblick plays a bag from a URL only when the server answers ``Range: bytes=a-b`` with
``206 Partial Content`` (``python -m http.server`` answers every request with the whole file, and
the app then shows an error alert). This one serves a directory, answers single byte ranges
(``a-b``, ``a-``, ``-n``), says ``Accept-Ranges: bytes``, allows cross-origin reads (the app may
be served from another port than the bag) and never writes anywhere.

    python tests/support/rangeserver.py DIR [--port 0] [--bind 127.0.0.1]

prints ``serving http://127.0.0.1:PORT/`` once it listens. In a test: ``with RangeServer(dir) as
url: ...``.
"""
from __future__ import annotations

import argparse
import os
import re
import sys
import threading
from functools import partial
from http import HTTPStatus
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer

_RANGE = re.compile(r"^bytes=(\d*)-(\d*)$")


class RangeRequestHandler(SimpleHTTPRequestHandler):
    """SimpleHTTPRequestHandler plus single byte ranges and CORS headers."""

    def log_message(self, format, *args):  # noqa: A002 - the base class's name
        pass                                # quiet: the tests print what matters

    def end_headers(self):
        self.send_header("Accept-Ranges", "bytes")      # the app looks for it on every answer
        self.send_header("Access-Control-Allow-Origin", "*")
        self.send_header("Access-Control-Allow-Headers", "Range")
        self.send_header("Access-Control-Expose-Headers", "Content-Range, Content-Length, Accept-Ranges")
        super().end_headers()

    def do_OPTIONS(self):  # noqa: N802 - http.server's naming
        self.send_response(HTTPStatus.NO_CONTENT)
        self.send_header("Access-Control-Allow-Methods", "GET, HEAD, OPTIONS")
        self.end_headers()

    def send_head(self):
        header = self.headers.get("Range")
        path = self.translate_path(self.path)
        if not header or os.path.isdir(path):
            f = super().send_head()
            return f
        m = _RANGE.match(header.strip())
        try:
            f = open(path, "rb")
        except OSError:
            self.send_error(HTTPStatus.NOT_FOUND, "File not found")
            return None
        size = os.fstat(f.fileno()).st_size
        first, last = (m.group(1), m.group(2)) if m else ("", "")
        if not m or (first == "" and last == ""):
            start, end = None, None
        elif first == "":                       # the last n bytes
            start, end = max(0, size - int(last)), size - 1
        else:
            start, end = int(first), min(int(last), size - 1) if last else size - 1
        if start is None or start >= size or start > end:
            f.close()
            self.send_response(HTTPStatus.REQUESTED_RANGE_NOT_SATISFIABLE)
            self.send_header("Content-Range", f"bytes */{size}")
            self.send_header("Content-Length", "0")
            self.end_headers()
            return None
        self.send_response(HTTPStatus.PARTIAL_CONTENT)
        self.send_header("Content-Type", self.guess_type(path))
        self.send_header("Content-Range", f"bytes {start}-{end}/{size}")
        self.send_header("Content-Length", str(end - start + 1))
        self.end_headers()
        f.seek(start)
        return _Slice(f, end - start + 1)

    def copyfile(self, source, outputfile):
        if isinstance(source, _Slice):
            left = source.length
            while left > 0:
                chunk = source.f.read(min(left, 1 << 16))
                if not chunk:
                    break
                outputfile.write(chunk)
                left -= len(chunk)
            return
        super().copyfile(source, outputfile)

    def guess_type(self, path):
        if str(path).endswith(".wasm"):
            return "application/wasm"
        return super().guess_type(path)


class _Slice:
    """An open file and how many bytes of it to send from its position."""

    def __init__(self, f, length: int):
        self.f, self.length = f, length

    def close(self):
        self.f.close()


class RangeServer:
    """``with RangeServer(directory) as url:`` serves ``directory`` on a free port in a thread."""

    def __init__(self, directory, bind: str = "127.0.0.1", port: int = 0):
        handler = partial(RangeRequestHandler, directory=str(directory))
        self.httpd = ThreadingHTTPServer((bind, port), handler)
        self.httpd.daemon_threads = True
        self.url = f"http://{bind}:{self.httpd.server_address[1]}/"
        self._thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def __enter__(self) -> str:
        self._thread.start()
        return self.url

    def __exit__(self, *exc):
        self.httpd.shutdown()
        self.httpd.server_close()
        self._thread.join(timeout=5)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("directory")
    ap.add_argument("--port", type=int, default=0)
    ap.add_argument("--bind", default="127.0.0.1")
    a = ap.parse_args(argv)
    server = RangeServer(a.directory, a.bind, a.port)
    print(f"serving {server.url}", flush=True)
    try:
        server.httpd.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.httpd.server_close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
