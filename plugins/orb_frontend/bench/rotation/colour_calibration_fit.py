#!/usr/bin/python3
"""Joint fit of the colour camera to the ground truth: intrinsics (fx, fy, cx, cy), the
colour-from-depth rotation Q and offset o, and optionally a scale s of every GT relative
rotation (R_c = exp(s log(Q R_d Q^T))), minimizing robust Sampson distances of ORB matches over
many frame pairs (every 12th frame and the one `gap` later). s = 1 held fixed vs free tells
whether the images agree with the GT rotations. Needs python3-numpy, -scipy, -opencv.
usage: colour_calibration_fit.py 7scenes|tum DIR GAP [INITIAL_FOCAL]"""
import glob
import numpy as np, cv2
from scipy.optimize import least_squares
import os, sys
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from rpe_ratio import read_tum, read_7scenes, associate, angle, Rotation
kind, d, gap = sys.argv[1], sys.argv[2], int(sys.argv[3])
if kind == '7scenes':
    imgs = sorted(glob.glob(d + '/frame-*.color.jpg')); gt = read_7scenes(d); poses = [gt[k] for k in sorted(gt)]; c0 = (320, 240)
else:
    imgs = sorted(glob.glob(d + '/rgb/*.png')); g = read_tum(d + '/groundtruth.txt'); poses = [g[k] for k in sorted(g)]; c0 = (319.5, 239.5)
orb = cv2.ORB_create(1500); bf = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
def hat(v): return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
pairs = []
for i in range(0, len(imgs) - gap, 12):
    j = i + gap
    ka, da = orb.detectAndCompute(cv2.imread(imgs[i], 0), None); kb, db = orb.detectAndCompute(cv2.imread(imgs[j], 0), None)
    m = [x for x in bf.match(da, db) if x.distance < 40]
    p1 = np.array([ka[x.queryIdx].pt for x in m]); p2 = np.array([kb[x.trainIdx].pt for x in m])
    T = np.linalg.inv(poses[j]) @ poses[i]
    pairs.append((p1, p2, T[:3, :3], T[:3, 3]))
def residuals(p, free_s):
    q, o, (fx, fy, cx, cy) = p[0:3], p[3:6], p[6:10]
    s = p[10] if free_s else 1.0
    Q = Rotation.from_rotvec(q).as_matrix()
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.]]); Ki = np.linalg.inv(K)
    out = []
    for p1, p2, Rd, td in pairs:
        Rc = Rotation.from_rotvec(s * Rotation.from_matrix(Q @ Rd @ Q.T).as_rotvec()).as_matrix()
        tc = Q @ td + (np.eye(3) - Rc) @ o
        F = Ki.T @ hat(tc) @ Rc @ Ki
        x1 = np.c_[p1, np.ones(len(p1))]; x2 = np.c_[p2, np.ones(len(p2))]
        Fx1 = x1 @ F.T; Ftx2 = x2 @ F
        out.append(np.sum(x2 * Fx1, 1) / np.sqrt(Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2))
    return np.concatenate(out)
f0 = float(sys.argv[4]) if len(sys.argv) > 4 else 550
for free_s in (False, True):
    p0 = np.r_[0, 0, 0, 0.025, 0, 0, f0, f0, c0[0], c0[1], 1.0][: 11 if free_s else 10]
    r = least_squares(residuals, p0, args=(free_s,), loss='cauchy', f_scale=1.0, x_scale=np.r_[0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 10, 10, 5, 5, 0.05][:len(p0)])
    e = np.abs(r.fun)
    print(f'{"s free " if free_s else "s = 1  "}: median Sampson {np.median(e):.3f} px, mean(<2px) {np.mean(np.minimum(e, 2)):.3f}; '
          f'fx {r.x[6]:.1f} fy {r.x[7]:.1f} cx {r.x[8]:.1f} cy {r.x[9]:.1f}; Q {np.degrees(np.linalg.norm(r.x[:3])):.2f} deg; o {np.round(r.x[3:6], 3)}'
          + (f'; s {r.x[10]:.3f}' if free_s else ''))
