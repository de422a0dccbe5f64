#!/usr/bin/env bash
# Issue 2's peer comparison on one machine, one data set, one session: exports the synthetic
# benchmark clouds, then runs small_gicp, Open3D and `phenotool bench` on them, ROUNDS times
# interleaved (so drift of a shared machine hits all of them alike). One JSON line per run.
#
#   pip install small_gicp==1.0.1 open3d==0.20.0 numpy    # (+ apt-get install libusb-1.0-0)
#   tools/peers/compare.sh [DIR] [ROUNDS] > peers.jsonl
#
# A peer that is not installed is skipped with a message on stderr. PCL has no maintained
# Python binding; it is not run here.
set -euo pipefail
cd "$(dirname "$0")/../.."
dir=${1:-target/peers}
rounds=${2:-2}
threads=2
cargo build --release -q -p tools --bin phenotool
P=target/release/phenotool
$P bench export --out "$dir"
have() { python3 -c "import $1" 2>/dev/null || { echo "compare: $1 not installed, skipped" >&2; return 1; }; }
for _ in $(seq "$rounds"); do
  if have small_gicp; then
    python3 tools/peers/small_gicp_peer.py "$dir" --threads $threads
    python3 tools/peers/small_gicp_peer.py "$dir" --threads 1 --ops knn
  fi
  if have open3d; then
    OMP_NUM_THREADS=$threads python3 tools/peers/open3d_peer.py "$dir"
  fi
  $P bench knn --input "$dir/target.ply" --query-file "$dir/knn_queries.ply" --repeat 11 --threads $threads
  $P bench knn --input "$dir/target.ply" --query-file "$dir/knn_queries.ply" --repeat 11 --threads 1
  $P bench voxel --input "$dir/target.ply" --leaf-m 0.005 --repeat 11
  $P bench ece --input "$dir/target.ply" --tol-m 0.01 --min-size 50 --repeat 5
  for eps in 0.000001 0; do
    $P bench icp --source "$dir/icp_source.ply" --target "$dir/target.ply" --max-corr-m 0.02 \
      --iters 30 --eps-m $eps --repeat 3 --threads $threads
  done
done
