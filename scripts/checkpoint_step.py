#!/usr/bin/env python3
"""Prints the training step recorded in a checkpoint of `rdd-colmap train`
(the `rdd_train_step` of its safetensors metadata); exits 1 without one.
Standard library only, so that any python3 runs it.

Usage: python3 scripts/checkpoint_step.py CHECKPOINT
"""
import json
import struct
import sys

with open(sys.argv[1], "rb") as f:
    (n,) = struct.unpack("<Q", f.read(8))
    step = json.loads(f.read(n)).get("__metadata__", {}).get("rdd_train_step")
if step is None:
    sys.exit(f"{sys.argv[1]}: no rdd_train_step in its metadata")
print(step)
