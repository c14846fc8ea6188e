"""Decoder throughput against the wire rate.

A 9600 baud 8N1 line carries at most 960 bytes/s; the decoders must be orders of magnitude
faster so that parsing is never what limits a device. Prints bytes/s, frames/s and the
ratio to the wire rate.
"""

from __future__ import annotations

import random
import time

from drivers.sonar import srf02
from drivers.sonar.maxbotix import MODELS, MaxbotixDecoder, encode

WIRE_BYTES_S = 9600 / 10


def maxbotix_stream(n_frames: int, noise: float) -> bytes:
    rng = random.Random(1)
    model = MODELS["LV"]
    out = bytearray()
    for _ in range(n_frames):
        if rng.random() < noise:
            out += b"\xff"
        out += encode(model, rng.randrange(6, 256))
    return bytes(out)


def measure(label: str, feed, data: bytes, frames: int) -> dict:
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        feed(data)
        best = min(best, time.perf_counter() - start)
    rate = len(data) / best
    return {"decoder": label, "bytes_per_s": rate, "frames_per_s": frames / best,
            "x_wire_rate": rate / WIRE_BYTES_S}


def run() -> list[dict]:
    results = []
    for noise in (0.0, 0.1):
        data = maxbotix_stream(40_000, noise)
        results.append(measure(f"maxbotix LV ({int(noise * 100)}% stray bytes)",
                               lambda d: MaxbotixDecoder(MODELS["LV"]).feed(d), data, 40_000))
    commands = bytes(b for i in range(50_000) for b in (i % 16, 0x5E))
    results.append(measure("srf02 command parser", lambda d: srf02.CommandParser().feed(d),
                           commands, 50_000))
    return results


def main() -> None:
    print(f"{'decoder':<34} {'bytes/s':>12} {'frames/s':>11} {'x 9600-baud wire':>17}")
    for r in run():
        print(f"{r['decoder']:<34} {r['bytes_per_s']:>12,.0f} {r['frames_per_s']:>11,.0f} "
              f"{r['x_wire_rate']:>17,.0f}")


if __name__ == "__main__":
    main()
