"""An MJPEG proxy that breaks the camera on purpose: frozen, black, garbage, restarted.

:class:`MjpegFaultProxy` sits between the mock's camera server and the
companion's MJPEG client (``http://127.0.0.1:<proxy.port>/stream.mjpg``) and
passes every part through, unless told otherwise by :meth:`set_mode`:

- ``freeze``: the picture of the moment the freeze began, again and again, with
  each new part's own headers (frame index and capture time advance: a sensor
  that hangs behind a driver that keeps stamping);
- ``black``: a black JPEG of the same size in every part;
- ``garbage``: random bytes of the JPEG's length (the part still well framed);
- ``pass``: as it comes.

:meth:`restart` closes every connection and refuses new ones for a while (the
camera's process restarting), then listens again on the same port; :meth:`kill`
closes everything for good (a dead camera).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import time
from typing import Literal

import cv2
import numpy as np

from simtools.relays import _LoopThread

CameraMode = Literal["pass", "freeze", "black", "garbage"]


def _black_jpeg(like: bytes) -> bytes:
    """A black JPEG the size of the JPEG ``like`` (640x480 where that cannot be read)."""
    image = cv2.imdecode(np.frombuffer(like, np.uint8), cv2.IMREAD_COLOR)
    h, w = image.shape[:2] if image is not None else (480, 640)
    ok, buf = cv2.imencode(".jpg", np.zeros((h, w, 3), np.uint8))
    assert ok
    return bytes(buf)


class MjpegFaultProxy:
    """``listen`` -> the mock's camera at ``upstream_port``; a context manager."""

    def __init__(self, upstream_port: int) -> None:
        self.upstream_port = upstream_port
        self.port = 0
        self.mode: CameraMode = "pass"
        self.mode_since_s = time.monotonic()
        self.parts = 0
        self._frozen: bytes | None = None
        self._black: bytes | None = None
        self._server: asyncio.Server | None = None
        self._writers: list[asyncio.StreamWriter] = []
        self._thread: _LoopThread | None = None

    def start(self) -> MjpegFaultProxy:
        self._thread = _LoopThread("mjpeg-fault-proxy")
        self._thread.run(self._listen())
        return self

    async def _listen(self) -> None:
        self._server = await asyncio.start_server(self._client, "127.0.0.1", self.port)
        self.port = int(self._server.sockets[0].getsockname()[1])

    def set_mode(self, mode: CameraMode) -> None:
        """From any thread; applies from the next part."""
        self._frozen = None
        self.mode, self.mode_since_s = mode, time.monotonic()

    def restart(self, down_s: float) -> None:
        """Close everything, refuse connections for ``down_s``, listen again; returns
        once listening again."""
        assert self._thread is not None

        async def bounce() -> None:
            if self._server is not None:
                self._server.close()
            for w in self._writers:
                w.close()
            self._writers.clear()
            await asyncio.sleep(down_s)
            await self._listen()

        self._thread.run(bounce(), timeout_s=down_s + 10.0)

    def kill(self) -> None:
        """Close everything and listen no more (the camera died)."""
        assert self._thread is not None

        async def shut() -> None:
            if self._server is not None:
                self._server.close()
                self._server = None
            for w in self._writers:
                w.close()
            self._writers.clear()

        self._thread.run(shut())

    def _rewrite(self, jpeg: bytes) -> bytes:
        if self.mode == "freeze":
            if self._frozen is None:
                self._frozen = jpeg
            return self._frozen
        if self.mode == "black":
            if self._black is None:
                self._black = _black_jpeg(jpeg)
            return self._black
        if self.mode == "garbage":
            return os.urandom(len(jpeg))
        return jpeg

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._writers.append(writer)
        try:
            up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.upstream_port)
        except OSError:
            writer.close()
            return
        try:
            request = await reader.readuntil(b"\r\n\r\n")
            up_writer.write(request)
            head = await up_reader.readuntil(b"\r\n\r\n")
            writer.write(head)
            while True:
                await up_reader.readuntil(b"--frame\r\n")
                block = await up_reader.readuntil(b"\r\n\r\n")
                length = _content_length(block)
                jpeg = await up_reader.readexactly(length)
                await up_reader.readexactly(2)  # the CRLF after the part
                body = self._rewrite(jpeg)
                block = block.replace(
                    f"Content-Length: {length}\r\n".encode(),
                    f"Content-Length: {len(body)}\r\n".encode(),
                )
                writer.write(b"--frame\r\n" + block + body + b"\r\n")
                await writer.drain()
                self.parts += 1
        except (OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError):
            pass
        finally:
            up_writer.close()
            writer.close()
            with contextlib.suppress(ValueError):
                self._writers.remove(writer)

    def close(self) -> None:
        if self._thread is None:
            return

        self.kill()
        self._thread.close()
        self._thread = None

    def __enter__(self) -> MjpegFaultProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def _content_length(block: bytes) -> int:
    for line in block.split(b"\r\n"):
        name, _, value = line.partition(b":")
        if name.strip().lower() == b"content-length":
            return int(value)
    raise ValueError(f"MJPEG part without Content-Length: {block!r}")


__all__ = ["CameraMode", "MjpegFaultProxy"]
