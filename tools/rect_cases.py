"""Reference numbers for src/data/rect_tests.rs (skimage draw.polygon, reference GraspRectangle maths).

Run: python3 tools/rect_cases.py   (numpy 2.x, scikit-image 0.26)
"""
import numpy as np
from skimage.draw import polygon
# (row, col) corners as the reference stores them
a = np.array([[3, 2], [1, 8], [5, 10], [7, 4]], float)
rr, cc = polygon(a[:, 0], a[:, 1], (9, 12)); print("a", list(zip(rr.tolist(), cc.tolist())))
b = np.array([[-2.5, -1.2], [-2.5, 3.7], [2.2, 3.7], [2.2, -1.2]])
rr, cc = polygon(b[:, 0], b[:, 1], (4, 3)); print("b", list(zip(rr.tolist(), cc.tolist())))
def as_gr(cy, cx, ang, L, W):
    xo, yo = np.cos(ang), np.sin(ang)
    y1 = cy + L/2*yo; x1 = cx - L/2*xo; y2 = cy - L/2*yo; x2 = cx + L/2*xo
    return np.array([[y1-W/2*xo, x1-W/2*yo], [y2-W/2*xo, x2-W/2*yo], [y2+W/2*xo, x2+W/2*yo], [y1+W/2*xo, x1+W/2*yo]])
g = as_gr(10, 12, 0.7, 12, 5)
rr, cc = polygon(g[:, 0], g[:, 1], (20, 20)); print("g count", len(rr), "first", list(zip(rr[:4].tolist(), cc[:4].tolist())), "sum r", rr.sum(), "sum c", cc.sum())
# compact_polygon_coords of the Cornell-like rect a
p = a
dx = p[1,1]-p[0,1]; dy = p[1,0]-p[0,0]
ang = (np.arctan2(-dy, dx) + np.pi/2) % np.pi - np.pi/2
L = np.sqrt(dx**2+dy**2); W = np.sqrt((p[2,1]-p[1,1])**2+(p[2,0]-p[1,0])**2)
ctr = p.mean(axis=0).astype(int)
print("a angle", ang, "len", L, "wid", W, "center", p.mean(axis=0), ctr)
cg = as_gr(ctr[0], ctr[1], ang, L/3, W)
rr, cc = polygon(cg[:, 0], cg[:, 1], (9, 12)); print("compact", list(zip(rr.tolist(), cc.tolist())))
