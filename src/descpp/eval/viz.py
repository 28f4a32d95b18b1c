"""Match visualisation like the paper's Fig. 4: correct matches green, wrong ones red."""
from __future__ import annotations

import numpy as np


def draw_matches(img1, img2, kp1, kp2, idxs, correct=None, out=None, title: str = ""):
    """Side-by-side images with lines between matched keypoints; returns the RGB canvas."""
    import cv2

    def rgb(im):
        return np.stack([im] * 3, -1) if im.ndim == 2 else im[..., :3]

    a, b = rgb(img1), rgb(img2)
    h = max(a.shape[0], b.shape[0])
    canvas = np.zeros((h, a.shape[1] + b.shape[1], 3), np.uint8)
    canvas[:a.shape[0], :a.shape[1]] = a
    canvas[:b.shape[0], a.shape[1]:] = b
    canvas = (canvas * 0.7).astype(np.uint8)
    for n, (i, j) in enumerate(idxs):
        p = tuple(int(round(v)) for v in kp1[i])
        q = (int(round(kp2[j][0])) + a.shape[1], int(round(kp2[j][1])))
        colour = (0, 200, 255) if correct is None else ((40, 220, 40) if correct[n] else (230, 40, 40))
        cv2.line(canvas, p, q, colour, 1, cv2.LINE_AA)
        cv2.circle(canvas, p, 2, colour, -1)
        cv2.circle(canvas, q, 2, colour, -1)
    label = title + (f"  matches {len(idxs)}" if correct is None
                     else f"  correct {int(np.sum(correct))}/{len(idxs)}")
    cv2.putText(canvas, label, (10, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2, cv2.LINE_AA)
    if out is not None:
        cv2.imwrite(str(out), cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR))
    return canvas
