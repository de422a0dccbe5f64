#!/usr/bin/env python3
"""Times small_gicp (the issue-2 peer, `pip install small_gicp==1.0.1 numpy`) on the clouds of
`phenotool bench export`, so the peer and `phenotool bench` run on exactly the same points, on
the same machine, in the same session. Prints one JSON line per operation, like `phenotool bench`.

    phenotool bench export --out DIR
    python3 tools/peers/small_gicp_peer.py DIR [--threads 2] [--repeat 11]

Timing covers the library call only: inputs are converted to small_gicp point clouds once,
outside the timed region, except the 1-NN queries (its batch search takes numpy arrays only).
"""
import argparse
import json

import numpy as np
import small_gicp

from peer_common import read_ply, timed


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=11)
    ap.add_argument("--icp-repeat", type=int, default=3)
    ap.add_argument("--ops", default="knn,voxel,icp")
    a = ap.parse_args()
    target = read_ply(f"{a.dir}/target.ply")
    ops = a.ops.split(",")
    base = {"peer": "small_gicp", "version": "1.0.1", "points": len(target), "threads": a.threads}

    if "knn" in ops:
        queries = read_ply(f"{a.dir}/knn_queries.ply")
        tpc = small_gicp.PointCloud(target)  # conversion outside the timed build
        bmed, bmin, tree = timed(a.repeat, lambda: small_gicp.KdTree(tpc, num_threads=a.threads))
        # The fixed 1-NN search (not the k-NN one), the counterpart of `NnTree::nearest_batch`.
        qmed, qmin, (idx, d2) = timed(
            a.repeat, lambda: tree.batch_nearest_neighbor_search(queries, num_threads=a.threads))
        d2 = np.asarray(d2).reshape(-1)
        print(json.dumps({**base, "op": "knn", "queries": len(queries), "k": 1,
                          "build_median_ms": bmed, "build_min_ms": bmin,
                          "query_median_ms": qmed, "query_min_ms": qmin,
                          "sum_dist": float(np.sqrt(d2).sum())}))

    if "voxel" in ops:
        pc = small_gicp.PointCloud(target)
        for leaf in (0.005,):
            med, mn, out = timed(a.repeat, lambda: small_gicp.voxelgrid_sampling(pc, leaf, 1))
            print(json.dumps({**base, "op": "voxel", "threads": 1, "leaf_m": leaf,
                              "median_ms": med, "min_ms": mn, "points_out": out.size()}))

    if "icp" in ops:
        source = read_ply(f"{a.dir}/icp_source.ply")
        tpc, spc = small_gicp.PointCloud(target), small_gicp.PointCloud(source)
        check_tree = small_gicp.KdTree(target, num_threads=a.threads)

        def rmse(T):
            moved = source @ T[:3, :3].T + T[:3, 3]
            _, d2 = check_tree.batch_knn_search(moved, 1, num_threads=a.threads)
            d2 = d2[:, 0]
            inl = d2 < 0.02 ** 2  # strict, as ICP's correspondences
            return float(np.sqrt(d2[inl].mean())), float(inl.mean())

        # Default convergence test, and one forced to the full 30 iterations (as `bench icp`
        # with --eps-m 0). The tree build is inside the timed region, as in `bench icp`.
        for name, reps in (("default_eps", (0.1 * np.pi / 180, 1e-3)), ("no_eps", (0.0, 0.0))):
            def run():
                tree = small_gicp.KdTree(tpc, num_threads=a.threads)
                return small_gicp.align(tpc, spc, tree, registration_type="ICP",
                                        max_correspondence_distance=0.02, num_threads=a.threads,
                                        max_iterations=30, rotation_epsilon=reps[0],
                                        translation_epsilon=reps[1])
            med, mn, r = timed(a.icp_repeat, run)
            T = np.asarray(r.T_target_source)
            e, fit = rmse(T)
            print(json.dumps({**base, "op": "icp", "variant": name, "source_points": len(source),
                              "max_corr_m": 0.02, "max_iters": 30, "median_ms": med, "min_ms": mn,
                              "iterations": r.iterations, "converged": r.converged,
                              "rmse_m": e, "fitness": fit,
                              "transform": T.reshape(-1).tolist()}))


if __name__ == "__main__":
    main()
