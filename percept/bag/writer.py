"""A rosbag2 bag (MCAP storage, version 9) written with rosbags, plus what rosbags omits.

rosbags' :class:`~rosbags.rosbag2.Writer` takes one timestamp per message and writes it as
both the MCAP log and publish time, with sequence 0. :class:`BagWriter` keeps its layout
(``metadata.yaml``, ``<bag>/<bag>.mcap``, embedded ``ros2msg`` schemas) and, through a
subclass of its MCAP storage (rosbags 0.11; the pin in pyproject.toml), writes:

- each message's log time (acquisition), publish time (receive) and sequence number;
- each channel's metadata ``offered_qos_profiles`` as rosbag2 does, plus ``percept_key``
  (the Zenoh key recorded), ``percept_gid`` (the attachment's 16-byte source id, hex) and
  ``percept_first_seq`` (the first sequence number, in full: the MCAP field is 32 bits);
- the file unbuffered, a chunk (at most ~1 MiB, or one image) at a time: when a write fails
  (ENOSPC) the file is cut back to the end of the last whole chunk, that chunk's messages
  are counted lost and :class:`DiskFull` raised; :meth:`BagWriter.close` then writes the
  summary and footer into the room the cut freed, so the bag stays readable.
"""

from __future__ import annotations

import errno
import os
import struct
from collections import defaultdict
from collections.abc import Callable
from io import BytesIO
from pathlib import Path
from typing import Any, BinaryIO

from rosbags.interfaces import Connection, ConnectionExtRosbag2
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.errors import WriterError
from rosbags.rosbag2.storage_mcap import (
    Channel,
    McapWriter,
    PendingChunk,
    write_channel,
    write_string,
)

from acquisition.errors import AcquisitionError
from bus import messages

__all__ = ["BagError", "BagWriter", "DiskFull", "RawFile"]

BAG_VERSION = 9          # rosbag2's metadata version of Jazzy
_MESSAGE = struct.Struct("<BQHIQQ")   # opcode 0x05, record length, channel, seq, log, publish


class BagError(AcquisitionError):
    """A bag could not be written or read."""


class DiskFull(BagError):
    """A write to the bag failed (no space left, or another I/O error); the bag was cut back
    to its last whole chunk."""


class RawFile:
    """An unbuffered file whose :meth:`write` writes everything or raises (a short write on
    a full disk is retried, and the retry raises ENOSPC): what is in the file is what the
    writer thinks is there."""

    def __init__(self, path: Path) -> None:
        self.file = open(path, "r+b", buffering=0)  # noqa: SIM115 - closed by close()
        self.file.seek(0, os.SEEK_END)

    def write(self, data: Any) -> int:
        view = memoryview(data).cast("B")
        done = 0
        while done < len(view):
            n = self.file.write(view[done:])
            if not n:
                raise OSError(errno.ENOSPC, "no space left on device")
            done += n
        return done

    def tell(self) -> int:
        return self.file.tell()

    def cut(self, size: int) -> None:
        """Truncate the file to ``size`` bytes and continue writing there."""
        os.ftruncate(self.file.fileno(), size)
        self.file.seek(size)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.file.close()


class _Storage(McapWriter):
    """rosbags' MCAP storage with publish times, sequence numbers, channel metadata and a
    chunk cut back on a failed write."""

    def __init__(self, path: Path, compression: CompressionMode,
                 open_file: Callable[[Path], Any]) -> None:
        super().__init__(path, compression)
        self.bio.flush()
        self.bio.close()                        # its header is written: reopen unbuffered
        self.bio: BinaryIO = open_file(self.path)
        self.publish_time = 0
        self.sequence = 0
        self.channel_metadata: dict[str, str] = {}
        self.lost: dict[int, int] = defaultdict(int)

    def add_connection(self, connection: Connection, offered_qos_profiles: str) -> None:
        metadata = BytesIO()
        for key, value in {"offered_qos_profiles": offered_qos_profiles,
                           **self.channel_metadata}.items():
            write_string(metadata, key)
            write_string(metadata, value)
        ext = connection.ext
        assert isinstance(ext, ConnectionExtRosbag2)
        self.channels.append(Channel(connection.id, connection.msgtype, connection.topic,
                                     ext.serialization_format, metadata.getvalue()))
        self.channel_stats[connection.id] = 0
        write_channel(self.chunk.bio, self.channels[-1], self.schemas)

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        chunk = self.chunk
        self.message_start_time = min(timestamp, self.message_start_time)
        self.message_end_time = max(timestamp, self.message_end_time)
        self.channel_stats[connection.id] += 1
        chunk.message_start_time = min(timestamp, chunk.message_start_time)
        chunk.message_end_time = max(timestamp, chunk.message_end_time)
        chunk.msgs[connection.id].append((timestamp, chunk.bio.tell()))
        chunk.bio.write(_MESSAGE.pack(0x05, 22 + len(data), connection.id,
                                      self.sequence & 0xFFFFFFFF, timestamp, self.publish_time))
        chunk.bio.write(data)
        if chunk.bio.tell() > 2**20:
            self.close_chunk()

    def close_chunk(self) -> None:
        good = self.bio.tell()
        try:
            super().close_chunk()
        except OSError as exc:
            self.bio.cut(good)                  # type: ignore[attr-defined]
            for cid, msgs in self.chunk.msgs.items():
                self.channel_stats[cid] -= len(msgs)
                self.lost[cid] += len(msgs)
            self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
            raise DiskFull(f"{self.path}: {exc.strerror or exc}; the bag ends at its last "
                           "whole chunk") from exc

    def close(self, version: int, metadata: str) -> None:
        good = self.bio.tell()
        try:
            super().close(version, metadata)
        except OSError as exc:
            self.bio.cut(good)                  # type: ignore[attr-defined]
            self.bio.close()
            raise DiskFull(f"{self.path}: {exc.strerror or exc}: no room for the bag's "
                           "index; its chunks are intact but it has no footer") from exc

    def size(self) -> int:
        """Bytes in the file and the pending chunk."""
        return self.bio.tell() + self.chunk.bio.tell()


class BagWriter(Writer):
    """A rosbag2 bag in MCAP storage at ``path`` (a new directory): one connection per
    stream, every type's definition from :data:`bus.messages.TYPESTORE` (percept_msgs too).
    ``open_file(path)`` opens the ``.mcap`` for writing (tests inject a full disk)."""

    def __init__(self, path: Path | str,
                 open_file: Callable[[Path], Any] = RawFile) -> None:
        super().__init__(path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        self._open_file = open_file
        self.storage: _Storage | None = None

    def open(self) -> None:
        try:
            self.path.mkdir(mode=0o755, parents=True)
        except FileExistsError:
            raise WriterError(f"{self.path} exists already, not overwriting.") from None
        self.storage = _Storage(self.path, self.compression_mode, self._open_file)

    def add_stream(self, topic: str, msgtype: str, key: str, gid: bytes | None,
                   first_seq: int) -> Connection:
        """A connection for the stream recorded from ``key``."""
        assert self.storage is not None
        self.storage.channel_metadata = {"percept_key": key,
                                         "percept_gid": gid.hex() if gid else "",
                                         "percept_first_seq": str(first_seq)}
        try:
            return self.add_connection(topic, msgtype, typestore=messages.TYPESTORE)
        finally:
            self.storage.channel_metadata = {}

    def write_message(self, connection: Connection, log_time_ns: int, publish_time_ns: int,
                      sequence: int, data: bytes) -> None:
        """One message: log and publish time [ns since the epoch], sequence number (0: none).
        Raises DiskFull when a chunk could not be written (the counts then drop its
        messages)."""
        storage = self.storage
        assert storage is not None
        storage.publish_time = publish_time_ns
        storage.sequence = sequence
        try:
            self.write(connection, log_time_ns, data)
        except DiskFull:
            self.counts = dict(storage.channel_stats)
            raise

    def size(self) -> int:
        """Bytes written so far (file and pending chunk); the summary adds a few kB."""
        return 0 if self.storage is None else self.storage.size()

    def lost(self) -> int:
        """Messages lost to a failed write."""
        return 0 if self.storage is None else sum(self.storage.lost.values())
