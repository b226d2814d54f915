#!/usr/bin/python3
"""Relative pose error per segment of a 7-Scenes trajectory (README "Dense depth terms in local BA").

For every frame pair (i, i+gap) of the estimate, the relative motion's translation error (cm)
and rotation error (deg) against the ground truth (rotations projected onto SO(3) first, as
rpe_ratio.py), averaged over segments of `segment` frames by the pair's first frame.
Usage: rpe_segments.py GAP 7SCENES_FOLDER EST.txt [EST2.txt ...] [--segment 50] [--fps 30]
EST: TUM file (timestamp tx ty tz qx qy qz qw, T_world_cam), frame index = round(t * fps).
"""
import argparse
import numpy as np
from scipy.spatial.transform import Rotation


def gt_pose(folder, i):
    T = np.loadtxt(f'{folder}/frame-{i:06d}.pose.txt')
    U, _, Vt = np.linalg.svd(T[:3, :3])
    T[:3, :3] = U @ Vt
    return T


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('gap', type=int)
    ap.add_argument('gt')
    ap.add_argument('est', nargs='+')
    ap.add_argument('--segment', type=int, default=50)
    ap.add_argument('--fps', type=float, default=30.0)
    a = ap.parse_args()
    for path in a.est:
        poses = {}
        for r in np.loadtxt(path, ndmin=2):
            T = np.eye(4)
            T[:3, :3] = Rotation.from_quat(r[4:8]).as_matrix()
            T[:3, 3] = r[1:4]
            poses[int(round(r[0] * a.fps))] = T
        last = max(poses)
        cells = []
        for start in range(0, last - a.gap + 1, a.segment):
            dt, dr = [], []
            for i in range(start, min(start + a.segment, last - a.gap + 1)):
                if i not in poses or i + a.gap not in poses:
                    continue
                E = np.linalg.inv(poses[i]) @ poses[i + a.gap]
                G = np.linalg.inv(gt_pose(a.gt, i)) @ gt_pose(a.gt, i + a.gap)
                dt.append(np.linalg.norm(E[:3, 3] - G[:3, 3]))
                dr.append(np.degrees(np.linalg.norm(Rotation.from_matrix(E[:3, :3].T @ G[:3, :3]).as_rotvec())))
            if dt:
                cells.append(f'{100 * np.mean(dt):.1f}cm/{np.mean(dr):.2f}d')
        print(path, ' '.join(cells))


if __name__ == '__main__':
    main()
