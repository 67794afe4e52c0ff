"""Undetected error patterns by weight for the E2E CRC candidates at the softarm frame lengths.

A CRC (with any init / final XOR) misses an error pattern exactly when the pattern, read as a polynomial
over the protected bits plus the CRC byte, is a multiple of the generator. With r_i = x^i mod g, a pattern
of bit positions {i, j, ...} is missed iff r_i ^ r_j ^ ... == 0, so weights 1..4 are counted exhaustively
from the residues. Protected bits = data id (16) + length (8, CRC-8H2F only in protocol 2) + payload
without the CRC byte; codeword = those + 8 CRC bits.

``python benchmarks/crc_weights.py`` writes benchmarks/crc_weights.json.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

POLYS = {"CRC-8H2F (0x2F, protocol 2)": 0x2F, "CRC-8 SAE J1850 (0x1D, protocol 1)": 0x1D}
FRAMES = {"VALVE_CMD (6 bytes)": 6, "PRESSURE_FB (7 bytes)": 7, "ENCODER_FB / EMCY (8 bytes)": 8}


def residues(poly: int, n: int) -> list[int]:
    out, r = [], 1
    for _ in range(n):
        out.append(r)
        r = ((r << 1) ^ poly) & 0xFF if r & 0x80 else (r << 1) & 0xFF
    return out


def undetected(poly: int, n: int) -> dict[int, int]:
    r = residues(poly, n)
    w1 = sum(1 for x in r if x == 0)
    cnt = Counter(r)
    w2 = sum(c * (c - 1) // 2 for c in cnt.values())
    pos: dict[int, list[int]] = {}
    for i, x in enumerate(r):
        pos.setdefault(x, []).append(i)
    w3 = 0
    for i in range(n):
        for j in range(i + 1, n):
            w3 += sum(1 for k in pos.get(r[i] ^ r[j], ()) if k > j)
    pairs = Counter(r[i] ^ r[j] for i in range(n) for j in range(i + 1, n))
    # pairs of disjoint pairs with equal XOR; subtract overlapping ones (i,j),(i,k) with r_j == r_k
    same = sum(c * (c - 1) // 2 for c in pairs.values())
    overlap = w2 * (n - 2)  # (i,j),(i,k) share i with r_j == r_k: each equal-residue pair (j,k) x any i
    w4 = (same - overlap) // 3
    return {1: w1, 2: w2, 3: w3, 4: w4}


def main() -> None:
    out: dict[str, object] = {"what": "undetected error patterns by weight (exhaustive), per frame and CRC",
                              "command": "python benchmarks/crc_weights.py", "results": []}
    rows = []
    for fname, dlc in FRAMES.items():
        for pname, poly in POLYS.items():
            protected = 16 + (8 if poly == 0x2F else 0) + 8 * (dlc - 1)
            n = protected + 8
            u = undetected(poly, n)
            hd = next((w for w in (1, 2, 3, 4) if u[w]), 5)
            rows.append({"frame": fname, "crc": pname, "codeword_bits": n,
                         "undetected": {str(w): u[w] for w in u},
                         "fraction_undetected": {str(w): u[w] / math.comb(n, w) for w in u},
                         "hamming_distance": hd if hd <= 4 else ">=5"})
    out["results"] = rows
    Path(__file__).with_suffix(".json").write_text(json.dumps(out, indent=1), encoding="utf-8")
    for r in rows:
        print(r["frame"], "|", r["crc"], "|", r["codeword_bits"], "bits | undetected by weight", r["undetected"],
              "| HD", r["hamming_distance"])


if __name__ == "__main__":
    main()
