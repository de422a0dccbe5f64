#!/usr/bin/env python3
"""Writes hal/data/aruco/<DICT>.txt from OpenCV's predefined ArUco dictionaries.

Each code is read off the marker image OpenCV itself draws (cv2.aruco.generateImageMarker),
so the file holds the visual pattern a camera sees: the inner n x n cells row-major from the
marker's top-left cell, 1 = white, most significant bit first. Needs opencv-contrib-python
(pip install opencv-contrib-python-headless). Run from the repository root:

    python3 tools/aruco/make_dictionaries.py
"""
import cv2

DICTS = ["DICT_4X4_50", "DICT_5X5_100", "DICT_6X6_250"]

for name in DICTS:
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    n = d.markerSize
    cell = 4
    lines = [
        f"# {name}: OpenCV {cv2.__version__} predefined ArUco dictionary (Apache-2.0), written by",
        "# tools/aruco/make_dictionaries.py: inner n x n cells read off cv2.aruco.generateImageMarker,",
        "# row-major from the top-left cell, 1 = white, most significant bit first; one hex code per id.",
        f"name {name}",
        f"bits {n}",
        f"max_correction {d.maxCorrectionBits}",
    ]
    for i in range(d.bytesList.shape[0]):
        img = cv2.aruco.generateImageMarker(d, i, (n + 2) * cell, borderBits=1)
        code = 0
        for r in range(n):
            for c in range(n):
                v = img[(r + 1) * cell + cell // 2, (c + 1) * cell + cell // 2]
                code = (code << 1) | (1 if v > 127 else 0)
        lines.append(f"{code:x}")
    with open(f"hal/data/aruco/{name}.txt", "w") as f:
        f.write("\n".join(lines) + "\n")
    print(name, d.bytesList.shape[0], "codes")
