"""Shared by the peer timing scripts: the PLY reader for `phenotool bench export` files and the
timing loop (median and minimum over `repeat` runs, like `phenotool bench`)."""
import statistics
import sys
import time

import numpy as np


def read_ply(path):
    """Reads the binary little-endian PLY that `planner::io::write_ply` writes (float xyz first)."""
    with open(path, "rb") as f:
        header = b""
        while not header.endswith(b"end_header\n"):
            line = f.readline()
            if not line:
                sys.exit(f"{path}: no end_header")
            header += line
        lines = header.decode("ascii").splitlines()
        if "format binary_little_endian 1.0" not in lines:
            sys.exit(f"{path}: not binary_little_endian")
        n = 0
        fields = []
        types = {"float": "<f4", "double": "<f8", "uchar": "u1", "uint": "<u4", "int": "<i4"}
        for ln in lines:
            w = ln.split()
            if w[:2] == ["element", "vertex"]:
                n = int(w[2])
            elif w[0] == "property":
                fields.append((w[2], types[w[1]]))
        data = np.frombuffer(f.read(), dtype=np.dtype(fields), count=n)
    return np.stack([data["x"], data["y"], data["z"]], axis=1).astype(np.float64)


def timed(repeat, f):
    ms, out = [], None
    for _ in range(repeat):
        out = None  # free the previous result outside the timed region (as `phenotool bench`)
        t0 = time.perf_counter()
        out = f()
        ms.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(ms), min(ms), out
