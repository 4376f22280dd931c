"""The CSV demos the README's "Your own data" example imports: python -m studies.examples.make_csvs DIR [N]

N (default six) demos of 80 rows, t in [0, 2] s: pos (2) rises over an arc from its own start, force (1) is
constant per demo (a heavier load for each next demo)."""

import sys
from pathlib import Path

import numpy as np

out = Path(sys.argv[1] if len(sys.argv) > 1 else "mycsv")
out.mkdir(parents=True, exist_ok=True)
count = int(sys.argv[2]) if len(sys.argv) > 2 else 6
for i in range(count):
    t = np.linspace(0, 2, 80)
    s = t / 2
    y0 = -0.3 + 0.12 * i
    y = y0 * (1 - s) + 0.5 * np.sin(np.pi * s)
    rows = [f"{a:.4f},{b:.5f},{c:.5f},{9.81 * (0.5 + 0.1 * i):.4f}" for a, b, c in zip(t, s, y, strict=True)]
    (out / f"demo_{i}.csv").write_text("t,pos_0,pos_1,force\n" + "\n".join(rows) + "\n")
print(f"wrote {count} CSVs to {out}")
