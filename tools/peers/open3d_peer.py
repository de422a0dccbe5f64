#!/usr/bin/env python3
"""Times Open3D (the issue-2 peer, `pip install open3d==0.20.0 numpy`; on a bare Debian also
`apt-get install libusb-1.0-0`) on the clouds of `phenotool bench export`, on the same machine
and points as `phenotool bench`. Prints one JSON line per operation.

    phenotool bench export --out DIR
    OMP_NUM_THREADS=2 python3 tools/peers/open3d_peer.py DIR [--repeat 5]

* voxel: `voxel_down_sample` (centroid per voxel; Open3D's grid starts at the cloud's minimum
  corner, not at the absolute grid floor(p / leaf) of ALGORITHMS.md, so `points_out` can differ
  by a few voxels from `phenotool bench voxel`).
* icp: `registration_icp` point-to-point, 0.02 m, convergence criteria 0 (all 30 iterations),
  and Open3D's default criteria; its KD-tree build is inside the call, as in `bench icp`.
* ece: `cluster_dbscan(eps, min_points=1)`: with one point per core, DBSCAN's clusters are the
  connected components of the radius graph, i.e. Euclidean cluster extraction; clusters smaller
  than `--min-size` are then dropped (PCL semantics), sizes sorted descending.
1-NN batch queries are left out: Open3D's Python API has only per-query k-NN calls, whose
interpreter overhead would be timed instead of the library.
"""
import argparse
import json
import os

import numpy as np
import open3d as o3d

from peer_common import read_ply, timed


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--icp-repeat", type=int, default=3)
    ap.add_argument("--ops", default="voxel,icp,ece")
    ap.add_argument("--tol-m", type=float, default=0.01)
    ap.add_argument("--min-size", type=int, default=50)
    a = ap.parse_args()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    target = read_ply(f"{a.dir}/target.ply")
    ops = a.ops.split(",")
    threads = os.environ.get("OMP_NUM_THREADS", "all")
    base = {"peer": "open3d", "version": o3d.__version__, "points": len(target),
            "threads": threads}
    tpc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target))

    if "voxel" in ops:
        med, mn, out = timed(a.repeat, lambda: tpc.voxel_down_sample(0.005))
        print(json.dumps({**base, "op": "voxel", "leaf_m": 0.005, "median_ms": med,
                          "min_ms": mn, "points_out": len(out.points)}))

    if "ece" in ops:
        med, mn, labels = timed(
            a.repeat, lambda: np.asarray(tpc.cluster_dbscan(eps=a.tol_m, min_points=1)))
        counts = np.bincount(labels[labels >= 0]) if (labels >= 0).any() else np.array([])
        sizes = sorted((int(c) for c in counts if c >= a.min_size), reverse=True)
        print(json.dumps({**base, "op": "ece", "tol_m": a.tol_m, "min_size": a.min_size,
                          "median_ms": med, "min_ms": mn, "clusters": len(sizes),
                          "sizes": sizes}))

    if "icp" in ops:
        source = read_ply(f"{a.dir}/icp_source.ply")
        spc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source))
        est = o3d.pipelines.registration.TransformationEstimationPointToPoint()
        for name, crit in (
            ("no_eps", o3d.pipelines.registration.ICPConvergenceCriteria(0.0, 0.0, 30)),
            ("default_eps", o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=30)),
        ):
            med, mn, r = timed(a.icp_repeat, lambda: o3d.pipelines.registration.registration_icp(
                spc, tpc, 0.02, np.eye(4), est, crit))
            T = np.asarray(r.transformation)
            print(json.dumps({**base, "op": "icp", "variant": name, "source_points": len(source),
                              "max_corr_m": 0.02, "max_iters": 30, "median_ms": med,
                              "min_ms": mn, "rmse_m": r.inlier_rmse, "fitness": r.fitness,
                              "transform": T.reshape(-1).tolist()}))


if __name__ == "__main__":
    main()
