"""``microrig vision detect IMAGE [--json]``: cylinder ends in one image.

With ``--json`` prints exactly ``{"cylinders": [{"end_px": [u, v], "angle_deg": a, "width_px": w,
"quality": q}, ...]}``: u column rightward, v row downward (subpixel, pixel centres on integers),
end_px the projection of the end-disk centre, angle_deg the direction from the free end into the
body, atan2(dv, du) in (-180, 180], quality 0..1.
"""

from __future__ import annotations

import argparse
import json

from daemon.cli.main import CliError
from daemon.vision.detect import ImageError, detect_cylinders, read_mono_image, to_json_dict


def _detect(args: argparse.Namespace) -> int:
    try:
        image = read_mono_image(args.image)
    except ImageError as e:
        raise CliError(str(e), 2) from None
    result = to_json_dict(detect_cylinders(image))
    if args.json:
        print(json.dumps(result))
        return 0
    cyl = result["cylinders"]
    if not cyl:
        print(f"{args.image}: no cylinders found")
        return 0
    print(f"{args.image}: {image.shape[1]}x{image.shape[0]} px, {image.dtype}, {len(cyl)} cylinder(s)")
    print(f"{'#':>2}  {'end u px':>10} {'end v px':>10} {'angle deg':>10} {'width px':>9} {'quality':>7}")
    for k, c in enumerate(cyl):
        u, v = c["end_px"]
        print(f"{k:>2}  {u:10.3f} {v:10.3f} {c['angle_deg']:10.4f} {c['width_px']:9.3f} {c['quality']:7.3f}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:  # noqa: SLF001
    parser = sub.add_parser("vision", help="cylinder extraction from camera images")
    vsub = parser.add_subparsers(dest="vision_command", metavar="SUBCOMMAND", required=True)
    det = vsub.add_parser("detect", help="find and measure the cylinders in one PNG/TIFF image")
    det.add_argument("image", help="8- or 16-bit mono PNG or TIFF, dark parts on a bright field")
    det.add_argument("--json", action="store_true", help="machine-readable output (see the docs)")
    det.set_defaults(func=_detect)
