"""Read the files inside a compiled Qt resource bundle (``.rcc``, formats 1-3).

Some Debian packages ship their images only inside such bundles (GCompris' photographs of
monuments, animals and everyday objects). The layout, as Qt's ``rcc`` writes it: a ``qres``
header with the offsets of three tables (tree, data, names); tree nodes of 14 bytes (22 from
format 2 on: a modification time follows) that are directories (child count, first child) or
files (locale, data offset); data entries are a 4-byte size and the bytes, zlib-compressed
with a 4-byte length prefix (``qCompress``) when the node's flag 1 is set, zstd when flag 4 is.
All integers are big-endian.
"""
from __future__ import annotations

import struct
import zlib
from pathlib import Path

_COMPRESSED, _DIRECTORY, _ZSTD = 1, 2, 4


def rcc_files(path: str | Path) -> dict[str, bytes]:
    """``{"/activity/resource/x.jpg": bytes}`` for every file in the bundle at ``path``.

    zstd-compressed entries are skipped (the standard library cannot inflate them); a file that is
    not a resource bundle raises ``ValueError``.
    """
    blob = Path(path).read_bytes()
    if blob[:4] != b"qres" or len(blob) < 20:
        raise ValueError(f"{path} is not a compiled Qt resource bundle (no 'qres' header)")
    version, tree, data, names = struct.unpack(">IIII", blob[4:20])
    if version not in (1, 2, 3):
        raise ValueError(f"{path}: unsupported Qt resource format {version}")
    node_size = 14 if version == 1 else 22

    def name(offset: int) -> str:
        length = struct.unpack(">H", blob[names + offset:names + offset + 2])[0]
        start = names + offset + 6  # length, then a 4-byte hash, then UTF-16 code units
        return blob[start:start + 2 * length].decode("utf-16-be")

    def node(index: int):
        at = tree + index * node_size
        name_offset, flags = struct.unpack(">IH", blob[at:at + 6])
        return name_offset, flags, blob[at + 6:at + 14]

    out: dict[str, bytes] = {}
    stack = [(0, "")]
    while stack:
        index, prefix = stack.pop()
        name_offset, flags, rest = node(index)
        here = prefix if index == 0 else f"{prefix}/{name(name_offset)}"
        if flags & _DIRECTORY:
            count, first = struct.unpack(">II", rest)
            stack.extend((first + k, here) for k in range(count))
            continue
        offset = struct.unpack(">I", rest[4:8])[0]
        size = struct.unpack(">I", blob[data + offset:data + offset + 4])[0]
        payload = blob[data + offset + 4:data + offset + 4 + size]
        if flags & _ZSTD:
            continue
        out[here] = zlib.decompress(payload[4:]) if flags & _COMPRESSED else payload
    return out
