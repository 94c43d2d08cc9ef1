"""scipy's linear_sum_assignment pairs on small tie-heavy matrices, for
crates/track/tests/scipy_lsa.rs (citrus_track::assign must pick the same pairs, not only
a total as low, because motmetrics and TrackEval call scipy and their metrics follow the
pairs it picks on ties).

Regenerate (outside the repo's Python; numpy and scipy only):
    python3 -m venv /tmp/motvenv && /tmp/motvenv/bin/pip install numpy scipy
    /tmp/motvenv/bin/python benches/track/lsa_reference.py
writes crates/track/tests/fixtures/scipy_lsa.txt. Each line: `rows cols mode values... |
pairs`, mode `i` (the values are the costs) or `t` (cost = v * 0.1 - 0.3 in float64: tenths
that round, where a cost shift changes which of two equal-looking totals wins).
"""
import pathlib

import numpy as np
import scipy
from scipy.optimize import linear_sum_assignment

OUT = pathlib.Path(__file__).resolve().parents[2] / "crates/track/tests/fixtures/scipy_lsa.txt"


def main():
    rng = np.random.default_rng(42)
    lines = [f"# scipy {scipy.__version__}, numpy {np.__version__}; see benches/track/lsa_reference.py"]
    for t in range(400):
        r, c = (int(v) for v in rng.integers(1, 7, size=2))
        k = [2, 3, 5][t % 3]
        ints = rng.integers(0, k, size=(r, c))
        mode = "t" if t % 2 else "i"
        m = ints.astype(float) * 0.1 - 0.3 if mode == "t" else ints.astype(float)
        a, b = linear_sum_assignment(m)
        pairs = " ".join(f"{i}:{j}" for i, j in sorted(zip(a.tolist(), b.tolist())))
        vals = " ".join(str(int(v)) for v in ints.ravel())
        lines.append(f"{r} {c} {mode} {vals} | {pairs}")
    OUT.write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT} ({len(lines) - 1} cases)")


if __name__ == "__main__":
    main()
