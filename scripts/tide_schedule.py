#!/usr/bin/env python3
"""Write sweeps/data/tide_schedule.csv: a planned schedule of Example 1's task
fractions driven by a synthetic tide, for `sweeps/tide.toml`.

The tide is the sum of the four principal constituents (periods in hours,
amplitudes in metres, phases in radians, chosen for a mixed semidiurnal
coast):

    M2  12.4206012 h  1.00 m  0.0
    S2  12.0000000 h  0.46 m  0.5
    K1  23.9344697 h  0.58 m  1.2
    O1  25.8193417 h  0.41 m  2.0

h(t) = sum A cos(2 pi t / T + phase); eta = h / sum A lies in [-1, 1]. The
schedule keeps 10% of the team on task 0 and splits the rest between tasks 1
and 2 with the tide: Y1 = 0.9 (0.5 + 0.4 eta), Y2 = 0.9 (0.5 - 0.4 eta).
Rows every 600 s from 0 to 100 h, time in seconds (the spec converts with
reference.time_scale = 1/3600), fractions to 12 decimals (each row sums to 1
within 1e-11).
"""
import math
import pathlib

CONSTITUENTS = [
    ("M2", 12.4206012, 1.00, 0.0),
    ("S2", 12.0000000, 0.46, 0.5),
    ("K1", 23.9344697, 0.58, 1.2),
    ("O1", 25.8193417, 0.41, 2.0),
]


def eta(t_hours: float) -> float:
    total = sum(a for _, _, a, _ in CONSTITUENTS)
    h = sum(a * math.cos(2 * math.pi * t_hours / p + ph) for _, p, a, ph in CONSTITUENTS)
    return h / total


def main() -> None:
    out = pathlib.Path(__file__).resolve().parent.parent / "sweeps" / "data" / "tide_schedule.csv"
    lines = ["# Example 1's task fractions driven by a synthetic tide (M2, S2, K1, O1);",
             "# written by scripts/tide_schedule.py. Time in seconds.",
             "time_s,tide_m,y_0,y_1,y_2"]
    for k in range(0, 601):
        ts = 600 * k
        th = ts / 3600.0
        e = eta(th)
        h = e * sum(a for _, _, a, _ in CONSTITUENTS)
        y1 = 0.9 * (0.5 + 0.4 * e)
        y2 = 0.9 - y1
        lines.append(f"{ts},{h:.4f},{0.1:.12f},{y1:.12f},{y2:.12f}")
    out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
