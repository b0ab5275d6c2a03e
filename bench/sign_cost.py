"""What per-message signatures would cost (issue 18): sign and verify a map payload per message.

The decision this measures is in README's security section: summaries are not signed. Here:
ECDSA P-256 with SHA-256 (the curve of the node certificates ``cslam certs`` makes,
``protocol/certificates.py``) and Ed25519, over payloads of the sizes a MapSummary has
(~1.1 kB + 832 B per landmark; a compact MapUpdate is smaller), with ``cryptography``.

Run: ``python bench/sign_cost.py [--repeats 400]``; prints microseconds per call (median)
and what one robot of an N-robot swarm would spend per fusion round (1 sign, N - 1 verifies).
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.asymmetric import ec, ed25519

SIZES = {"10 landmarks": 1_100 + 832 * 10, "70 landmarks": 1_100 + 832 * 70, "500 landmarks": 1_100 + 832 * 500}


def _median_us(fn, repeats: int) -> float:
    """Median wall time of ``fn()`` [us]."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e6


def costs(payload: bytes, repeats: int) -> dict[str, float]:
    """{"ecdsa-p256 sign", "ecdsa-p256 verify", "ed25519 sign", "ed25519 verify"} -> us per call."""
    ek = ec.generate_private_key(ec.SECP256R1())
    sig = ek.sign(payload, ec.ECDSA(hashes.SHA256()))
    epub = ek.public_key()
    dk = ed25519.Ed25519PrivateKey.generate()
    dsig, dpub = dk.sign(payload), dk.public_key()
    return {
        "ecdsa-p256 sign": _median_us(lambda: ek.sign(payload, ec.ECDSA(hashes.SHA256())), repeats),
        "ecdsa-p256 verify": _median_us(lambda: epub.verify(sig, payload, ec.ECDSA(hashes.SHA256())), repeats),
        "ed25519 sign": _median_us(lambda: dk.sign(payload), repeats),
        "ed25519 verify": _median_us(lambda: dpub.verify(dsig, payload), repeats),
    }


def main(argv: list[str] | None = None) -> None:
    """Print the per-call costs per payload size and the per-round cost for 5 and 32 robots."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=400)
    args = p.parse_args(argv)
    print(f"{'payload':>24}  {'ecdsa sign':>10} {'ecdsa verify':>12} {'ed25519 sign':>12} {'ed25519 verify':>14}  [us]")
    for name, size in SIZES.items():
        c = costs(os.urandom(size), args.repeats)
        print(f"{name + f' ({size} B)':>24}  {c['ecdsa-p256 sign']:10.1f} {c['ecdsa-p256 verify']:12.1f} "
              f"{c['ed25519 sign']:12.1f} {c['ed25519 verify']:14.1f}")
        for n in (5, 32):
            ecdsa = c["ecdsa-p256 sign"] + (n - 1) * c["ecdsa-p256 verify"]
            print(f"{'':>24}  per robot and round with {n} robots: ecdsa {ecdsa / 1e3:.2f} ms, "
                  f"ed25519 {(c['ed25519 sign'] + (n - 1) * c['ed25519 verify']) / 1e3:.2f} ms")


if __name__ == "__main__":
    main()
