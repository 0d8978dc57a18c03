"""The ``.viser`` scene file: written as it is drawn, in memory that does not grow.

A ``.viser`` file is viser's serialized scene, which its client plays with a timeline:

- 8 bytes: the size of the inner payload (little-endian unsigned);
- the inner payload, zstd-compressed:
  - 8 bytes: the length of its msgpack part;
  - the msgpack map ``{durationSeconds, messages: [(t, message), ...], viserVersion,
    binaryBufferLengths}``; a message's numpy arrays are placeholders
    ``{"__binary_index": i, "dtype": ...}`` into the buffers that follow;
  - the binary buffers, each starting at a multiple of 8 bytes of the payload.

viser's ``StateSerializer`` keeps every message and buffer in memory until ``serialize``.
``SceneFileWriter`` hands that serializer two spools in place of its lists, so each
message is msgpack-encoded and each buffer written to a temporary file the moment the
scene sends it; ``close`` then assembles the file in one streaming pass. Drawing a scene
of any length costs the memory of one message. Identical buffers are not merged (viser's
serializer merges them), so a file can be larger than viser's own for the same scene.
"""

from __future__ import annotations

import array
import shutil
import tempfile
from pathlib import Path
from typing import Any

ZSTD_LEVEL = 9  # viser writes 12; 9 is about twice as fast for ~3% more bytes here


def _msgpack_array_header(n: int) -> bytes:
    """The msgpack header of an array of ``n`` items (fixarray, array 16 or array 32)."""
    if n < 16:
        return bytes([0x90 | n])
    if n < 1 << 16:
        return b"\xdc" + n.to_bytes(2, "big")
    if n < 1 << 32:
        return b"\xdd" + n.to_bytes(4, "big")
    raise ValueError(f"a .viser scene holds at most 2**32 - 1 messages, not {n}")


class _MessageSpool(list):
    """What viser's serializer appends ``(t, message dict)`` to: each item is encoded and
    written at once; the list itself stays empty."""

    def __init__(self, f):
        super().__init__()
        import msgspec

        self.f, self.n, self._encode = f, 0, msgspec.msgpack.Encoder().encode

    def append(self, item: Any) -> None:
        self.f.write(self._encode(item))
        self.n += 1

    def __len__(self) -> int:
        return self.n


class _BufferSpool(list):
    """What viser's serializer appends binary buffers to: each is written to ``f`` at once,
    its size msgpack-encoded to ``sizes_f`` and kept in an 8-byte array; ``len`` is the
    next buffer's index, as the placeholders need."""

    def __init__(self, f, sizes_f):
        super().__init__()
        import msgspec

        self.f, self.sizes_f, self.sizes = f, sizes_f, array.array("Q")
        self._encode = msgspec.msgpack.Encoder().encode

    def append(self, buf: Any) -> None:
        view = memoryview(buf)
        self.f.write(view)
        self.sizes_f.write(self._encode(view.nbytes))
        self.sizes.append(view.nbytes)

    def __len__(self) -> int:
        return len(self.sizes)


class SceneFileWriter:
    """Record everything ``server``'s scene sends from now on (and its current state) into
    the ``.viser`` file ``out``, which ``close`` writes (through ``out.tmp``, so a file of
    that name is never half-written).

    ``sleep(dt)`` advances the file's clock by ``dt`` seconds; messages sent between two
    sleeps play at the same time. Used as a context manager, the file is written on a
    clean exit and only the spools are removed on an exception."""

    def __init__(self, server, out: Path, level: int = ZSTD_LEVEL):
        self.out, self.level, self.duration = Path(out), level, 0.0
        self._dir = Path(tempfile.mkdtemp(prefix="alma_scene_"))
        self._msg_f = open(self._dir / "messages.msgpack", "wb")
        self._buf_f = open(self._dir / "buffers.bin", "wb")
        self._size_f = open(self._dir / "sizes.msgpack", "wb")
        self._messages = _MessageSpool(self._msg_f)
        self._buffers = _BufferSpool(self._buf_f, self._size_f)
        self._nodes: set[str] = set()  # nodes created through add_node
        self._serializer = server.get_scene_serializer()
        # the scene's state so far, then every later message, goes through the spools
        snapshot, buffers = self._serializer._messages, self._serializer._binary_buffers
        for b in buffers:
            self._buffers.append(b)
        for m in snapshot:
            self._messages.append(m)
        self._serializer._messages, self._serializer._binary_buffers = (
            self._messages,
            self._buffers,
        )
        _check_pose_messages()

    def write(self, message) -> None:
        """Write a viser message (``viser._messages``) straight into the file at the current
        time, as the scene would record it when sending it; nothing goes to clients."""
        self._messages.append((self.duration, message.as_serializable_dict(self._buffers)))

    def add_node(self, message, visible: bool = True) -> None:
        """Write a scene node's creation message (e.g. ``ArrowMessage``) as viser's
        ``scene.add_*`` records it for a node at the identity pose: the message, then (when
        it replaces a node of the same name written here) the identity pose, then its
        visibility."""
        from viser import _messages

        self.write(message)
        if message.name in self._nodes:
            self.write(_messages.SetOrientationMessage(message.name, (1.0, 0.0, 0.0, 0.0)))
            self.write(_messages.SetPositionMessage(message.name, (0.0, 0.0, 0.0)))
        self._nodes.add(message.name)
        self.write(_messages.SetSceneNodeVisibilityMessage(message.name, visible))

    def set_poses(self, names: list[str], positions, wxyzs) -> None:
        """Write the poses of the scene nodes ``names`` (positions (N, 3), quaternions
        (N, 4) wxyz) as the messages that setting their handles' ``position`` and ``wxyz``
        records (``SetPositionMessage``, ``SetOrientationMessage``), straight into the
        file: nothing goes to connected clients or to the nodes' handles. Setting a
        handle's pose costs about 0.3 ms in viser (a tolerance check and the message
        queue); this costs a few microseconds per node."""
        t, append = self.duration, self._messages.append
        for name, p, q in zip(names, positions.tolist(), wxyzs.tolist(), strict=True):
            append((t, {"name": name, "position": p, "owner": "", "type": "SetPositionMessage"}))
            append((t, {"name": name, "wxyz": q, "owner": "", "type": "SetOrientationMessage"}))

    @property
    def messages(self) -> int:
        """Messages recorded so far."""
        return self._messages.n

    def sleep(self, dt: float) -> None:
        """Advance the scene's clock by ``dt >= 0`` seconds."""
        self._serializer.insert_sleep(dt)
        self.duration += dt

    def _stop_recording(self) -> None:
        if self._msg_f.closed:
            return
        # viser's serializer unregisters itself in serialize(); over the empty spools it
        # encodes nothing of the scene
        self._serializer.serialize()
        for f in (self._msg_f, self._buf_f, self._size_f):
            f.close()

    def close(self) -> Path:
        """Stop recording and write the file; returns its path."""
        import msgspec
        import viser
        import zstandard

        self._stop_recording()
        enc = msgspec.msgpack.encode
        head = b"".join([b"\x84", enc("durationSeconds"), enc(float(self.duration)),
                         enc("messages"), _msgpack_array_header(self._messages.n)])  # fmt: skip
        tail = b"".join([enc("viserVersion"), enc(viser.__version__), enc("binaryBufferLengths"),
                         _msgpack_array_header(len(self._buffers))])  # fmt: skip
        msg_path, buf_path = self._dir / "messages.msgpack", self._dir / "buffers.bin"
        size_path = self._dir / "sizes.msgpack"
        msgpack_len = len(head) + msg_path.stat().st_size + len(tail) + size_path.stat().st_size
        inner_size = 8 + msgpack_len
        for size in self._buffers.sizes:
            inner_size += (8 - inner_size % 8) % 8 + size
        tmp = self.out.with_name(self.out.name + ".tmp")
        try:
            with open(tmp, "wb") as raw:
                raw.write(inner_size.to_bytes(8, "little"))
                cctx = zstandard.ZstdCompressor(level=self.level, threads=-1)
                with cctx.stream_writer(raw, size=inner_size, closefd=False) as z:
                    z.write(msgpack_len.to_bytes(8, "little"))
                    z.write(head)
                    with open(msg_path, "rb") as f:
                        shutil.copyfileobj(f, z, 1 << 18)
                    z.write(tail)
                    with open(size_path, "rb") as f:
                        shutil.copyfileobj(f, z, 1 << 18)
                    offset = 8 + msgpack_len
                    with open(buf_path, "rb") as f:
                        for size in self._buffers.sizes:
                            pad = (8 - offset % 8) % 8
                            z.write(bytes(pad))
                            z.write(f.read(size))
                            offset += pad + size
            tmp.replace(self.out)
        finally:
            tmp.unlink(missing_ok=True)
            shutil.rmtree(self._dir, ignore_errors=True)
        return self.out

    def discard(self) -> None:
        """Stop recording and remove the spools without writing the file."""
        self._stop_recording()
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> SceneFileWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.discard()


def _check_pose_messages() -> None:
    """Raise RuntimeError when viser's pose messages no longer have the fields that
    ``SceneFileWriter.set_poses`` writes."""
    from viser import _messages

    for msg, fields in (
        (_messages.SetPositionMessage("/n", (0.0, 0.0, 0.0)), ("name", "position")),
        (_messages.SetOrientationMessage("/n", (1.0, 0.0, 0.0, 0.0)), ("name", "wxyz")),
    ):
        got = set(msg.as_serializable_dict())
        if got != {*fields, "owner", "type"}:
            raise RuntimeError(
                f"viser's {type(msg).__name__} has the fields {sorted(got)}; SceneFileWriter "
                f"writes {[*fields, 'owner', 'type']}: this viser version is not supported"
            )


def read_viser(path: Path) -> dict:
    """Decode a ``.viser`` file's header and message list (for checks and tools):
    ``{"durationSeconds", "messages": [(time, message dict)], "viserVersion",
    "binaryBufferLengths"}``. Holds the whole decompressed file in memory."""
    import msgspec
    import zstandard

    raw = Path(path).read_bytes()
    size = int.from_bytes(raw[:8], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[8:], max_output_size=size)
    n = int.from_bytes(inner[:8], "little")
    return msgspec.msgpack.decode(inner[8 : 8 + n])


def read_viser_buffers(path: Path) -> list[bytes]:
    """The binary buffers of a ``.viser`` file, by index (for checks and tools)."""
    import zstandard

    raw = Path(path).read_bytes()
    size = int.from_bytes(raw[:8], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[8:], max_output_size=size)
    n = int.from_bytes(inner[:8], "little")
    offset, out = 8 + n, []
    for length in read_viser(path)["binaryBufferLengths"]:
        offset += (8 - offset % 8) % 8
        out.append(bytes(inner[offset : offset + length]))
        offset += length
    return out
