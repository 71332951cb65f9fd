"""Scans/s from a bag to training arrays (``iltd3_nav.dataset``), beside rosbags' raw read + deserialize.

    python bench/dataset_throughput.py [--scans 10000] [--beams 1800] [--odom-hz 10] [--repeat 3]

Writes a synthetic rosbag2 MCAP bag (zstd chunks) of a robot driving in a room: LaserScans and commands
at 10 Hz, odometry at ``--odom-hz`` (the sim node's rate by default; real bases often publish 20-50 Hz).
Then times, in the same process: rosbags' AnyReader reading and deserialising every scan (the floor any
extraction pays), the dataset's own reading of all its topics (``read_bag``), and ``extract_bag`` doing
everything the dataset does (reading, odometry interpolation, command alignment, episodes, perception,
normalisation). The best of ``--repeat`` runs is printed for each, with the pipeline / raw-read ratio.
Target (issue 6): >= 20,000 scans/s for the pipeline.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from iltd3_nav.bagio import make_odom, make_scan, make_twist, write_bag
from iltd3_nav.cli import HelpFormatter
from iltd3_nav.dataset import ExtractOptions, Report, extract_bag, read_bag


def synthetic_messages(scans: int, beams: int, odom_hz: int = 10, seed: int = 0):
    """A circular drive in a 6 m x 4 m room: ranges to the walls plus noise, some beams without return."""
    rng = np.random.default_rng(seed)
    bearings = -math.pi + np.arange(beams) * (2 * math.pi / beams)
    per_scan = max(1, odom_hz // 10)
    for k in range(scans * per_scan):
        t = k / (10 * per_scan)
        x, y, yaw = 1.5 * math.cos(0.05 * t), 1.0 * math.sin(0.05 * t), 0.05 * t + math.pi / 2
        t_ns = int(t * 1e9)
        yield ("/odom", "nav_msgs/msg/Odometry", t_ns, make_odom(t_ns, x, y, yaw)[1])
        if k % per_scan:
            continue
        yield ("/cmd_vel", "geometry_msgs/msg/Twist", t_ns, make_twist(0.1, 0.05)[1])
        angles = bearings + yaw
        with np.errstate(divide="ignore"):
            to_x = np.where(np.cos(angles) > 0, (3 - x) / np.cos(angles), (-3 - x) / np.cos(angles))
            to_y = np.where(np.sin(angles) > 0, (2 - y) / np.sin(angles), (-2 - y) / np.sin(angles))
        ranges = np.minimum(np.abs(to_x), np.abs(to_y)) + rng.normal(0, 0.01, beams)
        ranges[rng.random(beams) < 0.05] = np.inf
        scan_t = t_ns + 25_000_000
        yield ("/scan", "sensor_msgs/msg/LaserScan", scan_t, make_scan(scan_t, ranges, -math.pi,
                                                                       2 * math.pi / beams)[1])


def rosbags_read(bag: Path) -> int:
    from rosbags.highlevel import AnyReader

    count = 0
    with AnyReader([bag]) as reader:
        scans = [c for c in reader.connections if c.topic == "/scan"]
        for conn, _, raw in reader.messages(connections=scans):
            reader.deserialize(raw, conn.msgtype)
            count += 1
    return count


def best_rate(function, bag: Path, repeat: int) -> tuple[float, int]:
    best, count = math.inf, 0
    for _ in range(repeat):
        start = time.perf_counter()
        count = function(bag)
        best = min(best, time.perf_counter() - start)
    return count / best, count


def main() -> None:
    parser = argparse.ArgumentParser(formatter_class=HelpFormatter, description=__doc__.split("\n\n")[0])
    parser.add_argument("--scans", type=int, default=10_000, help="scans in the synthetic bag")
    parser.add_argument("--beams", type=int, default=1800, help="beams per scan")
    parser.add_argument("--odom-hz", type=int, default=10, help="odometry rate (a multiple of 10 Hz)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per method (best is reported)")
    args = parser.parse_args()
    torch.set_num_threads(1)  # nothing here uses torch; keep a shared machine's cores free anyway
    with tempfile.TemporaryDirectory() as tmp:
        bag = write_bag(Path(tmp) / "bench", synthetic_messages(args.scans, args.beams, args.odom_hz))
        size = sum(f.stat().st_size for f in bag.glob("*.mcap")) / 1e6
        print(f"bag: {args.scans} scans x {args.beams} beams, odometry at {args.odom_hz} Hz, {size:.0f} MB (zstd MCAP)")
        raw_rate, raw_count = best_rate(rosbags_read, bag, args.repeat)
        read_rate, _ = best_rate(lambda b: len(read_bag(b, ExtractOptions(), Report()).scans), bag, args.repeat)
        full_rate, full_count = best_rate(lambda b: len(extract_bag(b)[0]), bag, args.repeat)
    print(f"rosbags read + deserialize: {raw_rate:10,.0f} scans/s ({raw_count} scans)")
    print(f"iltd3 dataset, read only:   {read_rate:10,.0f} scans/s (scans, odometry and commands)")
    print(f"iltd3 dataset pipeline:     {full_rate:10,.0f} scans/s ({full_count} samples kept)")
    print(f"pipeline / raw read: {full_rate / raw_rate:.2f}; target >= 20,000 scans/s: "
          f"{'met' if full_rate >= 20_000 else 'NOT met'}")


if __name__ == "__main__":
    main()
