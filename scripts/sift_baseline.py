#!/usr/bin/env python3
"""WildNav's method with OpenCV SIFT, the speed baseline of `bench --sift N`.

For every photo, every tile of map.csv is described afresh and matched (as the thesis'
Algorithm 1 recomputed every tile's features per photo): SIFT keypoints, brute-force 2-NN
with Lowe's ratio test, a RANSAC homography; the tile with the most inliers wins and the photo
centre is mapped into it, position linear in lat/lon between the tile's corners (eq. 3.1/3.2).

Writes one JSON object per photo to stdout: file, ms (wall time of that photo), inliers, and
lat/lon (null when no tile gave a homography). Run by the bench with the interpreter of
.cache/venv-bench (scripts/setup-sift-baseline.sh).
"""

import argparse
import csv
import json
import os
import time

import cv2
import numpy as np


def read_map(path):
    tiles = []
    with open(path, newline="") as f:
        for row in csv.DictReader(f, skipinitialspace=True):
            vals = [v.strip().strip("\"'") for v in row.values()]
            tiles.append(
                (
                    os.path.join(os.path.dirname(path), vals[0]),
                    float(vals[1]),
                    float(vals[2]),
                    float(vals[3]),
                    float(vals[4]),
                )
            )
    return tiles


def locate(photo, tiles, sift, matcher):
    kp_p, des_p = sift.detectAndCompute(photo, None)
    best = (0, None)
    if des_p is None:
        return best
    h, w = photo.shape
    centre = np.float32([[[w / 2, h / 2]]])
    for path, lat0, lon0, lat1, lon1 in tiles:
        tile = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
        kp_t, des_t = sift.detectAndCompute(tile, None)
        if des_t is None or len(kp_t) < 2:
            continue
        pairs = matcher.knnMatch(des_p, des_t, k=2)
        good = [m for m, *n in pairs if n and m.distance < 0.75 * n[0].distance]
        if len(good) < 10:
            continue
        src = np.float32([kp_p[m.queryIdx].pt for m in good]).reshape(-1, 1, 2)
        dst = np.float32([kp_t[m.trainIdx].pt for m in good]).reshape(-1, 1, 2)
        hom, mask = cv2.findHomography(src, dst, cv2.RANSAC, 5.0)
        if hom is None:
            continue
        inliers = int(mask.sum())
        if inliers > best[0]:
            x, y = cv2.perspectiveTransform(centre, hom)[0][0]
            th, tw = tile.shape
            lat = lat0 + (lat1 - lat0) * y / th
            lon = lon0 + (lon1 - lon0) * x / tw
            best = (inliers, (float(lat), float(lon)))
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", required=True, help="WildNav map.csv")
    ap.add_argument("--photos", required=True, help="photo_metadata.csv")
    ap.add_argument("--count", type=int, default=5, help="first N photos")
    args = ap.parse_args()
    cv2.setNumThreads(os.cpu_count() or 1)
    tiles = read_map(args.map)
    sift = cv2.SIFT_create()
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    folder = os.path.dirname(args.photos)
    with open(args.photos, newline="") as f:
        rows = list(csv.DictReader(f))[: args.count]
    for row in rows:
        start = time.perf_counter()
        photo = cv2.imread(os.path.join(folder, row["Filename"]), cv2.IMREAD_GRAYSCALE)
        inliers, pos = locate(photo, tiles, sift, matcher)
        ms = (time.perf_counter() - start) * 1e3
        out = {"file": row["Filename"], "ms": ms, "inliers": inliers}
        out["lat"], out["lon"] = pos if pos else (None, None)
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
