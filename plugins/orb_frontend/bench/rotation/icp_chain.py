#!/usr/bin/python3
"""Depth-only odometry on a 7-Scenes folder: a chain of frame-to-frame point-to-plane ICPs
(README "Dense depth terms in local BA"), as a yardstick for what the depth alone says. A
simpler ICP than the C++ align_depth (subsampling instead of block means, no Huber weights,
no normal test), the same association and noise model.

Each frame `step` apart is aligned to the previous one (projective association on the depth
subsampled by `reduce`, normals by central differences, residuals whitened by sigma ~ z^2, 5 cm gate
(10 cm in the first 5 iterations), 25 Gauss-Newton iterations, the previous motion as the start).
Prints the SE3-aligned ATE of the chain against the ground truth and the error at 10 points along it.
Usage: icp_chain.py 7SCENES_FOLDER [--step 3] [--frames 500] [--reduce 4] [--focal 585]
Needs python3-numpy python3-opencv.
"""
import argparse
import numpy as np
import cv2


def load_depth(folder, i, reduce):
    d = cv2.imread(f'{folder}/frame-{i:06d}.depth.png', cv2.IMREAD_UNCHANGED).astype(np.float64) / 1000.0
    d[(d <= 0.1) | (d > 6)] = 0
    return d[::reduce, ::reduce]


def gt_pose(folder, i):
    T = np.loadtxt(f'{folder}/frame-{i:06d}.pose.txt')
    U, _, Vt = np.linalg.svd(T[:3, :3])
    T[:3, :3] = U @ Vt
    return T


def back_project(d, f, reduce):
    h, w = d.shape
    c = 320 / reduce, 240 / reduce  # d[::reduce] keeps full pixel x * reduce: c' = c / reduce
    v, u = np.mgrid[0:h, 0:w]
    return np.dstack(((u - c[0]) * d / f, (v - c[1]) * d / f, d)), c


def normals(P):
    dx = np.zeros_like(P)
    dy = np.zeros_like(P)
    dx[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dy[1:-1] = P[2:] - P[:-2]
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=2, keepdims=True)
    ok = (norm[..., 0] > 1e-12) & (P[..., 2] > 0)
    return n / np.maximum(norm, 1e-12), ok


def se3_exp_small(xi):
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(xi[3:])[0]
    T[:3, 3] = xi[:3]
    return T


def icp(ref_depth, cur_depth, T_ref_cur, f, reduce, iterations=25):
    P_ref, _ = back_project(ref_depth, f, reduce)
    return icp_to_points(P_ref, cur_depth, T_ref_cur, f, reduce, iterations)


def icp_to_points(P_ref, cur_depth, T_ref_cur, f, reduce, iterations=25):
    """Aligns cur_depth to the vertex map P_ref (h x w x 3 in ref's camera, 0 = none; a depth
    map back-projected, or a model ray-cast: tsdf_odometry.py)."""
    P_cur, (cx, cy) = back_project(cur_depth, f, reduce)
    N_ref, ok_ref = normals(P_ref)
    src = P_cur[cur_depth > 0]
    h, w = P_ref.shape[:2]
    for it in range(iterations):
        q = src @ T_ref_cur[:3, :3].T + T_ref_cur[:3, 3]
        z = q[:, 2]
        front = z > 0.1
        zs = np.where(front, z, 1)
        u = np.round(q[:, 0] / zs * f + cx).astype(int)
        v = np.round(q[:, 1] / zs * f + cy).astype(int)
        keep = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        u, v, q = u[keep], v[keep], q[keep]
        target, n = P_ref[v, u], N_ref[v, u]
        r = np.einsum('ij,ij->i', n, q - target)
        gate = 0.05 * (2 if it < 5 else 1)
        good = ok_ref[v, u] & (np.abs(r) < gate) & (np.linalg.norm(q - target, axis=1) < gate)
        q, n, r = q[good], n[good], r[good]
        s = 1 / np.maximum(q[:, 2], 0.3) ** 2
        J = np.hstack((n, np.cross(q, n))) * s[:, None]
        xi = -np.linalg.solve(J.T @ J, J.T @ (r * s))
        T_ref_cur = se3_exp_small(xi) @ T_ref_cur
    return T_ref_cur


def se3_aligned_errors(folder, T_world, index):
    """Position errors (m) of poses T_world[k] of frames index[k] after SE3 alignment to the GT."""
    E = np.array([T[:3, 3] for T in T_world])
    G0 = np.linalg.inv(gt_pose(folder, 0))
    G = np.array([(G0 @ gt_pose(folder, i))[:3, 3] for i in index])
    me, mg = E.mean(0), G.mean(0)
    U, _, Vt = np.linalg.svd((E - me).T @ (G - mg))
    D = np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))])
    aligned = ((Vt.T @ D @ U.T) @ (E - me).T).T + mg
    return np.linalg.norm(aligned - G, axis=1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('folder')
    ap.add_argument('--step', type=int, default=3)
    ap.add_argument('--frames', type=int, default=500)
    ap.add_argument('--reduce', type=int, default=4)
    ap.add_argument('--focal', type=float, default=585.0)
    a = ap.parse_args()
    f = a.focal / a.reduce
    T_world = [np.eye(4)]
    index = [0]
    motion = np.eye(4)
    previous = load_depth(a.folder, 0, a.reduce)
    for j in range(a.step, a.frames, a.step):
        current = load_depth(a.folder, j, a.reduce)
        motion = icp(previous, current, motion.copy(), f, a.reduce)
        T_world.append(T_world[-1] @ motion)
        index.append(j)
        previous = current
    err = se3_aligned_errors(a.folder, T_world, index)
    print(f'ICP chain, every {a.step}th frame, 1/{a.reduce} resolution: SE3 ATE {100 * np.sqrt(np.mean(err ** 2)):.2f} cm')
    print('error along it (cm):', ' '.join(f'{100 * e:.1f}' for e in err[::max(1, len(err) // 10)]))


if __name__ == '__main__':
    main()
