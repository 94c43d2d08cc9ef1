#!/usr/bin/env python3
"""Sets entries of a SafeTensors file's `__metadata__` in place, the tensors byte-identical.

    python3 checkpoints/set_metadata.py FILE KEY=VALUE [KEY=VALUE ...]

For released files written before the trainer recorded their training size and class names
(`citrus.imgsz`, `citrus.class_names`). Only the JSON header changes: it is rewritten with the
new entries (padded with spaces to a multiple of 8 bytes, as burn writes it) and the data
section is copied as it was; the script checks that the tensors' bytes and offsets are
unchanged before it moves the new file into place. Standard library only.
"""

import hashlib
import json
import os
import struct
import sys


def split(data):
    """(header dict, data section bytes) of a SafeTensors file's bytes."""
    (n,) = struct.unpack("<Q", data[:8])
    if n > len(data) - 8:
        sys.exit(f"not a SafeTensors file (header length {n})")
    return json.loads(data[8:8 + n]), data[8 + n:]


def main():
    if len(sys.argv) < 3 or any("=" not in a for a in sys.argv[2:]):
        sys.exit(__doc__.strip().splitlines()[2].strip())
    path = sys.argv[1]
    with open(path, "rb") as f:
        data = f.read()
    header, body = split(data)
    meta = header.setdefault("__metadata__", {})
    for kv in sys.argv[2:]:
        k, v = kv.split("=", 1)
        meta[k] = v
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    out = struct.pack("<Q", len(text)) + text + body
    # The tensors must be untouched: same entries, offsets and bytes.
    new_header, new_body = split(out)
    tensors = lambda h: {k: v for k, v in h.items() if k != "__metadata__"}
    assert tensors(new_header) == tensors(header)
    assert hashlib.sha256(new_body).digest() == hashlib.sha256(body).digest()
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(out)
    os.replace(tmp, path)
    print(f"{path}: metadata {json.dumps(meta, sort_keys=True)}; "
          f"data section ({len(body)} bytes) sha256 {hashlib.sha256(body).hexdigest()}")


if __name__ == "__main__":
    main()
