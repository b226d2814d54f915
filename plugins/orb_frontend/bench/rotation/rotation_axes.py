#!/usr/bin/python3
# usage: rotation_axes.py EST.txt GT [gaps]. Per-axis slope of estimated vs GT relative rotation vectors
# (camera frame of frame i) and translations: a focal-length error scales tilt (x) and pan (y)
# but not roll (z, about the optical axis).
import numpy as np
import os, sys
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from rpe_ratio import read_tum, read_7scenes, associate, angle, Rotation
est = read_tum(sys.argv[1]); g = sys.argv[2]
gt = read_7scenes(g) if os.path.isdir(g) and not os.path.exists(g + '/groundtruth.txt') else read_tum(g + '/groundtruth.txt' if os.path.isdir(g) else g)
pairs = associate(est, gt)
for k in [int(x) for x in (sys.argv[3] if len(sys.argv) > 3 else '10,30').split(',')]:
    E, G, TE, TG = [], [], [], []
    for i in range(len(pairs) - k):
        a, b = pairs[i], pairs[i + k]
        if abs((b[1] - a[1]) * 30 - k) > 0.5: continue
        Re = est[a[0]][:3, :3].T @ est[b[0]][:3, :3]; Rg = gt[a[1]][:3, :3].T @ gt[b[1]][:3, :3]
        E.append(Rotation.from_matrix(Re).as_rotvec()); G.append(Rotation.from_matrix(Rg).as_rotvec())
        TE.append(est[a[0]][:3, :3].T @ (est[b[0]][:3, 3] - est[a[0]][:3, 3])); TG.append(gt[a[1]][:3, :3].T @ (gt[b[1]][:3, 3] - gt[a[1]][:3, 3]))
    E, G, TE, TG = map(np.array, (E, G, TE, TG))
    slope = [(E[:, c] @ G[:, c]) / (G[:, c] @ G[:, c]) for c in range(3)]
    tslope = [(TE[:, c] @ TG[:, c]) / (TG[:, c] @ TG[:, c]) for c in range(3)]
    # full 3x3 least squares E = G A
    A = np.linalg.lstsq(G, E, rcond=None)[0]
    print(f'gap {k}: rot slope x(tilt) {slope[0]:.3f} y(pan) {slope[1]:.3f} z(roll) {slope[2]:.3f} | trans slope x {tslope[0]:.3f} y {tslope[1]:.3f} z {tslope[2]:.3f}')
    print('   rot map A (est = gt A):', np.array2string(A.T, precision=3).replace('\n', ' '))
