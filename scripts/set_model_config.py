#!/usr/bin/env python3
"""Copy a model file (.safetensors from `rdd-colmap train`) with top-level
fields of its embedded config (`rdd_model_config`) set, e.g. the keypoints
an image keeps by default (`top_k`); the tensors are copied unchanged.

    scripts/set_model_config.py IN OUT top_k=8192 [KEY=JSON_VALUE ...]

Only the standard library: the header is a little-endian u64 length and a
JSON object whose tensor offsets are relative to the data after it, so the
header may change size.
"""
import json
import struct
import sys


def main(argv):
    if len(argv) < 4 or any("=" not in a for a in argv[3:]):
        sys.exit(__doc__)
    source, target, settings = argv[1], argv[2], argv[3:]
    with open(source, "rb") as f:
        (length,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(length))
        data = f.read()
    metadata = header.get("__metadata__", {})
    if "rdd_model_config" not in metadata:
        sys.exit(f"{source}: no rdd_model_config in its metadata")
    config = json.loads(metadata["rdd_model_config"])
    for setting in settings:
        key, value = setting.split("=", 1)
        if key not in config:
            sys.exit(f"{source}: its config has no field {key}")
        config[key] = json.loads(value)
    metadata["rdd_model_config"] = json.dumps(config, separators=(",", ":"))
    encoded = json.dumps(header, separators=(",", ":")).encode()
    # safetensors pads the header with spaces to a multiple of 8 bytes.
    encoded += b" " * (-len(encoded) % 8)
    with open(target, "wb") as f:
        f.write(struct.pack("<Q", len(encoded)))
        f.write(encoded)
        f.write(data)


if __name__ == "__main__":
    main(sys.argv)
