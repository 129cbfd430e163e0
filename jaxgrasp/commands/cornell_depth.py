"""Write `pcdXXXXd.tiff` depth images from Cornell point clouds, once, so readers need not parse PCD text.

    python -m train.cornell_depth PATH [--overwrite]
"""

from __future__ import annotations

import argparse

from jaxgrasp.commands import prog_name
from jaxgrasp.data.cornell import CORNELL_SHAPE, write_depth_from_point_clouds


def main(argv=None) -> list[str]:
    parser = argparse.ArgumentParser(
        prog=prog_name("cornell_depth"),
        description="For each pcdXXXX.txt point cloud below PATH that has no pcdXXXXd.tiff, write the tiff: "
                    "float32 metres (Euclidean norm of each point / 1000, GG-CNN's conversion), holes in-painted, "
                    "LZW-compressed.")
    parser.add_argument("path", help="root of the Cornell folder tree (searched recursively)")
    parser.add_argument("--overwrite", action="store_true", help="rewrite tiffs that already exist")
    parser.add_argument("--height", type=int, default=CORNELL_SHAPE[0], help="image rows (default %(default)s)")
    parser.add_argument("--width", type=int, default=CORNELL_SHAPE[1], help="image columns (default %(default)s)")
    args = parser.parse_args(argv)
    written, existing = write_depth_from_point_clouds(args.path, overwrite=args.overwrite,
                                                      shape=(args.height, args.width))
    for path in written:
        print(f"wrote {path}")
    print(f"{len(written)} depth tiffs written, {len(existing)} already present")
    return written


if __name__ == "__main__":
    from jaxgrasp.errors import run_main  # user errors: one line, exit code 2 (--debug: traceback)

    run_main(main)
