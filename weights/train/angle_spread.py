"""How much the executed grasp's angle varies across simulated scenes.

    tfgrasp sim --model M.tfg --scenes 200 --seed 2000000 --json | python angle_spread.py

Reads a `tfgrasp sim --json` report and prints the mean closing-line angle (degrees, in
the robot's base frame, modulo 180) and the resultant length of the doubled angles: 1 when
every scene is grasped at the same angle, about 0 when the angles are spread out. The
simulated objects lie at uniformly random yaw, so a network whose angle heads follow the
scene gives a value near 0; one whose angle heads ignore the input gives a value near 1.
"""

import json
import math
import sys


def spread(report: dict) -> tuple[int, float, float]:
    """(grasps, mean line angle in degrees, resultant length) of the scenes with a grasp."""
    angles = [
        math.atan2(s["grasp"]["closing_dir"][1], s["grasp"]["closing_dir"][0])
        for s in report["per_scene"]
        if s.get("grasp")
    ]
    if not angles:
        return 0, float("nan"), float("nan")
    c = sum(math.cos(2 * a) for a in angles) / len(angles)
    s = sum(math.sin(2 * a) for a in angles) / len(angles)
    return len(angles), math.degrees(math.atan2(s, c)) / 2, math.hypot(c, s)


if __name__ == "__main__":
    n, mean, r = spread(json.load(sys.stdin))
    print(f"{n} grasps: mean closing-line angle {mean:.1f} deg, resultant length {r:.2f}")
