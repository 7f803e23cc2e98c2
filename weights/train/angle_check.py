"""Geometric check of the angle labels against the image content, under each augmentation.

    python weights/train/angle_check.py --sim DIR [--cornell DIR]

For each sample the object's principal axis is measured from the depth pixels standing
above the table (a plane fitted robustly to the view, pixels more than `--above` metres
closer than it, the connected component under the grasp centres, second moments), and
compared with the closing-line angle of (a) the rectangles of the view (corner 0 to corner
1, `atan2(-drow, dcol)`, computed here, not by `data.rect_params`) and (b) the training
target maps (`atan2(sin, cos) / 2` on the quality pixels of that object, the engine's
rule). The view is the unaugmented crop or one augmentation at a time (rotation by fixed
angles, mirror, zoom, translation), drawn through `data.view_rects` with fixed parameters.
Label angle minus principal axis (mod 180 degrees) must not depend on the augmentation:
a label that turns the other way than the image, or a mirror that does not negate the
angle, shows up as a difference that moves with the rotation angle.

Angles are in the image's math convention (x = column to the right, y = row upwards,
counter-clockwise positive), the convention of `core/src/grasp.rs`.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import data  # noqa: E402  (first: it quiets OpenCV's TIFF warnings)

import cv2  # noqa: E402
import numpy as np  # noqa: E402


class FixedRng:
    """Stands in for the numpy generator in `data.view_rects`: fixed view parameters."""

    def __init__(self, shift=(0.0, 0.0), theta=0.0, zoom=1.0, mirror=False):
        self.shift, self.theta, self.zoom, self.mirror = shift, theta, zoom, mirror

    def uniform(self, lo, hi, size=None):
        if size == 2:
            return np.asarray(self.shift, np.float64)
        if lo == 0 and abs(hi - 2 * np.pi) < 1e-12:
            return self.theta
        return math.log(self.zoom)

    def random(self):
        return 0.0 if self.mirror else 1.0


AUG = data.Augment(rotate=True, zoom=(0.8, 1.25), shift=40.0, mirror=True, noise=0.0)


def views():
    """(name, augmentation, rng) of the views checked: each transform on its own."""
    out = [("none", data.Augment.none(), None), ("identity", AUG, FixedRng())]
    for deg in (30, 60, 90, 135, 200, 290):
        out.append((f"rot{deg}", AUG, FixedRng(theta=math.radians(deg))))
    out.append(("mirror", AUG, FixedRng(mirror=True)))
    out.append(("mirror+rot60", AUG, FixedRng(theta=math.radians(60), mirror=True)))
    out.append(("zoom0.8", AUG, FixedRng(zoom=0.8)))
    out.append(("zoom1.25", AUG, FixedRng(zoom=1.25)))
    out.append(("shift+30,-20", AUG, FixedRng(shift=(30.0, -20.0))))
    return out


def wrap180(deg):
    """Into (-90, 90]."""
    d = (deg + 90.0) % 180.0 - 90.0
    return np.where(d == -90.0, 90.0, d)


def line_mean(deg):
    """Circular mean of line angles (period 180 degrees) and resultant length."""
    z = np.exp(2j * np.radians(np.asarray(deg, np.float64)))
    m = z.mean()
    return float(wrap180(np.degrees(np.angle(m)) / 2)), float(abs(m))


def plane_residual(d: np.ndarray) -> np.ndarray:
    """Depth minus a quadratic surface fitted robustly to the table (objects negative)."""
    yy, xx = np.mgrid[: d.shape[0], : d.shape[1]] / float(d.shape[0])
    a = np.stack([yy.ravel(), xx.ravel(), np.ones(d.size), yy.ravel() ** 2, xx.ravel() ** 2,
                  (xx * yy).ravel()], 1).astype(np.float64)
    z = d.ravel().astype(np.float64)
    keep = np.ones(d.size, bool)
    for _ in range(8):
        coef = np.linalg.lstsq(a[keep], z[keep], rcond=None)[0]
        r = z - a @ coef
        sigma = 1.4826 * np.median(np.abs(r[keep] - np.median(r[keep])))
        keep = r > -max(3 * sigma, 0.002)  # the table, not the objects standing on it
    return r.reshape(d.shape)


def object_axis(depth: np.ndarray, seeds: np.ndarray, above: float):
    """(axis angle deg, elongation sqrt(l1/l2), mask) of the object under `seeds` (K, 2) row/col."""
    r = plane_residual(depth)
    mask = (r < -above).astype(np.uint8)
    n, lab = cv2.connectedComponents(mask, connectivity=8)
    votes = np.zeros(n, int)
    for row, col in np.round(seeds).astype(int):
        if 0 <= row < depth.shape[0] and 0 <= col < depth.shape[1]:
            votes[lab[row, col]] += 1
    votes[0] = 0
    if votes.max() == 0:
        return None
    obj = lab == int(votes.argmax())
    rows, cols = np.nonzero(obj)
    if len(rows) < 30:
        return None
    x, y = cols - cols.mean(), -(rows - rows.mean())  # y up
    cov = np.cov(np.stack([x, y]))
    w, v = np.linalg.eigh(cov)
    major = v[:, 1]
    axis = math.degrees(math.atan2(major[1], major[0]))
    return float(wrap180(axis)), float(math.sqrt(w[1] / max(w[0], 1e-9))), obj


def rect_angles(rects: np.ndarray) -> np.ndarray:
    """Closing-line angle (deg) of corner 0 -> corner 1, y up."""
    d = rects[:, 1] - rects[:, 0]  # (row, col)
    return wrap180(np.degrees(np.arctan2(-d[:, 0], d[:, 1])))


def check(sample: data.Sample, above: float, min_elong: float):
    """Per view: label minus axis (deg) for rectangles and target maps, or None."""
    res = {}
    for name, aug, rng in views():
        x, rects = data.view_rects(sample, aug, rng)
        if len(rects) == 0:
            continue
        centres = rects.mean(1)
        ax = object_axis(x[0], centres, above)
        if ax is None or ax[1] < min_elong:
            continue
        axis, elong, obj = ax
        on_obj = np.array([obj[int(round(r)), int(round(c))] if 0 <= round(r) < data.OUT
                           and 0 <= round(c) < data.OUT else False for r, c in centres])
        if not on_obj.any():
            continue
        rect_d, rect_len = line_mean(rect_angles(rects[on_obj]) - axis)
        t = data.targets(rects[on_obj])
        sel = (t[0] > 0.5) & obj
        if sel.sum() < 5:
            continue
        map_deg = np.degrees(np.arctan2(t[2][sel], t[1][sel]) / 2)
        map_d, map_len = line_mean(map_deg - axis)
        res[name] = {"axis": round(axis, 1), "elong": round(elong, 2),
                     "rect_minus_axis": round(rect_d, 1), "rect_R": round(rect_len, 2),
                     "map_minus_axis": round(map_d, 1), "map_R": round(map_len, 2),
                     "n_rects": int(on_obj.sum())}
    return res


def summarise(results: dict, label: str):
    names = [n for n, _, _ in views()]
    print(f"\n{label}: label minus principal axis (deg), per view; deviation from the same "
          "sample's unaugmented value (its negative for mirrored views)")
    print(f"{'view':>14} {'n':>4} {'rect-axis':>10} {'map-axis':>9} "
          f"{'|dev rect| med/max':>19} {'|dev map| med/max':>18}")
    for n in names:
        rows = [(r[n], r["none"]) for r in results.values() if n in r and "none" in r]
        if not rows:
            continue
        ra = [a["rect_minus_axis"] for a, _ in rows]
        ma = [a["map_minus_axis"] for a, _ in rows]
        # A mirror negates both angles, so the difference turns into its negative.
        sgn = -1.0 if "mirror" in n else 1.0
        dr = np.abs(wrap180(np.array([a["rect_minus_axis"] - sgn * b["rect_minus_axis"]
                                      for a, b in rows])))
        dm = np.abs(wrap180(np.array([a["map_minus_axis"] - sgn * b["map_minus_axis"]
                                      for a, b in rows])))
        print(f"{n:>14} {len(rows):>4} {line_mean(ra)[0]:>10.1f} {line_mean(ma)[0]:>9.1f} "
              f"{np.median(dr):>9.1f}/{dr.max():>7.1f} {np.median(dm):>9.1f}/{dm.max():>6.1f}")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sim", type=pathlib.Path, action="append", default=[])
    p.add_argument("--cornell", type=pathlib.Path)
    p.add_argument("--above", type=float, default=0.01, help="object: this much above the table (m)")
    p.add_argument("--min-elong", type=float, default=2.0)
    p.add_argument("--json", type=pathlib.Path)
    a = p.parse_args()
    out = {}
    for d in a.sim:
        res = {f"{i}:{s.id}": check(s, a.above, a.min_elong) for i, s in enumerate(data.load_dir(d))}
        res = {k: v for k, v in res.items() if v}
        summarise(res, f"simulated {d}")
        out[str(d)] = res
    if a.cornell:
        res = {f"{i}:{s.id}": check(s, a.above, a.min_elong)
               for i, s in enumerate(data.load_dir(a.cornell))}
        res = {k: v for k, v in res.items() if v}
        summarise(res, f"Cornell {a.cornell}")
        out[str(a.cornell)] = res
    if a.json:
        a.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
