"""Regenerate the synthetic demo room in samples/room/ (see depthkit.samplegen).

    python samples/make_room.py [OUT_DIR] [--width 320 --height 240 --samples 300 --seed 0]
"""
from __future__ import annotations

import argparse
from pathlib import Path

from depthkit.samplegen import make_room_scene


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", default=str(Path(__file__).resolve().parent / "room"))
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--samples", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    a = parser.parse_args()
    out = make_room_scene(a.out, width=a.width, height=a.height, n_samples=a.samples, seed=a.seed)
    total = sum(p.stat().st_size for p in out.iterdir() if p.is_file())
    print(f"wrote {out} ({total / 1024:.0f} KB)")


if __name__ == "__main__":
    main()
