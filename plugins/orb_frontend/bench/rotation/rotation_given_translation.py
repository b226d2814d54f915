#!/usr/bin/python3
"""Tracker-free check: rotation between frames i and i+gap that best explains ORB matches
(robust Sampson distance) with the translation direction fixed to the ground truth's, for an
assumed K. Ratio angle(R_fit)/angle(R_gt) and per-axis slopes. Every 12th frame and the one
`gap` later. usage: rotation_given_translation.py 7scenes|tum DIR GAP FX FY [start-from-identity]"""
import glob
import numpy as np, cv2
from scipy.optimize import least_squares
import os, sys
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from rpe_ratio import read_tum, read_7scenes, angle, Rotation
kind, d, gap, fx, fy = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5])
ident = len(sys.argv) > 6
if kind == '7scenes':
    imgs = sorted(glob.glob(d + '/frame-*.color.jpg')); gt = read_7scenes(d); poses = [gt[k] for k in sorted(gt)]; cx, cy = 320, 240
else:
    imgs = sorted(glob.glob(d + '/rgb/*.png')); g = read_tum(d + '/groundtruth.txt'); poses = [g[k] for k in sorted(g)]; cx, cy = 319.5, 239.5
K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.]]); Ki = np.linalg.inv(K)
orb = cv2.ORB_create(1500); bf = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
def hat(v): return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
ratios, G, E = [], [], []
for i in range(0, len(imgs) - gap, 12):
    j = i + gap
    ka, da = orb.detectAndCompute(cv2.imread(imgs[i], 0), None); kb, db = orb.detectAndCompute(cv2.imread(imgs[j], 0), None)
    m = [x for x in bf.match(da, db) if x.distance < 40]
    x1 = np.c_[np.array([ka[x.queryIdx].pt for x in m]), np.ones(len(m))] @ Ki.T
    x2 = np.c_[np.array([kb[x.trainIdx].pt for x in m]), np.ones(len(m))] @ Ki.T
    T = np.linalg.inv(poses[j]) @ poses[i]; Rg, tg = T[:3, :3], T[:3, 3]
    if angle(Rg) < 2 or np.linalg.norm(tg) < 0.02: continue
    t = tg / np.linalg.norm(tg)
    def res(w):
        F = hat(t) @ Rotation.from_rotvec(w).as_matrix()  # essential matrix, normalized coords
        Fx1 = x1 @ F.T; Ftx2 = x2 @ F
        num = np.sum(x2 * Fx1, 1)
        den = np.sqrt(Fx1[:, 0] ** 2 * fx ** 2 + Fx1[:, 1] ** 2 * fy ** 2 + Ftx2[:, 0] ** 2 * fx ** 2 + Ftx2[:, 1] ** 2 * fy ** 2)
        return num / den * 1.0  # ~pixels (Sampson, scaled by the focal lengths)
    w0 = np.zeros(3) if ident else Rotation.from_matrix(Rg).as_rotvec()
    r = least_squares(res, w0, loss='cauchy', f_scale=1.0)
    ratios.append(np.linalg.norm(r.x) / angle(Rg) * 180 / np.pi)
    G.append(Rotation.from_matrix(Rg).as_rotvec()); E.append(r.x)
G, E = np.array(G), np.array(E)
sl = [(E[:, c] @ G[:, c]) / (G[:, c] @ G[:, c]) for c in range(3)]
print(f'{kind} gap {gap} fx {fx} fy {fy} pairs {len(ratios)}: median ratio {np.median(ratios):.3f}, slopes tilt {sl[0]:.3f} pan {sl[1]:.3f} roll {sl[2]:.3f}')
