"""The HTTP/1.1 wire (:mod:`service.wire`): request lines, header blocks, keep-alive and
pipelining, as raw bytes over a socket to a real coordinator on a free loopback port.

The header parser replaced http.server's (``http.client.parse_headers``, the ``email``
package); these pin what the old one did (limits, first-of-duplicates, keep-alive rules,
Expect, ``//`` paths) and where the new one is stricter on purpose (a line that is not
``name: value`` is a 400 instead of the silent end of the headers).
"""

from __future__ import annotations

import json
import socket
import time

import pytest
from svc_helpers import TINY, call

J = "Content-Type: application/json\r\n"
EVENT = json.dumps({"events": [{"event": "progress", "stage": "train", "epoch": 1,
                                "epochs": 4}]}).encode()


class Conn:
    """One raw connection: ``send`` bytes, ``answer()`` reads one response."""

    def __init__(self, base: str, timeout: float = 10.0):
        host, port = base.removeprefix("http://").split(":")
        self.sock = socket.create_connection((host, int(port)), timeout=timeout)
        self.buf = b""

    def send(self, data: bytes) -> Conn:
        self.sock.sendall(data)
        return self

    def _fill(self) -> bool:
        chunk = self.sock.recv(65536)
        self.buf += chunk
        return bool(chunk)

    def answer(self, to_head: bool = False) -> tuple[int, list[tuple[str, str]], bytes]:
        """``(status, [(name, value), ...] in order, body)``; ``to_head``: an answer to HEAD."""
        while b"\r\n\r\n" not in self.buf:
            if not self._fill():
                raise EOFError(f"closed before an answer: {self.buf[:200]!r}")
        head, _, self.buf = self.buf.partition(b"\r\n\r\n")
        lines = head.decode("latin-1").split("\r\n")
        status = int(lines[0].split()[1])
        headers = [(k.strip(), v.strip()) for k, _, v in (ln.partition(":") for ln in lines[1:])]
        n = 0 if to_head else int(dict((k.lower(), v) for k, v in headers).get("content-length",
                                                                           "0"))
        while len(self.buf) < n and self._fill():
            pass
        body, self.buf = self.buf[:n], self.buf[n:]
        return status, headers, body

    def closed(self) -> bool:
        """True when the server closes the connection (within the timeout)."""
        try:
            return not self._fill()
        except ConnectionResetError:
            return True

    def close(self) -> None:
        self.sock.close()


def get(target: str, version: str = "HTTP/1.1", headers: str = "") -> bytes:
    return f"GET {target} {version}\r\nHost: x\r\n{headers}\r\n".encode("latin-1")


def post(target: str, body: bytes, headers: str = J, length: bool = True) -> bytes:
    cl = f"Content-Length: {len(body)}\r\n" if length else ""
    return f"POST {target} HTTP/1.1\r\nHost: x\r\n{headers}{cl}\r\n".encode("latin-1") + body


def error_of(body: bytes) -> dict:
    err = json.loads(body)
    assert set(err) == {"error"} and set(err["error"]) == {"code", "message", "details"}
    return err["error"]


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    """A coordinator without workers (one for the module: closing one costs 0.5 s) and one
    run marked running, as a remote executor's."""
    from service.app import App, Config

    app = App(Config(port=0, data_dir=tmp_path_factory.mktemp("wire"), workers=0,
                     body_timeout_s=0.3))
    host, port = app.start()
    app.base = f"http://{host}:{port}"
    _, _, sweep = call(app.base, "POST", "/sweeps", {"name": "w", "base": TINY, "seeds": [0]})
    run_id = call(app.base, "GET", f"/sweeps/{sweep['id']}/runs")[2]["items"][0]["id"]
    with app.store.tx() as c:
        c.execute("UPDATE runs SET status = 'running', started_at = ? WHERE id = ?",
                  (time.time(), run_id))
    app.events = f"/runs/{run_id}/events"
    yield app
    app.close()


def test_keep_alive_many_requests_on_one_connection(srv):
    c = Conn(srv.base)
    for i in range(20):  # HTTP/1.1: open by default, through errors too
        c.send(post(srv.events, EVENT) if i % 2 else get("/healthz" if i % 3 else "/nope"))
        status, headers, body = c.answer()
        assert status == (202 if i % 2 else 200 if i % 3 else 404), body
        assert "Connection" not in dict(headers)
    c.send(get("/healthz", headers="Connection: close\r\n"))
    status, headers, _ = c.answer()
    assert status == 200 and dict(headers)["Connection"] == "close" and c.closed()


@pytest.mark.parametrize("version,connection,stays_open", [
    ("HTTP/1.1", "", True), ("HTTP/1.1", "Connection: close\r\n", False),
    ("HTTP/1.1", "connection: CLOSE\r\n", False), ("HTTP/1.0", "", False),
    ("HTTP/1.0", "Connection: keep-alive\r\n", True), ("HTTP/1.1", "Connection: x\r\n", True),
])
def test_keep_alive_rules(srv, version, connection, stays_open):
    c = Conn(srv.base, timeout=3)
    status, headers, _ = c.send(get("/healthz", version, connection)).answer()
    assert status == 200
    assert (dict(headers).get("Connection") == "close") is not stays_open
    if stays_open:
        assert c.send(get("/healthz", version, connection)).answer()[0] == 200
    else:
        assert c.closed()
    c.close()


def test_pipelined_requests_answer_in_order(srv):
    c = Conn(srv.base)
    c.send(get("/healthz") + post(srv.events, EVENT) + get("/nope") + post(srv.events, b"{")
           + post(srv.events, EVENT) + get("/healthz"))
    got = [c.answer()[0] for _ in range(6)]
    assert got == [200, 202, 404, 400, 202, 200]
    assert json.loads(c.send(get(srv.events)).answer()[2])["items"][-1]["epoch"] == 1
    c.close()


def test_response_head_in_order(srv):
    status, headers, body = Conn(srv.base).send(get("/healthz")).answer()
    assert status == 200 and [k for k, _ in headers] == [
        "Server", "Date", "Content-Type", "Content-Length", "X-Content-Type-Options"]
    h = dict(headers)
    assert h["Server"].startswith("c3dm-coordinator/") and h["Date"].endswith(" GMT")
    assert h["Content-Type"] == "application/json; charset=utf-8"
    assert int(h["Content-Length"]) == len(body) and json.loads(body)["status"] == "ok"
    c = Conn(srv.base)
    status, headers, body = c.send(get("/healthz").replace(b"GET", b"HEAD", 1)).answer(to_head=True)
    assert status == 200 and body == b"" and int(dict(headers)["Content-Length"]) > 0
    assert c.send(get("/healthz")).answer()[0] == 200  # no stray body in between


LONG = "a" * (65536 - len("X-Big: \r\n"))  # a header line of exactly 64 KiB
# (name, request, status, the error's detail message contains, the connection closes)
CASES = [
    # (http.client counted the blank line among its 100: 99 headers pass, 100 do not)
    ("99 header lines", get("/healthz", headers="".join(f"X-{i}: 1\r\n" for i in range(98))),
     200, None, False),
    ("100 header lines", get("/healthz", headers="".join(f"X-{i}: 1\r\n" for i in range(99))),
     431, "more than 100 headers", True),
    ("a header line of 64 KiB", get("/healthz", headers=f"X-Big: {LONG}\r\n"), 200, None,
     False),
    ("a header line of 64 KiB + 1", get("/healthz", headers=f"X-Big: {LONG}a\r\n"), 431,
     "more than 65536 bytes", True),
    ("header names in any case", post("{events}", EVENT, "content-TYPE: application/json\r\n"
                                      ).replace(b"Content-Length", b"CONTENT-length"), 202,
     None, False),
    ("value's leading spaces dropped", post("{events}", EVENT, "Content-Type:   application/"
                                            "json\r\n"), 202, None, False),
    ("value's trailing space kept", post("{events}", EVENT, J + f"Content-Length: "
                                         f"{len(EVENT)} \r\n", length=False), 400,
     "one decimal number", True),
    ("bare LF line ends", post("{events}", EVENT).replace(b"\r\n", b"\n"), 202, None, False),
    ("no Content-Length: no body", post("{events}", b"", length=False), 422, "1 to 1000",
     False),
    ("Content-Length not a number", post("{events}", EVENT, J + "Content-Length: ten\r\n",
                                         length=False), 400, "one decimal number", True),
    ("Content-Length negative", post("{events}", EVENT, J + "Content-Length: -1\r\n",
                                     length=False), 400, "one decimal number", True),
    ("Content-Length empty", post("{events}", EVENT, J + "Content-Length:\r\n", length=False),
     400, "one decimal number", True),
    ("two equal Content-Lengths", post("{events}", EVENT, J + f"Content-Length: {len(EVENT)}"
                                       "\r\n"), 202, None, False),
    ("two different Content-Lengths", post("{events}", EVENT, J + "Content-Length: 3\r\n"),
     400, "one decimal number", True),
    ("body shorter than its length", post("{events}", EVENT, J + f"Content-Length: "
                                          f"{len(EVENT) + 5}\r\n", length=False), 408,
     "bytes in", True),
    ("duplicate header: the first counts", post("{events}", EVENT, J + "Content-Type: text/"
                                                "plain\r\n"), 202, None, False),
    ("duplicate header: the first counts (2)", post("{events}", EVENT, "Content-Type: text/"
                                                    "plain\r\n" + J), 415, "text/plain",
     False),
    ("Expect: 100-continue", post("{events}", EVENT, J + "Expect: 100-continue\r\n"), 202,
     None, False),
    ("a path starting //", get("//healthz"), 200, None, False),
    ("request line: one word", b"GARBAGE\r\n\r\n", 400, "Bad request syntax", True),
    ("request line: four words", get("/healthz HTTP/1.1"), 400, "Bad request syntax", True),
    ("request line: HTTP/0.9", b"GET /healthz\r\n\r\n", 400, "HTTP/0.9", True),
    ("request line: not HTTP", get("/healthz", "FTP/1.1"), 400, "Bad request version", True),
    ("request line: version HTTP/1", get("/healthz", "HTTP/1"), 400, "Bad request version",
     True),
    ("request line: version HTTP/1.x", get("/healthz", "HTTP/1.x"), 400,
     "Bad request version", True),
    ("request line: version digits not ASCII", get("/healthz", "HTTP/1.\u00b2"), 400,
     "Bad request version", True),
    ("request line: HTTP/2.0", get("/healthz", "HTTP/2.0"), 505, "Invalid HTTP version",
     True),
    # stricter than the email parser, which ended the headers at such a line
    ("header line without a colon", get("/healthz", headers="Oops\r\nX: 1\r\n"), 400,
     "not 'name: value'", True),
    ("space before the colon", post("{events}", EVENT, "Content-Type : application/json\r\n"),
     400, "not 'name: value'", True),
    ("empty header name", get("/healthz", headers=": x\r\n"), 400, "not 'name: value'", True),
    ("folded header line", get("/healthz", headers="X-A: 1\r\n  2\r\n"), 400, "folded", True),
    ("bare CR in a value", get("/healthz", headers="X-A: 1\rContent-Length: 5\r\n"), 400,
     "not 'name: value'", True),
    ("NUL in a value", get("/healthz", headers="X-A: 1\0\r\n"), 400, "not 'name: value'",
     True),
]


@pytest.mark.parametrize("name,data,status,detail,closes", CASES, ids=[c[0] for c in CASES])
def test_wire_cases(srv, name, data, status, detail, closes):
    c = Conn(srv.base, timeout=5)
    got, headers, body = c.send(data.replace(b"{events}", srv.events.encode())).answer()
    if got == 100:
        assert name == "Expect: 100-continue"
        got, headers, body = c.answer()
    assert got == status, body[:300]
    if status >= 400:
        err = error_of(body)
        assert any(detail in d["message"] or detail in err["message"]
                   for d in err["details"]), err
    assert (dict(headers).get("Connection") == "close") is closes
    if closes:
        assert c.closed()
    else:  # the connection is still good for the next request
        assert c.send(get("/healthz")).answer()[0] == 200
    c.close()
    assert Conn(srv.base).send(get("/healthz")).answer()[0] == 200


def test_a_blank_request_line_closes_without_an_answer(srv):
    c = Conn(srv.base, timeout=3)
    assert c.send(b"\r\n").closed() and c.buf == b""
