#!/usr/bin/python3
"""Relative-motion ratios (README "Known limits": the 7-Scenes rotation shortfall) of an estimated trajectory against ground truth.

For gaps k: pairs (i, i+k) of frames present in both; R_rel = R_i^T R_{i+k} (T_world_cam
convention, so the relative motion expressed in camera i). Prints median/mean of
angle(R_est_rel)/angle(R_gt_rel) over pairs whose GT angle > min_deg, and the same for the
relative translation norms (pairs whose GT translation > min_t).
Usage: rpe_ratio.py EST.txt GT [--scale S] [--gaps 1,5,10,30,60]
GT: a TUM file (timestamp tx ty tz qx qy qz qw) or a 7-Scenes folder (frame-N.pose.txt, 30 Hz).
"""
import sys, os, glob, argparse
import numpy as np
from scipy.spatial.transform import Rotation


def read_tum(path):
    poses = {}
    for line in open(path):
        if not line.strip() or line.startswith('#'):
            continue
        v = [float(x) for x in line.split()]
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(v[4:8]).as_matrix()
        T[:3, 3] = v[1:4]
        poses[round(v[0], 6)] = T
    return poses


def read_7scenes(folder):
    poses = {}
    for f in sorted(glob.glob(os.path.join(folder, 'frame-*.pose.txt'))):
        n = int(os.path.basename(f)[6:12])
        T = np.loadtxt(f)
        # KinectFusion's matrices are not orthonormal (singular values 0.9999): their raw trace
        # inflates small angles (gap 1: GT-vs-GT ratio 0.32). Project onto SO(3).
        U, _, Vt = np.linalg.svd(T[:3, :3])
        T[:3, :3] = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
        poses[round(n / 30.0, 6)] = T
    return poses


def associate(est, gt, max_dt=0.005):
    gt_keys = np.array(sorted(gt))
    pairs = []
    for t in sorted(est):
        j = np.searchsorted(gt_keys, t)
        best = None
        for c in (j - 1, j):
            if 0 <= c < len(gt_keys) and abs(gt_keys[c] - t) <= max_dt:
                if best is None or abs(gt_keys[c] - t) < abs(best - t):
                    best = gt_keys[c]
        if best is not None:
            pairs.append((t, best))
    return pairs


def angle(R):
    return np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('est'); ap.add_argument('gt')
    ap.add_argument('--gaps', default='1,5,10,30,60')
    ap.add_argument('--min-deg', type=float, default=1.0)
    ap.add_argument('--min-t', type=float, default=0.01)
    ap.add_argument('--scale', type=float, default=0.0, help='estimate scale (0 = fit median per gap for mono)')
    ap.add_argument('--mono', action='store_true', help='translation ratio normalised by its median (scale free)')
    a = ap.parse_args()
    est = read_tum(a.est)
    gt = read_7scenes(a.gt) if os.path.isdir(a.gt) and not os.path.exists(os.path.join(a.gt, 'groundtruth.txt')) \
        else read_tum(os.path.join(a.gt, 'groundtruth.txt') if os.path.isdir(a.gt) else a.gt)
    pairs = associate(est, gt)
    E = [est[t] for t, _ in pairs]; G = [gt[g] for _, g in pairs]
    n = len(pairs)
    print(f'{n} associated frames; est {len(est)}, gt {len(gt)}')
    print(f'{"gap":>4} {"pairs":>6} {"rot med":>8} {"rot mean":>8} {"gt deg":>7} {"pairsT":>6} {"t med":>7} {"t mean":>7} {"axis deg":>8}')
    out = {}
    for k in [int(x) for x in a.gaps.split(',')]:
        rr, tr, gdeg, axerr = [], [], [], []
        for i in range(n - k):
            # frames must be k apart in time (frame index), not just in list position
            if abs((pairs[i + k][1] - pairs[i][1]) * 30.0 - k) > 0.5:
                continue
            Re = E[i][:3, :3].T @ E[i + k][:3, :3]; Rg = G[i][:3, :3].T @ G[i + k][:3, :3]
            te = E[i][:3, :3].T @ (E[i + k][:3, 3] - E[i][:3, 3])
            tg = G[i][:3, :3].T @ (G[i + k][:3, 3] - G[i][:3, 3])
            ag = angle(Rg)
            if ag > a.min_deg:
                rr.append(angle(Re) / ag); gdeg.append(ag)
                ve = Rotation.from_matrix(Re).as_rotvec(); vg = Rotation.from_matrix(Rg).as_rotvec()
                axerr.append(np.degrees(np.arccos(np.clip(ve @ vg / (np.linalg.norm(ve) * np.linalg.norm(vg) + 1e-300), -1, 1))))
            if np.linalg.norm(tg) > a.min_t:
                tr.append(np.linalg.norm(te) / np.linalg.norm(tg))
        rr, tr = np.array(rr), np.array(tr)
        if a.scale > 0:
            tr = tr / a.scale
        elif a.mono and len(tr):
            tr = tr / np.median(tr)
        def s(x, f):
            return f(x) if len(x) else float('nan')
        print(f'{k:>4} {len(rr):>6} {s(rr, np.median):8.3f} {s(rr, np.mean):8.3f} {s(np.array(gdeg), np.median):7.2f} '
              f'{len(tr):>6} {s(tr, np.median):7.3f} {s(tr, np.mean):7.3f} {s(np.array(axerr), np.median):8.2f}')
        out[k] = (s(rr, np.median), s(tr, np.median))
    return out


if __name__ == '__main__':
    main()
