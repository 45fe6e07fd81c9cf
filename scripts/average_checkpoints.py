#!/usr/bin/env python3
"""The uniform average of checkpoints of one training run (stochastic weight
averaging, Izmailov et al. 2018): every tensor averaged over the inputs, the
first input's metadata kept but its `rdd_train_step` (an average is no
step to resume from) replaced by `rdd_averaged_steps`, the inputs' steps
joined by commas. The inputs must hold the same tensors (names, shapes, f32).

    python3 scripts/average_checkpoints.py OUT.safetensors IN.safetensors...

Needs only the standard library and numpy.
"""
import json
import struct
import sys

import numpy as np


def read(path):
    blob = open(path, "rb").read()
    (length,) = struct.unpack("<Q", blob[:8])
    header = json.loads(blob[8 : 8 + length])
    metadata = header.pop("__metadata__", {})
    data = blob[8 + length :]
    tensors = {}
    for name, info in header.items():
        if info["dtype"] != "F32":
            sys.exit(f"{path}: {name} is {info['dtype']}, not F32")
        start, end = info["data_offsets"]
        tensors[name] = np.frombuffer(data[start:end], dtype="<f4").reshape(info["shape"])
    return metadata, tensors


def write(path, metadata, tensors):
    header, chunks, offset = {"__metadata__": metadata}, [], 0
    for name in sorted(tensors):
        raw = np.ascontiguousarray(tensors[name], dtype="<f4").tobytes()
        header[name] = {"dtype": "F32", "shape": list(tensors[name].shape), "data_offsets": [offset, offset + len(raw)]}
        chunks.append(raw)
        offset += len(raw)
    encoded = json.dumps(header, separators=(",", ":")).encode()
    encoded += b" " * (-len(encoded) % 8)
    with open(path, "wb") as out:
        out.write(struct.pack("<Q", len(encoded)) + encoded + b"".join(chunks))


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    out, inputs = sys.argv[1], sys.argv[2:]
    checkpoints = [read(p) for p in inputs]
    metadata, first = checkpoints[0]
    for path, (_, tensors) in zip(inputs[1:], checkpoints[1:]):
        if {n: t.shape for n, t in tensors.items()} != {n: t.shape for n, t in first.items()}:
            sys.exit(f"{path}: not the tensors of {inputs[0]}")
    average = {n: np.mean([c[1][n].astype(np.float64) for c in checkpoints], axis=0).astype(np.float32) for n in first}
    steps = ",".join(c[0].get("rdd_train_step", "?") for c in checkpoints)
    metadata = {k: v for k, v in metadata.items() if k != "rdd_train_step"} | {"rdd_averaged_steps": steps}
    write(out, metadata, average)


if __name__ == "__main__":
    main()
