"""A Foxglove WebSocket client for the tests, written from the protocol's description.

It speaks what the Foxglove app speaks to a live server: the subprotocol handshake, the
server's ``serverInfo`` and ``advertise`` (JSON text frames), a ``subscribe`` op, then
binary *message data* frames: opcode 0x01, subscription id (u32 LE), log time (u64 LE),
the payload. Protobuf payloads are decoded with the schema the channel advertised (a
base64 FileDescriptorSet), as the app does.
"""

from __future__ import annotations

import base64
import contextlib
import json
import struct
import time
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import connect

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
OP_MESSAGE_DATA = 0x01


class FoxgloveClient:
    def __init__(self, url: str, timeout_s: float = 10.0) -> None:
        self._stack = contextlib.ExitStack()  # websockets wants its connection entered
        self.ws = self._stack.enter_context(
            connect(url, subprotocols=SUBPROTOCOLS, open_timeout=timeout_s))
        self.server_info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}  # topic -> advertised channel
        self._subs: dict[int, dict[str, Any]] = {}
        self._pool = descriptor_pool.DescriptorPool()
        self._classes: dict[str, Any] = {}

    def close(self) -> None:
        self._stack.close()

    def _handle_text(self, text: str) -> None:
        op = json.loads(text)
        if op["op"] == "serverInfo":
            self.server_info = op
        elif op["op"] == "advertise":
            for ch in op["channels"]:
                self.channels[ch["topic"]] = ch

    def _binary_frames(self, done, timeout_s: float):
        """Binary frames until ``done()`` or the timeout; text frames are handled on the way."""
        end = time.monotonic() + timeout_s
        while not done() and time.monotonic() < end:
            try:
                frame = self.ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            if isinstance(frame, str):
                self._handle_text(frame)
            else:
                yield frame

    def wait_channels(self, topics: set[str], timeout_s: float = 20.0) -> None:
        for _ in self._binary_frames(lambda: topics <= set(self.channels), timeout_s):
            pass
        missing = topics - set(self.channels)
        assert not missing, f"never advertised: {missing} (have {sorted(self.channels)})"

    def subscribe(self, topic: str) -> int:
        sub_id = len(self._subs) + 1
        self._subs[sub_id] = self.channels[topic]
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sub_id, "channelId": self.channels[topic]["id"]}]}))
        return sub_id

    def _decoder(self, ch: dict[str, Any]) -> Any:
        name = ch["schemaName"]
        if name not in self._classes:
            fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(ch["schema"]))
            for fd in fds.file:
                with contextlib.suppress(TypeError):  # already in the pool: a shared file
                    self._pool.Add(fd)
            self._classes[name] = message_factory.GetMessageClass(
                self._pool.FindMessageTypeByName(name))
        return self._classes[name]

    def next_messages(self, topics: set[str], timeout_s: float = 20.0) -> dict[str, Any]:
        """One decoded message per topic (protobuf as messages, JSON as dicts)."""
        got: dict[str, Any] = {}
        for frame in self._binary_frames(lambda: topics <= set(got), timeout_s):
            if frame[0] != OP_MESSAGE_DATA:
                continue
            sub_id, _log_time = struct.unpack_from("<IQ", frame, 1)
            ch = self._subs[sub_id]
            payload = frame[13:]
            got[ch["topic"]] = (json.loads(payload) if ch["encoding"] == "json" else
                                self._decoder(ch).FromString(payload))
        return got
