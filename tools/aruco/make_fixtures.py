#!/usr/bin/env python3
"""Writes hal/tests/fixtures/aruco/: camera views of OpenCV-drawn ArUco boards and what OpenCV's
own detector and solvePnP make of them, for the cross-check test `hal/tests/aruco_opencv.rs`.

Each view: the board image from cv2.aruco.GridBoard.generateImage, warped into a 640 x 360
camera image by the homography of a known pose (no distortion), Gaussian noise added. The JSON
holds the intrinsics, the true pose, the board layout in phenobot's convention ({M} at the
board centre, x right, y up, z out of the face), OpenCV's detected ids and corners and OpenCV's
solvePnP pose from those corners with the same object points. Needs
opencv-contrib-python-headless. Run from the repository root:

    python3 tools/aruco/make_fixtures.py
"""
import json

import cv2
import numpy as np

OUT = "hal/tests/fixtures/aruco"
W, H = 640, 360
K = np.array([[309.48, 0, 332.82], [0, 308.45, 179.74], [0, 0, 1.0]])
VIEWS = [
    # name, dictionary, (markers_x, markers_y, length_m, separation_m, first_id), rvec, tvec
    ("grid4x4_front", "DICT_4X4_50", (3, 2, 0.03, 0.008, 0), (np.pi, 0.0, 0.0), (0.01, -0.01, 0.35)),
    ("grid4x4_oblique", "DICT_4X4_50", (3, 2, 0.03, 0.008, 6), (2.7, 0.5, -0.3), (-0.03, 0.02, 0.45)),
    ("single6x6_turned", "DICT_6X6_250", (1, 1, 0.06, 0.01, 42), (2.2, -1.5, 0.9), (0.02, 0.01, 0.4)),
]


def corners_m(layout, k):
    mx, my, l, s, first = layout
    w = mx * l + (mx - 1) * s
    h = my * l + (my - 1) * s
    col, row = k % mx, k // mx
    x, y = -0.5 * w + col * (l + s), 0.5 * h - row * (l + s)
    return [[x, y, 0], [x + l, y, 0], [x + l, y - l, 0], [x, y - l, 0]]


for name, dname, layout, rvec, tvec in VIEWS:
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dname))
    mx, my, l, s, first = layout
    ids = np.arange(first, first + mx * my, dtype=np.int32)
    board = cv2.aruco.GridBoard((mx, my), l, s, d, ids)
    margin = 0.01
    bw, bh = mx * l + (mx - 1) * s, my * l + (my - 1) * s
    ppm = 4000.0  # board image pixels per metre
    bimg = board.generateImage((int(round((bw + 2 * margin) * ppm)), int(round((bh + 2 * margin) * ppm))),
                               marginSize=int(round(margin * ppm)), borderBits=1)
    # board image pixel (u, v) -> board point {M}: x = (u + 0.5) / ppm - margin - bw/2, y = bh/2 + margin - (v + 0.5) / ppm
    # (pixel centres on integers: pixel u spans [u - 0.5, u + 0.5], so the drawn edges sit at half pixels)
    A = np.array([[1 / ppm, 0, 0.5 / ppm - margin - bw / 2], [0, -1 / ppm, bh / 2 + margin - 0.5 / ppm], [0, 0, 1]])
    R, _ = cv2.Rodrigues(np.array(rvec, float))
    t = np.array(tvec, float)
    Hm = K @ np.column_stack([R[:, 0], R[:, 1], t])  # board plane (x, y, 1) -> image
    Hi = Hm @ A
    # supersampled warp for anti-aliased edges
    ss = 4
    # camera pixel x (centre) -> big pixels ss*x - (ss-1)/2 .. ss*x + (ss-1)/2, averaged by INTER_AREA
    S = np.array([[ss, 0, (ss - 1) / 2], [0, ss, (ss - 1) / 2], [0, 0, 1.0]])
    big = cv2.warpPerspective(bimg, S @ Hi, (W * ss, H * ss), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=110)
    img = cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA).astype(float)
    img = img * (190 / 255.0) + 30  # black 30, white 220
    rng = np.random.default_rng(1)
    img = np.clip(np.round(img + rng.normal(0, 2.0, img.shape)), 0, 255).astype(np.uint8)
    cv2.imwrite(f"{OUT}/{name}.png", img)

    det = cv2.aruco.ArucoDetector(d, cv2.aruco.DetectorParameters())
    params = det.getDetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det.setDetectorParameters(params)
    corners, found, _ = det.detectMarkers(img)
    found = [] if found is None else [int(i) for i in found.ravel()]
    obj, imgp = [], []
    for c, i in zip(corners, found):
        obj += corners_m(layout, i - first)
        imgp += c.reshape(4, 2).tolist()
    ok, rv, tv = cv2.solvePnP(np.array(obj), np.array(imgp), K, None, flags=cv2.SOLVEPNP_ITERATIVE)
    cv_R, _ = cv2.Rodrigues(rv)
    truth_corners = {}
    for k, i in enumerate(ids):
        pc = [(R @ np.array(p) + t) for p in corners_m(layout, k)]
        truth_corners[str(int(i))] = [[float(K[0, 0] * q[0] / q[2] + K[0, 2]), float(K[1, 1] * q[1] / q[2] + K[1, 2])] for q in pc]
    meta = {
        "dictionary": dname,
        "opencv": cv2.__version__,
        "intrinsics": {"width": W, "height": H, "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]},
        "layout": {"markers_x": mx, "markers_y": my, "marker_length_m": l, "separation_m": s, "first_id": first},
        "truth": {"rotation": R.tolist(), "translation_m": t.tolist(), "corners_px": truth_corners},
        "opencv_ids": found,
        "opencv_corners_px": {str(i): c.reshape(4, 2).tolist() for c, i in zip(corners, found)},
        "opencv_pose": {"rotation": cv_R.tolist(), "translation_m": tv.ravel().tolist()},
    }
    with open(f"{OUT}/{name}.json", "w") as f:
        json.dump(meta, f, indent=1)
    print(name, "opencv found", sorted(found))
