#!/usr/bin/python3
"""Depth-only frame-to-model odometry on a 7-Scenes folder (README "Frame-to-model depth
terms"), the yardstick for depth_alignment_model: each frame `step` apart is aligned by
point-to-plane ICP (icp_chain.py's association, noise model and gates) to a TSDF ray-cast at
the predicted pose (the previous motion repeated). The TSDF (2 cm voxels, 6 cm band, running
average; fused along each pixel's ray at 1/2 resolution) holds every frame so far
(KinectFusion), or with --last K only the last K frames, rebuilt for each frame (what the
front end does with a keyframe's partners). Prints the SE3-aligned ATE against the ground truth.
Usage: tsdf_odometry.py 7SCENES_FOLDER [--step 3] [--frames 500] [--last 0] [--save TRAJ.npy]
Needs python3-numpy python3-opencv; about 2 min (all frames) to 6 min (--last 8) here.
"""
import argparse, os, sys
import numpy as np
import cv2
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from icp_chain import load_depth, back_project, icp_to_points, se3_aligned_errors

VOX = 0.02
TRUNC = 0.06
# Dense volume, 8 x 6 x 7.2 m in the first camera's frame (the 500-frame 7-Scenes snippets stay inside).
ORIGIN = np.array([-3.0, -3.0, -1.5])
DIMS = np.array([400, 300, 360])


class Tsdf:
    def __init__(self):
        self.d = np.ones(DIMS, np.float32)
        self.w = np.zeros(DIMS, np.float32)

    def integrate(self, depth, f, reduce, T_world_cam):
        P, _ = back_project(depth, f, reduce)
        ok = depth > 0
        P = P[ok]
        z = P[:, 2]
        ray = P / z[:, None]  # point at depth t along the ray: ray * t (t = z)
        for off in np.arange(-TRUNC, TRUNC + 1e-9, VOX * 0.5):
            t = z + off
            X = (ray * t[:, None]) @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
            idx = np.floor((X - ORIGIN) / VOX).astype(int)
            inside = np.all((idx >= 0) & (idx < DIMS), axis=1)
            idx = idx[inside]
            sdf = np.clip(-off / TRUNC, -1, 1)  # in front of the surface positive
            flat = np.ravel_multi_index(idx.T, DIMS)
            flat, first = np.unique(flat, return_index=True)
            d = self.d.reshape(-1)
            w = self.w.reshape(-1)
            d[flat] = (d[flat] * w[flat] + sdf) / (w[flat] + 1)
            w[flat] = np.minimum(w[flat] + 1, 100)

    def raycast(self, shape, f, c, T_world_cam):
        h, w = shape
        v, u = np.mgrid[0:h, 0:w]
        rays = np.dstack(((u - c[0]) / f, (v - c[1]) / f, np.ones((h, w)))).reshape(-1, 3)
        R, t0 = T_world_cam[:3, :3], T_world_cam[:3, 3]
        dirs = rays @ R.T
        out = np.zeros(len(rays))
        prev_val = np.ones(len(rays))
        prev_t = np.zeros(len(rays))
        found = np.zeros(len(rays), bool)
        for t in np.arange(0.3, 5.0, VOX * 0.75):
            X = t0 + dirs * t
            idx = np.floor((X - ORIGIN) / VOX).astype(int)
            inside = np.all((idx >= 0) & (idx < DIMS), axis=1)
            val = np.ones(len(rays))
            wt = np.zeros(len(rays))
            ii = idx[inside]
            val[inside] = self.d[ii[:, 0], ii[:, 1], ii[:, 2]]
            wt[inside] = self.w[ii[:, 0], ii[:, 1], ii[:, 2]]
            val[wt == 0] = np.nan
            cross = ~found & (prev_val > 0) & (val <= 0) & np.isfinite(prev_val) & np.isfinite(val)
            tc = prev_t + (t - prev_t) * prev_val / np.where(cross, prev_val - val, 1)
            out[cross] = tc[cross]
            found |= cross
            prev_val = np.where(np.isfinite(val), val, 1.0)
            prev_t = np.full(len(rays), t)
        z = out  # ray z component is 1: t is the depth
        return (rays * z[:, None]).reshape(h, w, 3), z.reshape(h, w)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('folder')
    ap.add_argument('--step', type=int, default=3)
    ap.add_argument('--frames', type=int, default=500)
    ap.add_argument('--last', type=int, default=0, help='model of the last K frames only (0: all)')
    ap.add_argument('--save', default='')
    a = ap.parse_args()
    reduce = 4
    f = 585.0 / reduce
    c = (320 / reduce, 240 / reduce)
    fused = Tsdf()
    fine = [load_depth(a.folder, 0, 2)]  # the 1/2-resolution depth each model is fused from
    T_world = [np.eye(4)]
    index = [0]
    fused.integrate(fine[0], 585.0 / 2, 2, T_world[0])
    motion = np.eye(4)
    for j in range(a.step, a.frames, a.step):
        cur = load_depth(a.folder, j, reduce)
        pred = T_world[-1] @ motion
        if a.last > 0:
            model = Tsdf()
            for k in range(max(0, len(T_world) - a.last), len(T_world)):
                model.integrate(fine[k], 585.0 / 2, 2, T_world[k])
        else:
            model = fused
        P_model, z = model.raycast(cur.shape, f, c, pred)
        P_model[z <= 0] = 0
        T_new = pred @ icp_to_points(P_model, cur, np.eye(4), f, reduce, 20)
        motion = np.linalg.inv(T_world[-1]) @ T_new
        T_world.append(T_new)
        index.append(j)
        fine.append(load_depth(a.folder, j, 2))
        if a.last == 0:
            fused.integrate(fine[-1], 585.0 / 2, 2, T_new)
        if a.last > 0 and len(fine) > a.last:
            fine[-a.last - 1] = None
    err = se3_aligned_errors(a.folder, T_world, index)
    model_name = f'the last {a.last} frames' if a.last > 0 else 'all frames'
    print(f'frame-to-model ICP (TSDF of {model_name}), every {a.step}th frame: SE3 ATE {100 * np.sqrt(np.mean(err ** 2)):.2f} cm')
    print('error along it (cm):', ' '.join(f'{100 * e:.1f}' for e in err[::max(1, len(err) // 10)]))
    if a.save:
        np.save(a.save, np.array(T_world))


if __name__ == '__main__':
    main()
